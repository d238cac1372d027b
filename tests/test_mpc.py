"""MPC against answers that do not come from the MPC: discrete LQR, the bounds, the reference."""

from __future__ import annotations

import math
from typing import Any

import control
import numpy as np
import pytest

from controllers import STATUS_OK, MPCSettings, make_controller
from controllers.lqr import weights
from plants import ConfigError, Plant, equilibrium, linearise, make_plant, wrap_angle

SOLVERS_LINEAR = ("auto", "qrqp", "osqp", "sqp", "ipopt")


def lqr_input(plant: Plant, x: np.ndarray) -> np.ndarray:
    """``u_ss - K (x - x_ss)``, ``K`` from ``control.dlqr`` at the reference, angle errors wrapped."""
    x_ss, u_ss = equilibrium(plant)
    lin = linearise(plant, x_ss, u_ss, discrete=True)
    K, _, _ = control.dlqr(lin.A, lin.B, *weights(plant, None, None))
    error = np.where(plant.angle_states, wrap_angle(x - x_ss), x - x_ss)
    return u_ss - K @ error


def closed_loop(
    plant: Plant, settings: MPCSettings, steps: int = 400
) -> tuple[np.ndarray, list[np.ndarray], list[str]]:
    """Simulate from the plant's x0; returns the final state, the commands and the statuses."""
    ctrl = make_controller("mpc", plant, settings)
    x, r = np.array(plant.x0), np.array(plant.y_ref)
    commands, statuses = [], []
    for k in range(steps):
        u = ctrl.make_step(k * plant.dt, x, r)
        commands.append(u)
        statuses.append(ctrl.status)
        x = plant.step(x, plant.saturate(u))
    return x, commands, statuses


# -- 1. without active bounds, MPC with the Riccati terminal cost is LQR ------------------------------
@pytest.mark.parametrize(("solver", "horizon"), [*((s, 20) for s in SOLVERS_LINEAR), ("auto", 1)])
@pytest.mark.parametrize(
    ("plant", "x"),
    [
        (make_plant("first_order"), [0.05]),
        (make_plant("second_order"), [0.05, -0.02]),
        (make_plant("first_order").replace(y_ref=(0.5,)), [0.53]),
    ],
    ids=["first_order", "second_order", "first_order_ref_0.5"],
)
def test_unconstrained_first_input_is_dlqr(plant: Plant, x: list[float], solver: str, horizon: int) -> None:
    # With the DARE's P as terminal cost, any horizon (even one sample) gives the infinite-horizon law.
    ctrl = make_controller("mpc", plant, MPCSettings(horizon=horizon, solver=solver))
    u = ctrl.make_step(0.0, np.array(x), np.array(plant.y_ref))
    assert ctrl.status == STATUS_OK
    low, high = plant.bounds
    assert ctrl.plan is not None and np.all(ctrl.plan > low) and np.all(ctrl.plan < high), "a bound binds"
    np.testing.assert_allclose(u, lqr_input(plant, np.array(x)), atol=1e-6)


def test_long_horizon_without_terminal_cost_approaches_dlqr() -> None:
    # The finite-horizon Riccati recursion converges to the DARE: the terminal cost matters less and less.
    plant, x = make_plant("second_order"), np.array([0.05, -0.02])
    ctrl = make_controller("mpc", plant, MPCSettings(horizon=200, terminal="none"))
    np.testing.assert_allclose(ctrl.make_step(0.0, x, np.zeros(1)), lqr_input(plant, x), atol=1e-6)
    short = make_controller("mpc", plant, MPCSettings(horizon=3, terminal="none"))
    assert np.abs(short.make_step(0.0, x, np.zeros(1)) - lqr_input(plant, x))[0] > 1e-3


# -- 2. the MPC's own command respects the bounds where they bind -----------------------------------
@pytest.mark.parametrize(("name", "horizon"), [("first_order", 20), ("second_order", 20), ("pendulum", 40)])
def test_commands_within_bounds(name: str, horizon: int) -> None:
    plant = make_plant(name)
    _, commands, statuses = closed_loop(plant, MPCSettings(horizon=horizon), steps=100)
    assert set(statuses) == {STATUS_OK}
    u = np.array(commands)
    low, high = plant.bounds
    assert np.all(u >= low - 1e-9) and np.all(u <= high + 1e-9)
    assert np.any(np.isclose(u, low) | np.isclose(u, high)), "the bounds never bind: the test proves nothing"


# -- 3. the closed loop reaches the reference -------------------------------------------------------
@pytest.mark.parametrize(("name", "horizon"), [("first_order", 20), ("second_order", 20), ("pendulum", 40)])
def test_closed_loop_reaches_reference(name: str, horizon: int) -> None:
    plant = make_plant(name)
    x, _, statuses = closed_loop(plant, MPCSettings(horizon=horizon))
    assert set(statuses) == {STATUS_OK}
    y0, y_ref = plant.output(np.array(plant.x0)), np.array(plant.y_ref)
    step = np.abs(plant.error(y_ref, y0))
    assert np.all(np.abs(plant.error(y_ref, plant.output(x))) < 0.005 * step)


def test_pendulum_leaves_the_upright_antipode() -> None:
    # Upright, the wrapped error jumps between +pi and -pi; the shifted reference keeps a gradient there.
    plant = make_plant("pendulum")
    ctrl = make_controller("mpc", plant, MPCSettings())
    u = ctrl.make_step(0.0, np.zeros(2), np.array([math.pi]))
    assert ctrl.status == STATUS_OK and abs(u[0]) > 0.5


def test_reset_repeats_the_episode() -> None:
    plant = make_plant("pendulum")
    ctrl = make_controller("mpc", plant, MPCSettings())
    runs = []
    for _ in range(2):
        ctrl.reset()
        x, us = np.array(plant.x0), []
        for k in range(15):
            us.append(ctrl.make_step(k * plant.dt, x, np.array(plant.y_ref)))
            x = plant.step(x, plant.saturate(us[-1]))
        runs.append(np.array(us))
    np.testing.assert_array_equal(runs[0], runs[1])


# -- 4. a failed solve falls back, finitely, and says so --------------------------------------------
class FaultySolver:
    """Wraps a CasADi solver; ``mode`` is ``"raise"``, ``"fail"`` (success False) or ``"nan"``."""

    def __init__(self, solver: Any, mode: str) -> None:
        self.solver, self.mode = solver, mode

    def call(self, args: list[Any]) -> list[Any]:
        if self.mode == "raise":
            raise RuntimeError("forced failure")
        out = self.solver.call(args)
        if self.mode == "nan":
            out[0] = out[0] * float("nan")
        return list(out)

    def stats(self) -> dict[str, Any]:
        stats = dict(self.solver.stats())
        if self.mode == "fail":
            stats.update(success=False, return_status="forced failure")
        return stats


@pytest.mark.parametrize("mode", ["raise", "fail", "nan"])
@pytest.mark.parametrize("name", ["second_order", "pendulum"])
def test_failure_without_plan_applies_lqr(name: str, mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    plant = make_plant(name)
    ctrl = make_controller("mpc", plant, MPCSettings(horizon=10))
    monkeypatch.setattr(ctrl.backend, "solver", FaultySolver(ctrl.backend.solver, mode))
    x = np.array(plant.x0) + 0.1  # pendulum: near upright, where the error wraps
    u = ctrl.make_step(0.0, x, np.array(plant.y_ref))
    assert ctrl.status != STATUS_OK and "LQR" in ctrl.status
    assert np.all(np.isfinite(u))
    np.testing.assert_allclose(u, lqr_input(plant, x), atol=1e-9)


@pytest.mark.parametrize("mode", ["raise", "fail", "nan"])
def test_failure_after_success_applies_previous_plan(mode: str, monkeypatch: pytest.MonkeyPatch) -> None:
    plant = make_plant("second_order")
    ctrl = make_controller("mpc", plant, MPCSettings(horizon=10))
    x, r = np.array(plant.x0), np.zeros(1)
    ctrl.make_step(0.0, x, r)
    assert ctrl.status == STATUS_OK and ctrl.plan is not None
    plan = ctrl.plan.copy()
    monkeypatch.setattr(ctrl.backend, "solver", FaultySolver(ctrl.backend.solver, mode))
    for age in (1, 2):
        u = ctrl.make_step(age * plant.dt, x, r)
        assert ctrl.status.startswith("fallback") and np.all(np.isfinite(u))
        np.testing.assert_array_equal(u, plan[age])
    monkeypatch.undo()
    ctrl.make_step(3 * plant.dt, x, r)
    assert ctrl.status == STATUS_OK, "the controller recovers once the solver does"


def test_non_finite_state_gives_finite_input() -> None:
    plant = make_plant("first_order").replace(y_ref=(0.5,))
    ctrl = make_controller("mpc", plant, MPCSettings(horizon=10))
    _, u_ss = equilibrium(plant)
    u = ctrl.make_step(0.0, np.array([float("nan")]), np.array([0.5]))
    assert "not finite" in ctrl.status
    np.testing.assert_array_equal(u, u_ss)
    ctrl.make_step(0.0, np.array([0.2]), np.array([0.5]))
    assert ctrl.status == STATUS_OK and ctrl.plan is not None
    u = ctrl.make_step(0.0, np.array([float("inf")]), np.array([0.5]))
    assert "not finite" in ctrl.status
    np.testing.assert_array_equal(u, ctrl.plan[1])


# -- 5. settings that cannot work are refused -------------------------------------------------------
@pytest.mark.parametrize("solver", ["qrqp", "daqp", "osqp"])
def test_qp_solver_on_nonlinear_plant_is_refused(solver: str) -> None:
    with pytest.raises(ConfigError, match="nonlinear"):
        make_controller("mpc", make_plant("pendulum"), MPCSettings(solver=solver))


def test_wrong_weight_size_is_refused() -> None:
    with pytest.raises(ConfigError, match="Q needs 2"):
        make_controller("mpc", make_plant("second_order"), MPCSettings(Q=(1.0,)))


def test_wrong_state_shape_is_refused() -> None:
    ctrl = make_controller("mpc", make_plant("second_order"), MPCSettings(horizon=5))
    with pytest.raises(ValueError, match="shape"):
        ctrl.make_step(0.0, np.zeros(3), np.zeros(1))
