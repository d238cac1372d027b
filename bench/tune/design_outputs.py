"""What a design tune's trials record, and the files written from them: ``trials.csv`` and
``best.json`` (:mod:`bench.tune.designs`).

A trial's record is one user attribute (:data:`RECORD_KEY`); its margins are also its Optuna
constraints (:func:`bench.tune.study.set_constraints`), which the sampler reads.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.tune.judge import OBJECTIVE, RESULT_METRICS, Evaluation, finite
from bench.tune.study import completed, set_constraints, trial_value, violation
from common.atomic import write_atomic, write_json

if TYPE_CHECKING:
    import optuna

    from bench.tune.designs import DesignPlan

TRIALS_FILE, BEST_FILE = "trials.csv", "best.json"
"""A design tune's tables in its folder (those of a TD3 tune, :mod:`bench.tune`)."""

RECORD_KEY = "record"
"""The user attribute holding a design trial's record: its ``values`` (the point's, off decades and
rounding applied), ``metrics`` (and ``notes``), ``margins``, and ``scenario`` and ``refused`` where they
apply. One attribute, since each is a row of the storage, written (and read back) with the trial."""


def record_trial(trial: optuna.Trial, plan: DesignPlan, point: Mapping[str, Any], result: Evaluation) -> None:
    """Give ``trial`` (asked, not yet told) its record and its constraints."""
    record: dict[str, Any] = {
        "values": _plain(plan.space.values(point)),
        "metrics": {k: result.metrics[k] for k in (*RESULT_METRICS, "notes")},
        "margins": result.margins,
    }
    if result.scenario is not None:
        record["scenario"] = result.scenario
    if result.refused is not None:
        record["refused"] = result.refused
    trial.set_user_attr(RECORD_KEY, record)
    set_constraints(trial, result.margins)


def _stored(trial: optuna.trial.FrozenTrial) -> Mapping[str, Any]:
    """A trial's record (:data:`RECORD_KEY`); a study written before it kept each entry as a user
    attribute of its own."""
    attrs = trial.user_attrs
    return attrs.get(RECORD_KEY, attrs)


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
        attrs = _stored(t)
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
    best = min(done, key=lambda t: (violation(_stored(t)["margins"]), trial_value(t), t.number))
    attrs = _stored(best)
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
        "feasible": sum(1 for t in done if violation(_stored(t)["margins"]) == 0),
        "refused": sum(1 for t in done if "refused" in _stored(t)),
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
