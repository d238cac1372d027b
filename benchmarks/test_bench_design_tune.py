"""Wall time of the design tune of each classical family: 64 trials on one nominal episode of ``first_order``.

Run with ``pytest benchmarks/test_bench_design_tune.py --benchmark-only -s`` (``-s`` shows the printed
figures). The timed call is :func:`bench.tune.designs.run_design_tune` of the comparison
``resolve_comparison("first_order", "Tr<=0.35,O<=2,SSE<=0.5", <family>, budget=64, batch=16)`` into a
fresh folder and storage, so it holds everything a user waits for in that family's part of ``bench tune
--controllers``: the storage created, the study opened and its lease taken, the workers started, four
batches (asked, judged on one 1000-sample episode each, written) and the final ``trials.csv`` and
``best.json``. It prints the wall time, the CPU time (this process and its workers), the wall time per
trial of each phase of the batches (sampling: TPE's asks; judging: designing and simulating; storing:
the draft's tells, the storage's writes and the tables) and the rest (opening, workers, outputs), and
the load average before and after. The issue's targets, on 2 cores: 30 s for ``place``, ``lqr`` and
``pid``, 120 s for ``mpc``.

The second test times ``place`` judged in this process and on 2 workers side by side, alternating round
by round, so both see the same load. ``BENCH_DESIGN_BUDGET`` (default 64) changes the trials;
``--benchmark-disable`` (CI's smoke run) runs 4 of them, to check that the benchmark still works. The
figures are machine-dependent and never asserted.
"""

from __future__ import annotations

import os
import statistics
from pathlib import Path

import pytest

from bench.tune.compare import resolve_comparison
from bench.tune.designs import DesignResult, default_workers, run_design_tune

SPEC = "Tr<=0.35,O<=2,SSE<=0.5"
"""The issue's first_order spec."""
BUDGET = int(os.environ.get("BENCH_DESIGN_BUDGET", "64"))
"""Trials per tune (``--budget``)."""
SMOKE_BUDGET = 4
"""Trials per tune under ``--benchmark-disable``."""
BATCH = 16
"""``--batch``: the comparison's default."""
TARGETS = {"place": 30.0, "lqr": 30.0, "pid": 30.0, "mpc": 120.0}
"""The issue's wall-time target per family, in seconds."""
COMPARE_ROUNDS = 3


class Tune:
    """Runs one family's design tune into a fresh comparison folder per call."""

    def __init__(self, root: Path, controller: str, budget: int) -> None:
        self.root, self.controller, self.budget, self.calls = root, controller, budget, 0
        self.results: dict[int, list[DesignResult]] = {}

    def __call__(self, workers: int | None = None) -> DesignResult:
        self.calls += 1
        plan = resolve_comparison(
            "first_order",
            SPEC,
            self.controller,
            budget=self.budget,
            batch=BATCH,
            out=self.root / f"round{self.calls}",
        )
        (design,) = plan.designs
        count = default_workers(design) if workers is None else workers
        result = run_design_tune(design, workers=count)
        assert result.new == self.budget and len(result.trials) == self.budget
        assert (result.trials["state"] == "COMPLETE").all() and result.best is not None
        self.results.setdefault(count, []).append(result)
        return result


def _budget(benchmark) -> int:
    return SMOKE_BUDGET if benchmark.disabled else BUDGET


@pytest.mark.parametrize("controller", list(TARGETS))
def test_design_tune(benchmark, tmp_path, controller):
    """One family's tune of ``BUDGET`` trials, on the default workers."""
    tune = Tune(tmp_path, controller, _budget(benchmark))
    load = os.getloadavg()[0]
    result = benchmark.pedantic(tune, rounds=1, iterations=1)
    if benchmark.stats is not None:  # None under --benchmark-disable
        (workers,) = tune.results
        phases, n = result.phases, result.new
        rest = result.seconds - phases.sampling - phases.judging - phases.storing
        target = TARGETS[controller]
        verdict = "met" if result.seconds <= target else "not met"
        print(
            f"\n{controller} design tune, {n} trials (batch {BATCH}) on first_order, {workers} worker(s), "
            f"load average {load:.1f} before / {os.getloadavg()[0]:.1f} after:\n"
            f"wall {result.seconds:.1f} s (target {target:g} s: {verdict}), "
            f"CPU {result.cpu_seconds:.1f} s; per trial: judging (design + simulate) "
            f"{1e3 * phases.judging / n:.0f} ms, storing {1e3 * phases.storing / n:.0f} ms, sampling "
            f"{1e3 * phases.sampling / n:.0f} ms; opening, workers and outputs {rest:.1f} s in all"
        )


def test_design_tune_workers(benchmark, tmp_path):
    """``place`` on 2 workers (timed) and in this process (in the untimed setup before each round)."""
    tune = Tune(tmp_path, "place", _budget(benchmark))

    def alone() -> None:
        tune(1)

    benchmark.pedantic(tune, args=(2,), setup=alone, rounds=COMPARE_ROUNDS, iterations=1)
    if benchmark.stats is not None:  # None under --benchmark-disable
        for workers, results in sorted(tune.results.items()):
            wall = statistics.median(r.seconds for r in results)
            judging = statistics.median(r.phases.judging for r in results)
            print(
                f"\nplace, {tune.budget} trials, {workers} worker(s): median {wall:.1f} s wall, judging "
                f"{judging:.1f} s (of {len(results)})"
            )
        one, two = (statistics.median(r.seconds for r in tune.results[w]) for w in (1, 2))
        print(f"wall time ratio, 2 workers over 1: {two / one:.2f} (load average {os.getloadavg()[0]:.1f})")
