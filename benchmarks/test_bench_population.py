"""Training throughput of the population trainer against the SB3 reference, measured side by side.

``pytest benchmarks/test_bench_population.py --benchmark-only -s`` prints aggregate agent-steps/s and
``ratio: X`` (population over SB3, both with one gradient step per environment step and one thread).
Each population round is preceded by one SB3 round (in the benchmark's untimed setup), so that both
see the same load on a shared machine; the ratio is of medians. Both timings are of the whole
training call (building the models, the loop, exporting), as a user waits for it.
"""

from __future__ import annotations

import statistics
import time

import pytest

from controllers.td3.population import measure_throughput, train_population
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.train import train
from plants import make_plant

POPULATION = 64
"""Agents trained together: the size of peak single-thread throughput here (32-128 are within 10 %)."""
STEPS = 2000
"""Environment steps per agent and round."""
HYPER = TD3Hyperparameters(learning_starts=128)
"""Learning from (almost) the start, so that nearly every step carries a gradient step."""
ROUNDS = 3


def test_population_training_throughput_against_sb3(benchmark):
    plant = make_plant("first_order")
    specs = [(plant, "table1-1", seed) for seed in range(POPULATION)]
    sb3_seconds: list[float] = []

    def sb3_round() -> None:
        start = time.perf_counter()
        agent = train(plant, TrainSettings("table1-1", seed=0, total_steps=STEPS, threads=1, hyper=HYPER))
        sb3_seconds.append(time.perf_counter() - start)
        assert agent.model._n_updates == STEPS - HYPER.learning_starts

    agents = benchmark.pedantic(
        train_population,
        args=(specs, HYPER),
        kwargs={"total_steps": STEPS, "threads": 1},
        setup=sb3_round,
        rounds=ROUNDS,
        iterations=1,
    )
    assert len(agents) == POPULATION
    assert all(a.model._n_updates == STEPS - HYPER.learning_starts for a in agents)
    if benchmark.stats is not None:  # None under --benchmark-disable
        population_rate = POPULATION * STEPS / benchmark.stats.stats.median
        sb3_rate = STEPS / statistics.median(sb3_seconds)
        print(
            f"\npopulation of {POPULATION}, 1 thread: {population_rate:.0f} agent-steps/s (median of "
            f"{ROUNDS}); SB3: {sb3_rate:.0f} steps/s\nratio: {population_rate / sb3_rate:.1f}"
        )


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("population", [16, 64, 256])
def test_population_throughput_by_size(benchmark, population, threads):
    """The curve of throughput against P (training loop only, :func:`measure_throughput`)."""
    rates: list[float] = []
    benchmark.pedantic(
        lambda: rates.append(measure_throughput(population, 1000, threads=threads)),
        rounds=ROUNDS,
        iterations=1,
    )
    assert rates and min(rates) > 0  # one round under --benchmark-disable, ROUNDS otherwise
    print(
        f"\nP={population}, {threads} thread(s): {statistics.median(rates):.0f} agent-steps/s (loop, median)"
    )


@pytest.mark.parametrize("population", [96, 128])
def test_sharded_workers_against_torch_threads(benchmark, population):
    """Two cores two ways, alternating within one run: torch's two intra-op threads in one process
    (``threads=2``) and two single-threaded worker processes of one shard each (``threads=1,
    workers=2``, the bits of one single-threaded process). Prints both medians and ``ratio: X``
    (workers over threads); the workers' timing includes their start and the networks' transfer."""
    threaded: list[float] = []
    sharded: list[float] = []

    def threads_round() -> None:
        threaded.append(measure_throughput(population, 1000, threads=2))

    benchmark.pedantic(
        lambda: sharded.append(measure_throughput(population, 1000, threads=1, workers=2)),
        setup=threads_round,
        rounds=ROUNDS,
        iterations=1,
    )
    assert sharded and threaded and min(sharded + threaded) > 0
    ratio = statistics.median(sharded) / statistics.median(threaded)
    print(
        f"\nP={population}: 2 threads {statistics.median(threaded):.0f}, 2 workers "
        f"{statistics.median(sharded):.0f} agent-steps/s (medians of {len(sharded)})\nratio: {ratio:.2f}"
    )
