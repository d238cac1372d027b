"""Running a comparison (:mod:`bench.tune.compare` resolves it): every controller's tune, the design
tunes first (seconds) and TD3's last, then the comparison's outputs (:mod:`bench.tune.verdicts`);
:func:`compare` resolves and runs in one call."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.tune.compare import COMPARISON_FILE, ComparisonPlan, resolve_comparison
from bench.tune.designs import DesignResult, run_design_tune
from bench.tune.plan import API_COMMAND, TD3, TuneResult
from common.atomic import make_directories, write_json

if TYPE_CHECKING:
    from bench.core.executors import TuneExecutor


@dataclass(frozen=True)
class ComparisonResult:
    """What a comparison did: each controller's tune result, in order."""

    out: Path
    designs: tuple[DesignResult, ...]
    td3: TuneResult | None
    seconds: float

    def summary(self) -> list[str]:
        """One line per controller: its trials, what this call added, how many meet the spec, its best."""
        lines = []
        for d in self.designs:
            chosen = " ".join(d.best["set"]) if d.best is not None else ""
            lines.append(_line(d.controller, d.trials, d.new, d.seconds, d.best, chosen))
        if self.td3 is not None:
            best = self.td3.best
            chosen = ", ".join(f"{k} = {v:g}" for k, v in best["weights"].items()) if best is not None else ""
            lines.append(_line(TD3, self.td3.trials, self.td3.new, self.td3.seconds, best, chosen))
        return lines


def _line(name: str, trials: Any, new: int, seconds: float, best: dict[str, Any] | None, chosen: str) -> str:
    complete = trials[trials["state"] == "COMPLETE"]
    met = int(complete["feasible"].astype(bool).sum())
    line = f"{name}: {len(complete)} trials ({new} new, {seconds:.1f} s), {met} meet the spec"
    if best is None:
        return line
    ce = best["metrics"]["CE_abs"]
    effort = "-" if ce is None else f"{ce:.4g}"
    verdict = "met" if best["met"] else "not met"
    return f"{line}; best trial {best['trial']} ({verdict}, CE_abs {effort}): {chosen}"


def run_comparison(
    plan: ComparisonPlan,
    *,
    progress: bool = False,
    command: str = API_COMMAND,
    executor: TuneExecutor | None = None,
) -> ComparisonResult:
    """Run (or resume) every controller's tune of ``plan``: the design tunes first (seconds), then
    TD3's (a training per batch); then, once every study holds its budget, the comparison's outputs
    (:func:`bench.tune.verdicts.finish_comparison`)."""
    from bench.tune.run import run_tune
    from bench.tune.verdicts import add_cost, finish_comparison

    start = time.perf_counter()
    make_directories(plan.out)
    if not (plan.out / COMPARISON_FILE).exists():
        write_json(plan.out / COMPARISON_FILE, plan.record())
    designs = []
    for design in plan.designs:
        result = run_design_tune(design, progress=progress)
        add_cost(design.out, result.new, result.seconds, result.cpu_seconds)  # the workers included
        designs.append(result)
    td3 = None
    if plan.td3 is not None:
        cpu = time.process_time()
        td3 = run_tune(plan.td3, progress=progress, command=command, executor=executor)
        add_cost(plan.td3.out, td3.new, td3.seconds, time.process_time() - cpu)
    finish_comparison(plan, command=command)
    return ComparisonResult(plan.out, tuple(designs), td3, time.perf_counter() - start)


def compare(
    plant: str,
    spec: str,
    controllers: object,
    *,
    budget: int = 64,
    batch: int = 16,
    storage: str | None = None,
    seed: int = 0,
    out: Path | str | None = None,
    overrides: Sequence[str] = (),
    steps_per_candidate: int | None = None,
    progress: bool = False,
    threads: int = 1,
    store: Path | str | None = None,
    command: str = API_COMMAND,
    scenario: str | None = None,
    episodes: object = None,
    fraction: object = None,
    train_scenario: str | None = None,
    seeds: object = 1,
    executor: TuneExecutor | None = None,
) -> ComparisonResult:
    """Tune every controller of ``controllers`` (``"td3,pid,place,lqr,mpc"``) to ``spec`` on ``plant``
    with the same budget and judge, and compare them (see the module docstring).

    The parameters are :func:`bench.tune.run.tune`'s (those of TD3's training apply to ``td3`` only;
    ``--set plant.*`` to every controller's plant), and ``controllers``, each of which must declare a
    search space (:mod:`controllers.search`). ``executor`` runs TD3's batches (local by default).

    Raises
    ------
    ConfigError
        On bad input (:func:`resolve_comparison`), nothing written.
    """
    plan = resolve_comparison(
        plant,
        spec,
        controllers,
        budget=budget,
        batch=batch,
        storage=storage,
        seed=seed,
        out=out,
        overrides=overrides,
        steps_per_candidate=steps_per_candidate,
        threads=threads,
        store=store,
        scenario=scenario,
        episodes=episodes,
        fraction=fraction,
        train_scenario=train_scenario,
        seeds=seeds,
    )
    return run_comparison(plan, progress=progress, command=command, executor=executor)
