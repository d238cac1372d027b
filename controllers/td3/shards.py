"""Shards of a population group trained in worker processes, one single-threaded shard per core.

With ``workers`` > 1, :func:`~controllers.td3.population.train_population` cuts each group into
contiguous shards of agents (:func:`split`) and trains each in a process of its own
(:func:`run`). A shard draws every random number of its group at the group's size and reads its
own rows (:class:`~controllers.td3.population_td3.Rows`), and all other arithmetic is per agent, so
each agent comes out bit for bit as it does when the whole group trains in one single-threaded
process (``tests/test_population.py`` checks it). The shards share nothing while they train.

Why processes beside torch's threads: the networks are tiny (16-32-16), so torch's intra-op
threads split kernels of a few hundred microseconds each and the Python between kernels, the
plants' numpy steps included, runs on one core; two single-threaded processes keep both cores on
whole kernels, and do not wait for each other at every kernel on a busy machine.
``benchmarks/test_bench_population.py`` measures the two side by side: on the 2-core development
machine two workers gave 1.0-1.2 times two threads' agent-steps/s (``docs/performance.md``).
"""

from __future__ import annotations

import queue as queue_module
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from common.signals import start_method, sync_manager, worker_pool
from controllers.td3.population_td3 import Rows

T = TypeVar("T")
R = TypeVar("R")

REPORT_STEPS = 50
"""Environment steps between two progress reports of a worker (each is one message to the parent)."""
POLL_S = 0.2
"""Seconds between two looks of the parent at the workers' progress and health."""


MIN_SHARD = 2
"""Agents a shard holds at least. A batched matrix product of one matrix is not a batch to torch:
it takes another kernel, whose bits differ in the last place (a single-output layer, measured), so
a shard of one agent would not train to its group's bits."""


def split(size: int, workers: int) -> list[Rows]:
    """Contiguous shards of a group of ``size`` agents for ``workers`` processes: as equal as can be,
    the first ones one agent larger, each of at least :data:`MIN_SHARD` agents (so fewer shards than
    ``workers`` for a small group, and one for a group of fewer than two shards' worth)."""
    count = max(1, min(workers, size // MIN_SHARD))
    base, extra = divmod(size, count)
    shards, start = [], 0
    for i in range(count):
        stop = start + base + (i < extra)
        shards.append(Rows(size, start, stop))
        start = stop
    return shards


class Reporter:
    """A worker's side of the progress: agent-steps summed and sent every :data:`REPORT_STEPS` calls."""

    def __init__(self, queue: Any) -> None:
        self.queue, self.pending, self.calls = queue, 0, 0

    def __call__(self, count: int) -> None:
        self.pending += count
        self.calls += 1
        if self.calls % REPORT_STEPS == 0:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.queue.put(self.pending)
            self.pending = 0


def run(train: Callable[[T, Reporter], R], tasks: Sequence[T], on_steps: Callable[[int], None]) -> list[R]:
    """``train(task, reporter)`` for every task, each in a worker process of its own (forked where
    the platform can, so that nothing is imported again), their results in the order of ``tasks``.

    ``on_steps`` is called here with the agent-steps the workers report. An interrupt or a worker's
    death stops every worker (:func:`common.signals.worker_pool`).
    """
    method = start_method()
    with sync_manager(start_method=method) as manager, worker_pool(len(tasks), start_method=method) as pool:
        progress = manager.Queue()
        pending = [pool.apply_async(_call, (train, task, progress)) for task in tasks]
        while not all(result.ready() for result in pending):
            next(r for r in pending if not r.ready()).wait(POLL_S)
            _drain(progress, on_steps)
            pool.check()
        results = [result.get() for result in pending]
        _drain(progress, on_steps)
    return results


def _call(train: Callable[[T, Reporter], R], task: T, progress: Any) -> R:
    reporter = Reporter(progress)
    try:
        return train(task, reporter)
    finally:
        reporter.flush()


def _drain(progress: Any, on_steps: Callable[[int], None]) -> None:
    while True:
        try:
            count = progress.get_nowait()
        except queue_module.Empty:
            return
        on_steps(count)
