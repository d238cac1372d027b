"""The closed-loop harness: one saturation for all, honest records."""

from __future__ import annotations

import numpy as np
import pytest

from bench.harness import NonFiniteCommandError, simulate
from controllers import STATUS_OK
from plants import make_plant


class Constant:
    """A controller that always commands the same input (and may misbehave on purpose)."""

    def __init__(self, u: float, *, nan_at: int | None = None) -> None:
        self.name, self.status, self.u, self.nan_at, self.calls = "constant", STATUS_OK, u, nan_at, 0

    def reset(self) -> None:
        self.calls = 0

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.array([np.nan if self.calls - 1 == self.nan_at else self.u])


def test_commands_are_saturated_by_the_harness_and_both_are_logged():
    plant = make_plant("first_order")
    traj = simulate(plant, Constant(5.0), 20)
    np.testing.assert_array_equal(traj.u_cmd, 5.0)
    np.testing.assert_array_equal(traj.u, 1.0)
    assert traj.saturated.all()
    # The plant advanced with the applied input: x_{k+1} = x_k + dt (-2 x_k + 3 * 1).
    np.testing.assert_allclose(traj.x[1], traj.x[0] + 0.05 * (-2 * traj.x[0] + 3.0))


def test_record_shapes_times_and_errors():
    plant = make_plant("pendulum")
    traj = simulate(plant, Constant(0.0), 30)
    assert traj.x.shape == (30, 2) and traj.u.shape == (30, 1) and traj.y.shape == (30, 1)
    np.testing.assert_allclose(traj.t, np.arange(30) * 0.05)
    np.testing.assert_allclose(traj.e, plant.error(traj.r, traj.y))
    assert np.all(traj.step_s > 0) and traj.status == ("ok",) * 30


def test_a_non_finite_command_is_never_applied():
    with pytest.raises(NonFiniteCommandError, match="step 3"):
        simulate(make_plant("first_order"), Constant(0.5, nan_at=3), 10)


def test_reference_per_step_and_reset_between_episodes():
    plant = make_plant("first_order")
    ctrl = Constant(0.0)
    r = np.linspace(0, 1, 15)[:, None]
    traj = simulate(plant, ctrl, 15, reference=r, x0=np.array([0.5]))
    np.testing.assert_array_equal(traj.r, r)
    assert traj.x[0, 0] == 0.5 and ctrl.calls == 15
    simulate(plant, ctrl, 5)
    assert ctrl.calls == 5
    with pytest.raises(ValueError, match="reference must have shape"):
        simulate(plant, ctrl, 5, reference=np.zeros((4, 1)))
