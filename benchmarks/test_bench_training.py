"""Training throughput of the SB3 reference trainer, one gradient step per environment step.

``pytest benchmarks/test_bench_training.py --benchmark-only -s`` prints the figure in steps/s.
"""

from __future__ import annotations

from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.train import train
from plants import make_plant

STEPS = 3000
"""Environment steps per round, all but the first ``batch_size`` with a gradient step."""


def test_sb3_training_throughput(benchmark):
    hyper = TD3Hyperparameters(learning_starts=128)  # learn from (almost) the start: no free steps
    settings = TrainSettings("table1-1", seed=0, total_steps=STEPS, threads=1, hyper=hyper)
    plant = make_plant("first_order")
    agent = benchmark.pedantic(train, args=(plant, settings), rounds=3, iterations=1)
    assert agent.model.num_timesteps == STEPS and agent.model._n_updates == STEPS - 128
    if benchmark.stats is not None:  # None under --benchmark-disable
        print(f"\nSB3 TD3 training, 1 thread: {STEPS / benchmark.stats.stats.median:.0f} steps/s (median)")
