"""Training throughput with integral action (``observation=integral`` or ``increment``) against the
paper's observation, measured side by side: issue 17's target is at least 90 % of today's
agent-steps per second.

``pytest benchmarks/test_bench_integral.py --benchmark-only -s`` prints both aggregate rates of the
population trainer and ``ratio: X`` (integral action over paper, median of the per-round ratios). The two
observations alternate round by round (the paper's in the benchmark's untimed setup), so that both
see the same load on a shared machine; each rate is of the training loop only
(:attr:`~controllers.td3.train.TrainedAgent.seconds`, models built and exported outside it), with one
gradient step per environment step after ``learning_starts`` and one thread.
"""

from __future__ import annotations

import dataclasses
import statistics

import pytest
import torch

from controllers.td3.agent import AgentConfig, default_config
from controllers.td3.population import train_population
from controllers.td3.settings import TD3Hyperparameters
from plants import make_plant

STEPS = 2000
"""Environment steps per agent and round."""
HYPER = TD3Hyperparameters(learning_starts=128)
"""Learning from (almost) the start, so that nearly every step carries a gradient step."""
ROUNDS = 5


def _configs(population: int, observation: str) -> list[AgentConfig]:
    plant = make_plant("first_order")
    base = default_config(plant, 4.0, total_steps=STEPS, hyper=HYPER, threads=1)
    return [dataclasses.replace(base, seed=seed, observation=observation) for seed in range(population)]


def _rate(configs: list[AgentConfig]) -> float:
    agents = train_population(configs)
    assert all(a.model._n_updates == STEPS - HYPER.learning_starts for a in agents)
    return len(configs) * STEPS / agents[0].seconds


@pytest.mark.parametrize("observation", ["integral", "increment"])
@pytest.mark.parametrize("population", [16, 64])
def test_integral_observation_training_throughput_against_the_papers(benchmark, population, observation):
    torch.set_num_threads(1)
    paper, integral = _configs(population, "paper"), _configs(population, observation)
    paper_rates: list[float] = []
    integral_rates: list[float] = []
    benchmark.pedantic(
        lambda: integral_rates.append(_rate(integral)),
        setup=lambda: paper_rates.append(_rate(paper)),
        rounds=ROUNDS,
        iterations=1,
    )
    assert paper_rates and len(paper_rates) == len(integral_rates)  # one round under --benchmark-disable
    ratios = [i / p for i, p in zip(integral_rates, paper_rates, strict=True)]
    print(
        f"\npopulation of {population}, 1 thread, {len(ratios)} round(s): paper "
        f"{statistics.median(paper_rates):.0f}, {observation} {statistics.median(integral_rates):.0f} "
        f"agent-steps/s (loop, medians)\nratio: {statistics.median(ratios):.3f}"
    )
