"""The outputs of a finished comparison: the verdict per controller, on the tuning data and on held-out
data, beside its untuned default, and one run of every tuned winner.

Written by :func:`finish_comparison` once every controller's study holds its budget (rerunning the
command of a finished comparison does only this):

* ``heldout.json``: the held-out checks (:mod:`bench.tune.heldout`);
* ``verdicts.csv``: one row per controller: the tuned winner's parameters, whether it meets the spec
  on the tuning data (``met_tuning``) and on held-out data (``heldout``: "k of n seeds" or "k of n
  episodes", or "none" for a deterministic nominal design), its metrics, the tuning cost (trials,
  wall and CPU seconds, summed over the calls that ran them: ``cost.json`` in its folder) and the
  untuned default (trial 0 of its study, "default (from K)") beside it;
* ``comparison.json``: the same with every record in full, the budget and batch every study was given,
  and the provenance (configuration, seeds, threads, package versions, git revision);
* ``best-run/``: one ``bench run`` of every tuned winner at the comparison's test condition (built as a
  :class:`bench.core.config.RunConfig` with each winner's settings, not as a command line), whose y and u
  the report overlays;
* ``default-run/``: the same run of the untuned defaults at the specification's K;
* ``report.md``, ``report.html``, ``figures/``: the comparison's report, rendered from these files
  (:func:`reports.render_comparison`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.tune.judge import finite
from bench.tune.plan import TD3
from common import stored
from common.atomic import replace_folder, write_atomic, write_json

if TYPE_CHECKING:
    from bench.core.config import RunConfig
    from bench.tune.compare import ComparisonPlan

VERDICTS_FILE, COMPARISON_JSON, COST_FILE = "verdicts.csv", "comparison.json", "cost.json"
BEST_RUN_DIR, DEFAULT_RUN_DIR = "best-run", "default-run"
DEFAULT_LABEL = "default (from K)"
"""What an untuned default design is called wherever it appears beside tuned results."""
VERDICT_METRICS = ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE", "sat_frac")


def add_cost(folder: Path, trials: int, wall: float, cpu: float) -> dict[str, float]:
    """Add one call's tuning cost to ``cost.json`` in a controller's folder; returns the totals."""
    path = folder / COST_FILE
    total = stored.read_json(path, what="tuning cost") if path.is_file() else {}
    total = {
        "trials_run": int(total.get("trials_run", 0)) + trials,
        "wall_s": float(total.get("wall_s", 0.0)) + wall,
        "cpu_s": float(total.get("cpu_s", 0.0)) + cpu,
        "calls": int(total.get("calls", 0)) + 1,
    }
    write_json(path, total)
    return total


def _best(folder: Path) -> dict[str, Any] | None:
    path = folder / "best.json"
    return stored.read_json(path, what="best candidate") if path.is_file() else None


def _trials(folder: Path) -> pd.DataFrame:
    return stored.read_csv(folder / "trials.csv", what="trials table")


def _default_row(plan: ComparisonPlan, controller: str, trials: pd.DataFrame) -> dict[str, Any] | None:
    """The untuned default's trial (the first the study evaluated: its enqueued default), or ``None``
    where the family's default lies outside its space."""
    complete = trials[trials["state"] == "COMPLETE"]
    if controller == TD3:
        from controllers.base import DecayTarget
        from controllers.td3.search import search_space

        assert plan.td3 is not None
        space = search_space(plan.judge.plant, DecayTarget(K=plan.K))
        if space.default is None:
            return None
        values = space.values(space.default)
        hit = complete
        for name, value in values.items():
            if name in hit.columns:
                hit = hit[(hit[name] - value).abs() <= 1e-12 * max(1.0, abs(value))]
        return None if hit.empty else hit.sort_values("number").iloc[0].to_dict()
    design = next(d for d in plan.designs if d.controller == controller)
    if design.space.default is None:
        return None
    first = complete[complete["number"] == 0]
    return None if first.empty else first.iloc[0].to_dict()


def _heldout_text(check: Mapping[str, Any]) -> str:
    if check["kind"] == "none":
        return "none (deterministic)"
    return f"{check['k']} of {check['n']} {check['kind']}"


def _parameters(controller: str, best: Mapping[str, Any]) -> str:
    if controller == TD3:
        return ", ".join(f"{k}={v:g}" for k, v in best["weights"].items())
    return " ".join(best["set"])


def finish_comparison(plan: ComparisonPlan, *, command: str) -> pd.DataFrame:
    """Write the comparison's outputs (see the module docstring); returns the verdict table."""
    from bench.core.provenance import collect
    from bench.tune.heldout import check_design, check_td3, held_out

    winners: dict[str, tuple[Mapping[str, Any], Any]] = {}
    bests: dict[str, dict[str, Any]] = {}
    for name in plan.controllers:
        best = _best(plan.out / name)
        if best is None:
            continue
        bests[name] = best
        if name == TD3:
            assert plan.td3 is not None
            td3 = plan.td3
            winners[name] = (best, lambda b, td3=td3: check_td3(td3, b))
        else:
            design = next(d for d in plan.designs if d.controller == name)
            winners[name] = (best, lambda b, design=design: check_design(design, b))
    checks = held_out(plan.out, winners)
    rows, records = [], {}
    for name, best in bests.items():
        folder = plan.out / name
        trials = _trials(folder)
        complete = trials[trials["state"] == "COMPLETE"]
        cost = (
            stored.read_json(folder / COST_FILE, what="tuning cost") if (folder / COST_FILE).is_file() else {}
        )
        default = _default_row(plan, name, trials)
        check = checks[name]
        row: dict[str, Any] = {
            "controller": name,
            "parameters": _parameters(name, best),
            "met_tuning": bool(best["met"]),
            "heldout": _heldout_text(check),
            "heldout_met": None if check["kind"] == "none" else bool(check["met"]),
            "heldout_k": check.get("k"),
            "heldout_n": check.get("n"),
        }
        row |= {m: best["metrics"].get(m) for m in VERDICT_METRICS}
        row |= {
            "trials": len(complete),
            "feasible": int(complete["feasible"].astype(bool).sum()),
            "tune_wall_s": cost.get("wall_s", math.nan),
            "tune_cpu_s": cost.get("cpu_s", math.nan),
            "default_met": None if default is None else bool(default["feasible"]),
            "default_CE_abs": None if default is None else default["CE_abs"],
        }
        rows.append(row)
        records[name] = {
            "best": best,
            "heldout": check,
            "default": None if default is None else finite(default),
            "cost": cost,
        }
    table = pd.DataFrame(rows).astype({"heldout_k": "Int64", "heldout_n": "Int64"})
    write_atomic(plan.out / VERDICTS_FILE, table.to_csv(index=False))
    provenance = collect(
        seed=plan.seed, threads=plan.td3.template.threads if plan.td3 else 1, command=command
    )
    write_json(
        plan.out / COMPARISON_JSON,
        finite(
            {
                "plant": plan.judge.plant.name,
                "spec": plan.judge.spec.text,
                "K": plan.K,
                "controllers": list(plan.controllers),
                "budget": _budget(plan)[0],
                "batch": _budget(plan)[1],
                "default_label": DEFAULT_LABEL,
                "evaluation": plan.judge.identity(),
                "controllers_records": records,
                "provenance": provenance,
            }
        ),
    )
    _write_runs(plan, bests, command)
    import reports

    reports.render_comparison(plan.out)
    return table


def _budget(plan: ComparisonPlan) -> tuple[int, int]:
    """The budget and batch of every controller's study (one for all: see ``resolve_comparison``)."""
    first = plan.td3 if plan.td3 is not None else plan.designs[0]
    return first.budget, first.batch


def _run_config(plan: ComparisonPlan, settings: Mapping[str, Any], K: float) -> RunConfig:
    """A ``bench run`` of ``settings`` (controller: settings) at the comparison's test condition."""
    from bench.core.config import resolve
    from controllers.base import DecayTarget

    base = resolve(plan.judge.plant.name, ",".join(settings), steps=plan.judge.horizon)
    config = dataclasses.replace(base, target=DecayTarget(K=K), settings=dict(settings))
    return dataclasses.replace(config, plant_overrides=dict(plan.plant_overrides))


def _write_runs(plan: ComparisonPlan, bests: Mapping[str, Mapping[str, Any]], command: str) -> None:
    """``best-run/`` (the tuned winners) and ``default-run/`` (the defaults at K), atomically."""
    from bench.core.runner import run
    from controllers.registry import get_controller
    from controllers.settings import TD3Settings

    tuned: dict[str, Any] = {}
    for name, best in bests.items():
        if name == TD3:
            if best.get("label"):
                tuned[name] = TD3Settings(agent=best["label"], store=best.get("store"))
        else:
            design = next(d for d in plan.designs if d.controller == name)
            tuned[name] = design.settings(best["point"])
    defaults = {name: get_controller(name).settings() for name in bests if name != TD3}
    # A stored agent runs at the K it was trained for (the run refuses another), and a tuned classical
    # design does not depend on K (its poles, weights or gains are given): so the tuned winners run at
    # the TD3 winner's K, the defaults at the specification's
    td3_k = bests[TD3]["weights"]["K"] if TD3 in tuned else plan.K
    for folder, settings, K in ((BEST_RUN_DIR, tuned, td3_k), (DEFAULT_RUN_DIR, defaults, plan.K)):
        if not settings:
            continue
        config = _run_config(plan, settings, K)

        def written(staged: Path, config: RunConfig = config) -> Path:
            out = run(config, staged, command=command).out
            assert out is not None
            return out

        replace_folder(plan.out / folder, written)
