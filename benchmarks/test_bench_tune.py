"""Wall time of one batch of ``bench tune``: 32 candidates on ``first_order``, trained as one population.

Run with ``pytest benchmarks/test_bench_tune.py --benchmark-only -s`` (``-s`` shows the printed
figures). The timed call is :func:`bench.tune.run_tune` of ``--spec "Tr<=0.35,O<=2,SSE<=0.5" --budget
32 --batch 32`` into a fresh folder and model store, so it is the whole tune a user waits for: one
batch (Optuna's ask, the training, the evaluation of every candidate through the harness, storing the
best agent, Optuna's tell, ``trials.csv`` and ``best.json``) and the finishing outputs (importances,
``best-run/``, the report). It prints the wall time, the training's aggregate agent-steps/s and the
share of the wall time spent outside the training, split into the evaluation, the finishing and the
rest, and the same in CPU time of the process (all threads), which the load of a shared machine
inflates much less than the wall time (with 1 thread it is about the wall time on an idle core), with
the load average before and after. The issue's target: one batch at 150 000 steps per candidate in
<= 8 min on 2 cores, <= 5 % of it outside the training.

``BENCH_TUNE_STEPS`` (default 150 000, the paper's budget) shortens the training for a quick check;
``BENCH_TUNE_THREADS`` (default 1) is ``--threads``. The second test times the batch with 1 and 2
threads side by side, alternating round by round so both see the same load (``BENCH_TUNE_COMPARE_STEPS``
steps per candidate, default 20 000). The figures are machine-dependent and never asserted.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import bench.tune.loop
import bench.tune.run
import controllers.td3.population
from bench.tune import TuneResult, resolve_tune, run_tune

CANDIDATES = 32
"""``--budget`` and ``--batch``: one batch."""
SPEC = "Tr<=0.35,O<=2,SSE<=0.5"
"""The issue's first_order spec."""
STEPS = int(os.environ.get("BENCH_TUNE_STEPS", "150000"))
"""Training steps per candidate."""
THREADS = int(os.environ.get("BENCH_TUNE_THREADS", "1"))
"""``--threads`` of the first test."""
COMPARE_STEPS = int(os.environ.get("BENCH_TUNE_COMPARE_STEPS", "20000"))
"""Training steps per candidate of the thread comparison."""
COMPARE_ROUNDS = 3


class Timed:
    """Wraps a function and sums the wall time and the process's CPU time (all threads) of its calls."""

    def __init__(self, function: Callable[..., Any]) -> None:
        self.function, self.seconds, self.cpu_seconds = function, 0.0, 0.0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        start, cpu = time.perf_counter(), time.process_time()
        try:
            return self.function(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start
            self.cpu_seconds += time.process_time() - cpu


class OneBatch:
    """Runs the tune of one batch into a fresh folder and model store per call."""

    def __init__(self, root: Path, steps: int) -> None:
        self.root, self.steps, self.calls = root, steps, 0
        self.results: dict[int, list[TuneResult]] = {}

    def __call__(self, threads: int) -> TuneResult:
        self.calls += 1
        folder = self.root / f"round{self.calls}"
        plan = resolve_tune(
            "first_order",
            SPEC,
            budget=CANDIDATES,
            batch=CANDIDATES,
            out=folder / "tune",
            store=folder / "models",
            steps_per_candidate=self.steps,
            threads=threads,
        )
        result = run_tune(plan)
        assert result.new == CANDIDATES and len(result.trials) == CANDIDATES
        assert (folder / "tune" / "report.html").is_file()  # it finished
        self.results.setdefault(threads, []).append(result)
        return result


def test_tune_one_batch(benchmark, tmp_path, monkeypatch):
    """One batch at the paper's budget; also the process's CPU time, which a shared machine's load
    inflates less than the wall time (with 1 thread it is about the wall time on an idle core)."""
    training = Timed(controllers.td3.population.train_population)
    evaluation = Timed(bench.tune.loop.evaluate_agent)
    finishing = Timed(bench.tune.run.finish)
    whole = Timed(OneBatch(tmp_path, STEPS))
    monkeypatch.setattr(controllers.td3.population, "train_population", training)
    monkeypatch.setattr(bench.tune.loop, "evaluate_agent", evaluation)
    monkeypatch.setattr(bench.tune.run, "finish", finishing)
    load = os.getloadavg()[0]
    result = benchmark.pedantic(whole, args=(THREADS,), rounds=1, iterations=1)
    if benchmark.stats is not None:  # None under --benchmark-disable
        wall = result.seconds
        outside = wall - result.training_seconds
        rest = outside - evaluation.seconds - finishing.seconds
        cpu_outside = whole.cpu_seconds - training.cpu_seconds
        print(
            f"\nbench tune, {CANDIDATES} candidates x {STEPS} steps on first_order, {THREADS} thread(s), "
            f"load average {load:.1f} before / {os.getloadavg()[0]:.1f} after:\n"
            f"wall {wall:.1f} s, training {result.training_seconds:.1f} s, "
            f"{result.agent_steps_per_s:.0f} agent-steps/s; outside the training {outside:.1f} s = "
            f"{100 * outside / wall:.2f} % (evaluation {evaluation.seconds:.1f} s, finishing "
            f"{finishing.seconds:.1f} s, Optuna/storing/writing {rest:.1f} s)\n"
            f"CPU time {whole.cpu_seconds:.1f} s, training {training.cpu_seconds:.1f} s "
            f"({CANDIDATES * STEPS / training.cpu_seconds:.0f} agent-steps per CPU second); outside the "
            f"training {cpu_outside:.1f} s = {100 * cpu_outside / whole.cpu_seconds:.2f} %"
        )


def test_tune_one_batch_threads(benchmark, tmp_path):
    """The batch with 2 threads (timed) and with 1 (in the untimed setup before each round)."""
    run = OneBatch(tmp_path, COMPARE_STEPS)

    def one_thread() -> None:
        run(1)

    benchmark.pedantic(run, args=(2,), setup=one_thread, rounds=COMPARE_ROUNDS, iterations=1)
    if benchmark.stats is not None:  # None under --benchmark-disable
        for threads, results in sorted(run.results.items()):
            wall = statistics.median(r.seconds for r in results)
            rate = statistics.median(r.agent_steps_per_s for r in results)
            print(
                f"\n{threads} thread(s), {CANDIDATES} x {COMPARE_STEPS} steps: median {wall:.1f} s wall, "
                f"{rate:.0f} agent-steps/s (of {len(results)})"
            )
        one, two = (statistics.median(r.seconds for r in run.results[t]) for t in (1, 2))
        print(f"wall time ratio, 2 threads over 1: {two / one:.2f}")
