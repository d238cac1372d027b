"""Solve time of one MPC step, measured along real closed-loop trajectories.

Run with ``pytest benchmarks/test_bench_mpc.py --benchmark-only -s`` (``-s`` shows the printed
medians). Each round times exactly one ``make_step`` call from Python, end to end; between rounds,
untimed, the plant advances with the saturated command, so the warm start and the active bounds are
those of a real episode (e.g. the pendulum falling from upright). Every ``EPISODE`` steps the loop
restarts from the plant's ``x0`` with a reset controller, so cold starts are included in their
honest proportion. Before the next time counts, the previous step must have solved (status "ok").
The figures are machine-dependent and never asserted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from controllers import STATUS_OK, MPCSettings, make_controller
from plants import make_plant

EPISODE = 40
"""Closed-loop steps per episode: the transient from x0, where the solver works hardest."""
CASES = {"first_order": (20, 0.1), "second_order": (20, 0.1), "pendulum": (40, 0.5)}
"""Plant: (horizon in samples, target median per step in ms)."""


class ClosedLoop:
    """Feeds ``make_step`` the states of a closed loop; ``setup`` is the untimed part of a round."""

    def __init__(self, name: str, horizon: int) -> None:
        self.plant = make_plant(name)
        self.ctrl = make_controller("mpc", self.plant, MPCSettings(horizon=horizon))
        self.r = np.array(self.plant.y_ref)
        self.k = EPISODE
        self.x = np.array(self.plant.x0)

    def setup(self) -> tuple[tuple[Any, ...], dict[str, Any]]:
        """Check the step just timed, advance the plant with its command, return the next arguments."""
        if self.k == EPISODE:
            self.ctrl.reset()
            self.k, self.x = 0, np.array(self.plant.x0)
        else:
            self.check()
            assert self.ctrl.plan is not None
            self.x = self.plant.step(self.x, self.plant.saturate(self.ctrl.plan[0]))  # the command sent
            self.k += 1
        return (self.k * self.plant.dt, self.x, self.r), {}

    def check(self) -> None:
        """The step just timed solved as designed."""
        assert self.ctrl.status == STATUS_OK, f"step {self.k}: {self.ctrl.status}"


@pytest.mark.parametrize("name", list(CASES))
def test_mpc_step_along_closed_loop(benchmark, name: str) -> None:
    horizon, target_ms = CASES[name]
    loop = ClosedLoop(name, horizon)
    rounds = 10 * EPISODE
    benchmark.pedantic(loop.ctrl.make_step, setup=loop.setup, rounds=rounds, iterations=1)
    loop.check()
    benchmark.extra_info.update(horizon=horizon, formulation=loop.ctrl.formulation, target_ms=target_ms)
    if benchmark.stats is not None:  # None under --benchmark-disable
        median_ms = benchmark.stats.stats.median * 1e3
        print(
            f"\nmpc on {name} (N={horizon}, {loop.ctrl.formulation}): median {median_ms:.4f} ms per step "
            f"over {rounds} steps of {EPISODE}-step episodes (target {target_ms} ms)"
        )
