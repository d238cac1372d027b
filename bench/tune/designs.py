"""The tune of a classical controller family: its declared search space searched with Optuna, each
candidate designed, run and judged exactly as a TD3 candidate is.

A family declares what a tune may change of it beside its own code (:mod:`controllers.search`; e.g.
:func:`controllers.place.search_space`). A *design tune* of that family on one plant and one
specification:

1. asks its study (``bench-tune-<controller>`` in the tune's storage) for a batch of B points of the
   space (TPE, the sampler and batch of a TD3 tune, :func:`bench.tune.study.make_sampler`); the
   very first trial of a study is the family's default design
   (:attr:`~controllers.search.SearchSpace.default`, enqueued, as safe-control-gym enqueues its
   defaults), where the default lies in the space;
2. turns each point into the family's settings (:meth:`~controllers.search.SearchSpace.settings`),
   designs the controller on the nominal plant (:func:`controllers.registry.make_controller`) and
   judges it with the tune's :class:`~bench.tune.judge.Judge` (the TD3 candidates' judge: same
   plant, horizon, test condition or scenario episodes, metrics and margins). A point the family
   refuses (a repeated pole that ``place`` cannot place, a gain the settings class rejects) is no
   design: it is told with infinite margins (infeasible) and its reason is kept (``refused`` in
   ``trials.csv``), so that it counts toward the budget as every other trial does;
3. tells the trials, with the spec's margins as constraints and ``CE_abs`` as the objective (the
   TD3 tune's, :mod:`bench.tune`), and rewrites ``trials.csv`` and ``best.json`` atomically.

Designs cost milliseconds (MPC: a CasADi solve per sample), so a batch is evaluated here, in this
process, one point after another; the batches only keep the sampler's information the same as a TD3
tune's of the same ``--batch``.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.tune.judge import OBJECTIVE, RESULT_METRICS, Evaluation, Judge, finite
from bench.tune.storage import recorded
from bench.tune.study import (
    FORMAT,
    abandon,
    completed,
    held_study,
    refusal,
    set_constraints,
    trial_value,
    violation,
)
from common import stored
from common.atomic import directory_lock, make_directories, require_fresh, write_atomic, write_json
from common.errors import ConfigError
from common.signals import shielded
from controllers.base import Specification
from controllers.search import SearchSpace

if TYPE_CHECKING:
    import optuna

    from bench.grid import Loop

TUNE_FILE, TRIALS_FILE, BEST_FILE = "tune.json", "trials.csv", "best.json"
"""A design tune's files in its folder (those of a TD3 tune, :mod:`bench.tune`)."""


def study_name(controller: str) -> str:
    """The study of ``controller``'s design tune in the tune's storage."""
    return f"bench-tune-{controller}"


@dataclass(frozen=True)
class DesignPlan:
    """A resolved design tune of one controller family: everything validated, nothing written."""

    controller: str
    """The registered controller (a family with a settings search space)."""
    judge: Judge
    space: SearchSpace
    K: float
    """The specification the family's default design is made for (``e' + K e = 0``: see
    :func:`bench.tune.compare.spec_k`); the searched parameters do not depend on it."""
    budget: int
    """Completed trials to reach (a resumed tune counts those already in the study)."""
    batch: int
    """Points asked before any of them is told (the TD3 tune's ``--batch``)."""
    storage: str
    """The study's storage URL."""
    storage_option: str | None
    """``--storage`` as given (``None``: the comparison's ``study.db``)."""
    out: Path
    """This family's folder of the comparison (``<out>/<controller>``)."""
    seed: int
    """The sampler's seed (the tune's ``--seed``)."""

    @property
    def study_name(self) -> str:
        return study_name(self.controller)

    def identity(self) -> dict[str, Any]:
        """What the study's candidates are (compared on resume), as JSON data."""
        import json

        return json.loads(json.dumps(self._identity()))

    def _identity(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "controller": self.controller,
            "spec": self.judge.spec.text,
            "objective": OBJECTIVE,
            "space": self.space.to_dict(),
            "K": self.K,
            "plant": self.judge.plant.describe(),
            "evaluation": self.judge.identity(),
        }

    def settings(self, point: Mapping[str, Any]) -> Any:
        """The family's settings at ``point`` (its defaults with the point's overrides)."""
        from controllers.registry import get_controller

        return self.space.settings(get_controller(self.controller).settings(), point)

    def design(self, point: Mapping[str, Any]) -> Any:
        """The controller of ``point``, designed on the nominal plant.

        Raises
        ------
        ConfigError
            Where the family refuses the point (no design).
        """
        from controllers.registry import make_controller

        return make_controller(
            self.controller, self.judge.plant, self.settings(point), Specification(K=self.K)
        )

    def evaluate(self, point: Mapping[str, Any], loops: Sequence[Loop] | None = None) -> Evaluation:
        """Design and judge ``point`` (a refusal is an infeasible evaluation with its reason)."""
        try:
            controller = self.design(point)
        except ConfigError as exc:
            return self.judge.refused(str(exc))
        return self.judge.judge(controller, loops)


def check_folder(plan: DesignPlan) -> None:
    """The family's folder must be new, or the folder of this very design tune (the storage is the
    comparison's to check: :func:`bench.tune.compare.resolve_comparison`).

    Raises
    ------
    ConfigError
        If the folder holds a design tune of another identity (naming what differs), or is no tune
        folder.
    """
    out, record = plan.out, plan.out / TUNE_FILE
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        require_fresh(out)
        return
    if not record.is_file():
        raise ConfigError(
            f"{out} exists and is not a bench tune folder (no {TUNE_FILE}); choose another --out"
        )
    found = stored.read_json(record, what="tune record")
    if found.get("identity") != plan.identity():
        raise refusal(plan.storage, found.get("identity"), plan.identity(), plan.study_name)


@dataclass(frozen=True)
class DesignResult:
    """What a design tune did and found."""

    controller: str
    out: Path
    trials: pd.DataFrame
    best: dict[str, Any] | None
    new: int
    """Trials completed by this call."""
    seconds: float
    cpu_seconds: float
    """Process CPU time of this call."""


def run_design_tune(plan: DesignPlan, *, progress: bool = False) -> DesignResult:
    """Run (or resume) the design tune of ``plan`` until its study holds ``plan.budget`` completed
    trials; the study is driven by this call alone (:func:`bench.tune.study.held_study`)."""
    from tqdm import tqdm

    from bench.tune.study import quiet_optuna

    quiet_optuna()
    start, cpu = time.perf_counter(), time.process_time()
    created = not plan.out.exists()
    make_directories(plan.out)
    new = 0
    with directory_lock(plan.out), contextlib.ExitStack() as held:
        try:
            study, lease = held.enter_context(
                held_study(plan.storage, plan.out, plan.identity(), plan.seed, plan.study_name)
            )
        except ConfigError:
            if created:
                import shutil

                shutil.rmtree(plan.out, ignore_errors=True)
            raise
        if not (plan.out / TUNE_FILE).exists():
            write_json(
                plan.out / TUNE_FILE, {"identity": plan.identity(), "storage": recorded(plan.storage_option)}
            )
        if not study.trials and plan.space.default is not None:
            study.enqueue_trial(dict(plan.space.default))
        loops = plan.judge.loops()  # drawn once: every candidate runs the same episodes
        done = len(completed(study))
        bar = tqdm(
            total=plan.budget,
            initial=min(done, plan.budget),
            desc=f"tune {plan.controller}",
            unit="trial",
            disable=not progress,
            file=sys.stderr,
        )
        try:
            while (done := len(completed(study))) < plan.budget:
                size = min(plan.batch, plan.budget - done)
                lease.require()
                trials: list[optuna.Trial] = []
                told: set[int] = set()
                try:
                    points = []
                    for _ in range(size):
                        trials.append(study.ask())
                        points.append(plan.space.suggest(trials[-1]))
                    results = [plan.evaluate(point, loops) for point in points]
                    lease.require()
                    for trial, point, result in zip(trials, points, results, strict=True):
                        _record(trial, plan, point, result)
                        study.tell(trial, result.value)
                        told.add(trial.number)
                        bar.update(1)
                except BaseException:
                    if lease.held:
                        with shielded():
                            left = [t for t in trials if t.number not in told]
                            abandon(study, [t.number for t in left], [t.params for t in left])
                    raise
                new += size
                write_design_outputs(plan, study)
        finally:
            bar.close()
        table, best = write_design_outputs(plan, study)
    return DesignResult(
        plan.controller,
        plan.out,
        table,
        best,
        new,
        time.perf_counter() - start,
        time.process_time() - cpu,
    )


def _record(trial: optuna.Trial, plan: DesignPlan, point: Mapping[str, Any], result: Evaluation) -> None:
    trial.set_user_attr("values", _plain(plan.space.values(point)))
    trial.set_user_attr("metrics", {k: result.metrics[k] for k in (*RESULT_METRICS, "notes")})
    trial.set_user_attr("margins", result.margins)
    if result.scenario is not None:
        trial.set_user_attr("scenario", result.scenario)
    if result.refused is not None:
        trial.set_user_attr("refused", result.refused)
    set_constraints(trial, result.margins)


def _plain(value: Any) -> Any:
    """Settings values as JSON data: a complex pole as its text ``a+bj`` (which ``--set`` reads)."""
    from common import validate

    if isinstance(value, complex):
        return validate.pole_text(value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def overrides_text(controller: str, overrides: Mapping[str, Any]) -> list[str]:
    """The ``--set <controller>.<field>=value`` words of ``overrides`` (as ``bench run`` reads them)."""
    words = []
    for name, value in overrides.items():
        shown = _plain(value)
        if isinstance(shown, list):
            shown = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in shown)
        elif isinstance(shown, float):
            shown = f"{shown:.12g}"
        words.append(f"{controller}.{name}={shown}")
    return words


def trials_table(plan: DesignPlan, study: optuna.Study) -> pd.DataFrame:
    """One row per trial (enqueued ones left out): ``number``, ``state``, each searched parameter's
    value (off decades and rounding applied), the metrics and ``notes``, ``margin_<name>`` per
    margin, ``violation``, ``feasible`` and ``refused`` (why the point is no design, else empty); a
    scenario tune adds ``success_fraction`` and ``episodes_judged``."""
    from optuna.trial import TrialState

    scenario_columns = ["success_fraction", "episodes_judged"] if plan.judge.scenario is not None else []
    columns = [
        "number",
        "state",
        *plan.space.parameters,
        *RESULT_METRICS,
        "notes",
        *scenario_columns,
        *(f"margin_{m}" for m in plan.judge.margin_names()),
        "violation",
        "feasible",
        "refused",
    ]
    rows = []
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.WAITING:
            continue
        attrs = t.user_attrs
        row: dict[str, Any] = {"number": t.number, "state": t.state.name}
        row |= attrs.get("values") or {name: t.params.get(name, math.nan) for name in plan.space.parameters}
        row |= attrs.get("metrics", {})
        if "scenario" in attrs:
            row |= {
                "success_fraction": attrs["scenario"]["success"],
                "episodes_judged": attrs["scenario"]["judged"],
            }
        margins = attrs.get("margins")
        if margins is not None:
            row |= {f"margin_{k}": v for k, v in margins.items()}
            row |= {"violation": violation(margins), "feasible": violation(margins) == 0}
        row["refused"] = attrs.get("refused", "")
        rows.append(row)
    return pd.DataFrame(rows, columns=columns)


def best_record(plan: DesignPlan, study: optuna.Study) -> dict[str, Any] | None:
    """``best.json``: the best completed trial (least total violation, then least ``CE_abs``), its
    parameters, settings (``overrides``, and as ``bench run --set`` words), metrics and margins."""
    done = completed(study)
    if not done:
        return None
    best = min(done, key=lambda t: (violation(t.user_attrs["margins"]), trial_value(t), t.number))
    attrs = best.user_attrs
    met = violation(attrs["margins"]) == 0
    point = {name: best.params[name] for name in plan.space.parameters}
    overrides = plan.space.overrides(point)
    default = plan.space.default
    record: dict[str, Any] = {
        "controller": plan.controller,
        "met": met,
        "spec": plan.judge.spec.text,
        "objective": f"minimise {OBJECTIVE} among the feasible",
        "trial": best.number,
        "candidates": len(done),
        "feasible": sum(1 for t in done if violation(t.user_attrs["margins"]) == 0),
        "refused": sum(1 for t in done if "refused" in t.user_attrs),
        "point": dict(point),
        "values": attrs["values"],
        "overrides": _plain(overrides),
        "set": overrides_text(plan.controller, overrides),
        "is_default": default is not None and dict(default) == point,
        "K": plan.K,
        "metrics": attrs["metrics"],
        "margins": attrs["margins"],
        "violation": violation(attrs["margins"]),
    }
    if "scenario" in attrs:
        record |= {"success": attrs["scenario"]["success"], "episodes_judged": attrs["scenario"]["judged"]}
    return finite(record)


def write_design_outputs(plan: DesignPlan, study: optuna.Study) -> tuple[pd.DataFrame, dict[str, Any] | None]:
    """Write ``trials.csv`` and ``best.json`` (atomically) from the study."""
    table = trials_table(plan, study)
    write_atomic(plan.out / TRIALS_FILE, table.to_csv(index=False))
    best = best_record(plan, study)
    if best is not None:
        write_json(plan.out / BEST_FILE, best)
    return table, best
