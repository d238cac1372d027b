"""The outputs a study gives a tune: ``trials.csv`` (:func:`trials_table`), ``best.json``
(:func:`best_record`), read back from the trials' user attributes, where each completed trial keeps its
weights, metrics, margins and configuration; and the finishing outputs (:func:`write_importances`,
:func:`write_best_run`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.core.spec import SETTLED
from bench.tune.judge import OBJECTIVE, RESULT_METRICS, finite
from bench.tune.plan import BEST_FILE, TRIALS_FILE, TunePlan
from bench.tune.study import PARAMETERS, completed, trial_value, violation
from common.atomic import replace_folder, write_atomic, write_json

if TYPE_CHECKING:
    import optuna

    from bench.core.config import RunArguments
    from controllers.td3.agent import AgentConfig


def trials_table(plan: TunePlan, study: optuna.Study) -> pd.DataFrame:
    """One row per trial of the study (enqueued ones left out): ``number``, ``state``, the weights,
    the metrics and ``notes``, ``margin_<constraint>`` per margin (``margin_settled`` first),
    ``violation``, ``feasible`` (every margin <= 0), ``agent_hash`` and ``label`` (of a stored agent).

    A scenario tune's metrics are the means over its judged episodes, its margins the F-quantiles and
    ``margin_success`` (:mod:`bench.tune.scenario`); it adds ``success_fraction`` and
    ``episodes_judged`` before the margins. A tune of several seeds judges a candidate on its runs
    pooled over the seeds (:mod:`bench.tune.seeds`: means, F-quantiles, ``margin_success``) and adds
    the spread over the seeds after those (``seeds_met``, ``CE_abs_sd``, ``CE_abs_min``,
    ``CE_abs_max``, per seed ``met_seed<S>``, ``CE_abs_seed<S>`` and, under a scenario,
    ``success_seed<S>``: :func:`bench.tune.seeds.seed_cells`); ``label`` is then the first seed's."""
    from optuna.trial import TrialState

    from bench.tune.scenario import SUCCESS
    from bench.tune.seeds import seed_cells, seed_columns

    margin_names = [SETTLED, *(str(c) for c in plan.spec.constraints)]
    scenario_columns = []
    if plan.scenario is not None:
        scenario_columns = ["success_fraction", "episodes_judged"]
    if plan.scenario is not None or plan.seeds > 1:
        margin_names.append(SUCCESS)
    columns = [
        "number",
        "state",
        *PARAMETERS,
        *RESULT_METRICS,
        "notes",
        *scenario_columns,
        *seed_columns(plan.training_seeds, plan.scenario is not None),
        *(f"margin_{m}" for m in margin_names),
        "violation",
        "feasible",
        "agent_hash",
        "label",
    ]
    rows = []
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.WAITING:
            continue
        attrs = t.user_attrs
        row: dict[str, Any] = {"number": t.number, "state": t.state.name}
        row |= attrs.get("weights") or plan.space.weights(
            {p: t.params.get(p, math.nan) for p in PARAMETERS if p not in plan.space.pinned}
        )
        row |= attrs.get("metrics", {})
        if "scenario" in attrs:
            row |= {
                "success_fraction": attrs["scenario"]["success"],
                "episodes_judged": attrs["scenario"]["judged"],
            }
        if "per_seed" in attrs:
            row |= seed_cells(attrs["per_seed"])
        margins = attrs.get("margins")
        if margins is not None:
            row |= {f"margin_{k}": v for k, v in margins.items()}
            row |= {"violation": violation(margins), "feasible": violation(margins) == 0}
        row |= {"agent_hash": attrs.get("agent_hash", ""), "label": attrs.get("label", "")}
        rows.append(row)
    return pd.DataFrame(rows, columns=columns)


def run_arguments(plan: TunePlan, config: AgentConfig, label: str) -> RunArguments:
    """The ``bench run`` of the stored agent of ``config`` under ``label``
    (:func:`bench.core.config.agent_run`) for the tune's horizon, from the tune's store where the
    default store does not find it."""
    from bench.core.config import agent_run

    store = None if _default_store(plan) else str(plan.store.root)
    return agent_run(config, label, steps=plan.horizon, store=store)


def _run_command(plan: TunePlan, config: AgentConfig, label: str | None) -> str | None:
    """The ``bench run`` that evaluates the stored agent of ``label`` at the tune's test condition."""
    return None if label is None else run_arguments(plan, config, label).command()


def _default_store(plan: TunePlan) -> bool:
    """Whether the default store finds the tune's agents: they are stored in it (``$BENCH_MODEL_STORE``,
    else the user store) or in the shipped store, which the user store reads through to."""
    from controllers.td3.store_roots import default_root, read_through

    return plan.store.root.resolve() in {layer.resolve() for layer in read_through(default_root())}


def best_record(plan: TunePlan, study: optuna.Study) -> dict[str, Any] | None:
    """``best.json``: the best completed candidate (see :mod:`bench.tune`), or ``None`` if none."""
    from controllers.td3.agent import from_dict

    done = completed(study)
    if not done:
        return None
    best = min(done, key=lambda t: (violation(t.user_attrs["margins"]), trial_value(t)))
    attrs = best.user_attrs
    met = violation(attrs["margins"]) == 0
    label = attrs.get("label")
    config = from_dict(attrs["agent"])
    feasible = sum(1 for t in done if violation(t.user_attrs["margins"]) == 0)
    run_command = _run_command(plan, config, label)
    return finite(
        {
            "met": met,
            "verdict": _verdict(plan, met),
            "spec": plan.spec.text,
            "objective": f"minimise {OBJECTIVE} among the feasible",
            "trial": best.number,
            "candidates": len(done),
            "feasible": feasible,
            "weights": attrs["weights"],
            "metrics": attrs["metrics"],
            "margins": attrs["margins"],
            "violation": violation(attrs["margins"]),
            "agent_hash": attrs["agent_hash"],
            "agent": attrs["agent"],
            "label": label,
            # The shipped store is wherever this project is installed: recorded as null, not as a path
            # of this machine; another store is recorded as it was given.
            "store": None if _default_store(plan) else str(plan.store.root),
            "run_command": run_command,
        }
        | _scenario_record(plan, attrs, None if label is None else run_arguments(plan, config, label))
        | _seeds_record(plan, attrs, config)
    )


def _verdict(plan: TunePlan, met: bool) -> str:
    from bench.tune.scenario import required_count

    where = ""
    n = plan.seeds
    if plan.scenario is not None:
        s = plan.scenario
        on = f"{s.episodes} episodes" if n == 1 else f"{n} training seeds x {s.episodes} episodes"
        runs = "episodes" if n == 1 else "runs (seed, episode)"
        where = f" on at least {s.fraction:.0%} of the judged {runs} of {s.name} ({on})"
    elif n > 1:
        k = required_count(plan.fraction, n)
        where = f" on at least {plan.fraction:.0%} of the {n} training seeds ({k} of {n} required)"
    if met:
        return f"met{where}"
    return f"not met{where}: no candidate meets the spec; this one violates it least"


def _seeds_record(plan: TunePlan, attrs: Mapping[str, Any], config: AgentConfig) -> dict[str, Any]:
    """best.json's keys of a tune of several seeds: the seeds, the fraction (of a nominal tune; a
    scenario tune's is ``fraction`` already), how many seeds' agents meet the spec alone, and per seed
    its agent's hash, label, ``bench run`` command, verdict, metrics and margins (none for one seed)."""
    import dataclasses

    if plan.seeds == 1:
        return {}
    labels = attrs.get("labels") or [None] * plan.seeds
    per_seed = []
    for record, label in zip(attrs["per_seed"], labels, strict=True):
        own = dataclasses.replace(config, seed=record["seed"])
        per_seed.append(finite(record | {"label": label, "run_command": _run_command(plan, own, label)}))
    found: dict[str, Any] = {"seeds": attrs["seeds"], "seeds_met": sum(1 for r in per_seed if r["met"])}
    if plan.scenario is None:
        found["fraction"] = plan.fraction
    return found | {"labels": attrs.get("labels"), "per_seed": per_seed}


def _scenario_record(
    plan: TunePlan, attrs: Mapping[str, Any], arguments: RunArguments | None
) -> dict[str, Any]:
    """best.json's keys of a scenario tune: the scenario, episodes, fraction, the best candidate's
    success, and the ``bench robust`` of its stored agent on the same episodes (none for a nominal tune)."""
    from bench.tune.scenario import robust_command

    if plan.scenario is None:
        return {}
    s = plan.scenario
    found = attrs["scenario"]
    command = None if arguments is None else robust_command(arguments, s, plan.template.seed, plan.spec)
    return {
        "scenario": s.name,
        "scenario_arg": s.arg,
        "episodes": s.episodes,
        "episodes_seed": plan.template.seed,
        "fraction": s.fraction,
        "success": found["success"],
        "episodes_judged": found["judged"],
        "robust_command": command,
    }


IMPORTANCES_FILE, IMPORTANCES_REASON_FILE, BEST_RUN_DIR = "importances.csv", "importances.txt", "best-run"
"""The finishing outputs (:func:`write_importances`, :func:`write_best_run`)."""
_RANK_TARGET_QUANTILE = 0.1
"""PED-ANOVA's top quantile: the importances say what it takes to be among the best 10 %."""


def write_importances(plan: TunePlan, study: optuna.Study) -> None:
    """``importances.csv`` (``parameter``, ``importance``, summing to 1), or ``importances.txt`` saying
    why there is none (fewer than 2 completed trials, fewer than 2 searched parameters, or the
    evaluator failed); the other file is removed.

    The evaluator is :class:`optuna.importance.PedAnovaImportanceEvaluator` (Optuna 5's default,
    which needs nothing beyond Optuna; fANOVA needs scikit-learn). Its target is each completed trial's
    place in the tune's order (less total violation, then less ``CE_abs``), so that an infeasible
    candidate of low effort does not count as a good one.
    """
    import warnings

    import optuna

    done = completed(study)
    reason = ""
    table = None
    if len(done) < 2:
        reason = f"{len(done)} completed trial(s): importances need at least 2"
    elif len(plan.space.free) < 2:
        reason = "one searched parameter: its importance is 1 by definition"
    else:
        order = sorted(done, key=lambda t: (violation(t.user_attrs["margins"]), trial_value(t), t.number))
        place = {t.number: float(i) for i, t in enumerate(order)}
        evaluator = optuna.importance.PedAnovaImportanceEvaluator(target_quantile=_RANK_TARGET_QUANTILE)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                found = optuna.importance.get_param_importances(
                    study, evaluator=evaluator, target=lambda t: place[t.number]
                )
        except Exception as exc:  # any failure of the evaluator is reported, not raised
            reason = f"the importance evaluator failed: {type(exc).__name__}: {exc}"
        else:
            table = pd.DataFrame({"parameter": list(found), "importance": list(found.values())})
    keep, drop = (
        (IMPORTANCES_FILE, IMPORTANCES_REASON_FILE)
        if table is not None
        else (
            IMPORTANCES_REASON_FILE,
            IMPORTANCES_FILE,
        )
    )
    if table is not None:
        write_atomic(plan.out / keep, table.to_csv(index=False))
    else:
        write_atomic(plan.out / keep, reason + "\n")
    (plan.out / drop).unlink(missing_ok=True)


def write_best_run(plan: TunePlan, best: Mapping[str, Any] | None) -> None:
    """``best-run/``: best.json's ``bench run`` (the best agent beside pid, place, lqr and mpc at its K
    and the tune's test condition), a run folder written atomically (replacing the previous one)."""
    from bench.core.runner import run
    from controllers.td3.agent import from_dict

    if best is None or not best.get("label"):
        return
    arguments = run_arguments(plan, from_dict(best["agent"]), str(best["label"]))
    command, config = arguments.command(), arguments.config()

    def written(staged: Path) -> Path:
        out = run(config, staged, command=command).out
        assert out is not None  # run writes a folder where it is given one
        return out

    replace_folder(plan.out / BEST_RUN_DIR, written)


def write_outputs(plan: TunePlan, study: optuna.Study) -> tuple[pd.DataFrame, dict[str, Any] | None]:
    """Write ``trials.csv`` and ``best.json`` (atomically) from the study."""
    table = trials_table(plan, study)
    write_atomic(plan.out / TRIALS_FILE, table.to_csv(index=False))
    best = best_record(plan, study)
    if best is not None:
        write_json(plan.out / BEST_FILE, best)
    return table, best


BEST_ROBUST_DIR = "best-robust"
"""A scenario tune's finishing ``bench robust`` folder (:func:`write_best_robust`)."""


def write_best_robust(plan: TunePlan, best: Mapping[str, Any] | None) -> None:
    """``best-robust/``: the best agent beside pid, place, lqr and mpc on the tune's scenario, episodes
    and seed (best.json's ``robust_command``), a robust folder written atomically (replacing the
    previous one); nothing for a nominal tune or where no agent is stored."""
    from bench.tune.scenario import robust_command
    from bench.workflows.robust import WORKERS, resolve_robust, simulate_robust, write_robust
    from controllers.td3.agent import from_dict

    if plan.scenario is None or best is None or not best.get("label"):
        return
    arguments = run_arguments(plan, from_dict(best["agent"]), str(best["label"]))
    s = plan.scenario
    command = robust_command(arguments, s, plan.template.seed, plan.spec)
    config = resolve_robust(
        arguments.plant,
        arguments.controllers,
        scenario=s.arg,
        episodes=s.episodes,
        seed=plan.template.seed,
        spec=plan.spec.text,
        steps=arguments.steps,
        overrides=arguments.overrides,
        workers=WORKERS,
    )
    replace_folder(
        plan.out / BEST_ROBUST_DIR,
        lambda staged: write_robust(simulate_robust(config), staged, command=command),
    )
