"""Per-step cost of the TD3 controller: the direct actor evaluation against SB3's ``predict``.

Run with ``pytest benchmarks/test_bench_policy.py --benchmark-only -s`` (``-s`` shows the printed
medians and the ratio). Each round times one ``make_step`` of the shipped default ``first_order``
agent (table1-1), observer included, as the harness calls it; between rounds, untimed, the plant
advances with the saturated command, restarting from ``x0`` with a reset controller every
``EPISODE`` steps, so the observations are those of real episodes. Both paths run in one session on
the same states (they command the same bits, ``tests/test_td3_policy.py``); the second of the pair
prints the ratio of the medians. The batched entry point is timed per observation for a few batch
sizes. The figures are machine-dependent and never asserted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch

from controllers import DecayTarget, make_controller
from controllers.td3.controller import TD3Controller, scale_action
from plants import make_plant

EPISODE = 200
"""Closed-loop steps per episode (``bench run``'s first_order horizon)."""
ROUNDS = 4000
"""Timed steps per path: 20 episodes."""
MEDIANS: dict[str, float] = {}
"""Path: median seconds per step, filled as the paths are measured."""
DEFAULT_SPEC = DecayTarget(K=4.0)
"""first_order's default K: its default agent (table1-1) is the one measured."""


def _predict_step(ctrl: TD3Controller, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``make_step`` as it was before the direct evaluation: the action from SB3's ``predict``."""
    if ctrl._fresh:
        obs, ctrl._fresh = ctrl._observer.reset(x, r), False
    else:
        obs = ctrl._observer.observe(x, r)
    action, _ = ctrl.model.predict(obs, deterministic=True)
    return scale_action(ctrl._plant, np.asarray(action, dtype=float))


class ClosedLoop:
    """Feeds a step function the states of a closed loop; ``setup`` is the untimed part of a round."""

    def __init__(self, path: str) -> None:
        self.plant = make_plant("first_order")
        ctrl = make_controller("td3", self.plant, spec=DEFAULT_SPEC)
        assert isinstance(ctrl, TD3Controller)
        self.ctrl = ctrl
        self.r = np.array(self.plant.y_ref)
        self.k, self.x = EPISODE, np.array(self.plant.x0)
        self.u: np.ndarray | None = None
        direct = ctrl.make_step
        self.step = direct if path == "direct" else lambda *a: _predict_step(ctrl, *a)

    def setup(self) -> tuple[tuple[Any, ...], dict[str, Any]]:
        """Advance the plant with the last command (or restart the episode); the next arguments."""
        if self.k == EPISODE:
            self.ctrl.reset()
            self.k, self.x = 0, np.array(self.plant.x0)
        else:
            assert self.u is not None and np.all(np.isfinite(self.u))
            self.x = self.plant.step(self.x, self.plant.saturate(self.u))
            self.k += 1
        return (self.k * self.plant.dt, self.x, self.r), {}

    def timed(self, t: float, x: np.ndarray, r: np.ndarray) -> None:
        self.u = self.step(t, x, r)


@pytest.mark.parametrize("path", ["predict", "direct"])
def test_td3_step(benchmark, path):
    torch.set_num_threads(1)  # as bench run sets it (run.threads = 1)
    loop = ClosedLoop(path)
    benchmark.group = "td3 make_step, first_order"
    benchmark.pedantic(loop.timed, setup=loop.setup, rounds=ROUNDS, warmup_rounds=50)
    if benchmark.stats is None:  # None under --benchmark-disable: one call, the loop did not advance
        return
    assert abs(loop.x[0] - loop.r[0]) < 0.1  # the timed loop was a working controller
    MEDIANS[path] = benchmark.stats.stats.median
    print(f"\ntd3 make_step via {path}: median {MEDIANS[path] * 1e3:.3f} ms")
    if len(MEDIANS) == 2:
        ratio = MEDIANS["direct"] / MEDIANS["predict"]
        print(f"direct / predict median ratio: {ratio:.3f} ({1 / ratio:.1f}x faster)")


@pytest.mark.parametrize("batch", [1, 10, 100])
def test_td3_batched_actions(benchmark, batch):
    torch.set_num_threads(1)
    ctrl = make_controller("td3", make_plant("first_order"), spec=DEFAULT_SPEC)
    assert isinstance(ctrl, TD3Controller)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((batch, ctrl.policy.observation_size)).astype(np.float32)
    benchmark.group = "td3 actions per batch, first_order"
    actions = benchmark(ctrl.policy.actions, obs)
    assert actions.shape == (batch, 1) and np.all(np.abs(actions) <= 1)
    if benchmark.stats is not None:
        per = benchmark.stats.stats.median / batch
        print(f"\ntd3 actions, batch {batch}: median {per * 1e6:.2f} us per observation")
