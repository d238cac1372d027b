"""Classical controllers against analytic answers, and every controller on every plant."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import control
import numpy as np
import pytest

from bench.core.harness import CLIP_TOLERANCE, simulate
from bench.core.metrics import evaluate
from controllers import (
    CONTROLLERS,
    DecayTarget,
    LQRSettings,
    PlaceSettings,
    list_controllers,
    make_controller,
)
from controllers.td3.presets import DEFAULT_PRESETS, get_preset
from plants import ConfigError, Plant, linearise, list_plants, make_plant, register_plant, unregister_plant
from plants.ops import Ops

STEPS = {"first_order": 200, "second_order": 400, "pendulum": 200}


def _run(plant: Plant, name: str, steps: int, settings: Any = None, K: float = 1.0):
    controller = make_controller(name, plant, settings, DecayTarget(K=K))
    traj = simulate(plant, controller, steps)
    return traj, evaluate(traj, plant.name, angle=plant.angle_outputs[0])


@pytest.mark.parametrize("name", ["first_order", "second_order", "pendulum"])
def test_place_puts_the_closed_loop_eigenvalues_on_the_requested_poles(name):
    plant = make_plant(name)
    poles = (-3.0,) if plant.n_x == 1 else (-2.0, -5.0)
    ctrl = make_controller("place", plant, PlaceSettings(poles=poles))
    lin = linearise(plant, [math.pi, 0.0] if name == "pendulum" else None)
    eig = np.linalg.eigvals(lin.A - lin.B @ ctrl.gain)
    np.testing.assert_allclose(np.sort(eig.real), np.sort(poles), rtol=1e-9)
    np.testing.assert_allclose(eig.imag, 0, atol=1e-9)


def test_place_default_poles_come_from_k():
    plant = make_plant("second_order")
    ctrl = make_controller("place", plant, spec=DecayTarget(K=2.0))
    lin = linearise(plant)
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(lin.A - lin.B @ ctrl.gain).real), [-3.0, -2.0])


@pytest.mark.parametrize("K", [0.1, 1.0, 4.0])
def test_place_on_first_order_gives_the_rise_time_of_e_dot_plus_k_e(K):
    plant = make_plant("first_order")
    steps = round(12 / K / plant.dt) + 50  # long enough to settle
    _, m = _run(plant, "place", steps, K=K)
    assert m.Tr == pytest.approx(math.log(10) / K, rel=0.05)
    assert m.SSE < 0.5


def _integrator() -> Plant:
    def rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
        return [u[0]]

    return Plant(
        "integrator", rhs, lambda x, p, ops: [x[0]], ("x",), ("u",), ("y",), (-10.0,), (10.0,), (1.0,), (0.0,)
    )


@pytest.mark.parametrize(("q", "r"), [(1.0, 1.0), (4.0, 0.25), (10.0, 0.1)])
def test_lqr_on_a_scalar_integrator_matches_the_analytic_gain(q, r):
    plant = _integrator()
    cont = make_controller("lqr", plant, LQRSettings(Q=(q,), R=(r,), discrete=False))
    assert cont.gain[0, 0] == pytest.approx(math.sqrt(q / r), rel=1e-10)  # Riccati: P^2 / r = q
    disc = make_controller("lqr", plant, LQRSettings(Q=(q,), R=(r,)))
    h = plant.dt  # x+ = x + h u; scalar DARE: h^2 P^2 - q h^2 P - q r = 0
    P = (q * h**2 + math.sqrt(q**2 * h**4 + 4 * h**2 * q * r)) / (2 * h**2)
    assert disc.gain[0, 0] == pytest.approx(h * P / (r + h**2 * P), rel=1e-10)


def test_lqr_design_agrees_with_python_control_on_the_discretised_model():
    plant = make_plant("second_order")
    ctrl = make_controller("lqr", plant, LQRSettings(Q=(1.0, 2.0), R=(0.5,)))
    Ad = np.eye(2) + plant.dt * np.array([[0, 1], [-1, -1]])  # forward Euler of eq. (10)
    K, _, _ = control.dlqr(Ad, plant.dt * np.array([[0], [1]]), np.diag([1.0, 2.0]), [[0.5]])
    np.testing.assert_allclose(ctrl.gain, K, rtol=1e-10)


def test_feedforward_puts_the_steady_state_on_a_nonzero_reference():
    plant = make_plant("second_order").replace(y_ref=(0.7,))
    for name in ("place", "lqr"):
        traj, _m = _run(plant, name, 600)
        assert traj.y[-1, 0] == pytest.approx(0.7, abs=1e-6)


class _Scripted:
    """Commands a fixed sequence of inputs, whatever the state."""

    name, status = "scripted", "ok"

    def __init__(self, commands: np.ndarray) -> None:
        self.commands, self.k = commands, 0

    def reset(self) -> None:
        self.k = 0

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.k += 1
        return self.commands[self.k - 1]


def _two_inputs() -> Plant:
    def rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
        return [u[0] + 2 * u[1]]

    return Plant(
        "two_inputs",
        rhs,
        lambda x, p, ops: [x[0]],
        ("x",),
        ("a", "b"),
        ("y",),
        (-1.0, 2.0),
        (0.0, 5.0),
        (0.0,),
        (1.0,),
    )


def test_the_harness_applies_exactly_the_bound_to_a_command_beyond_it_and_records_the_command():
    plant = _two_inputs()  # box: a in [-1, 0], b in [2, 5], clipped per channel
    commands = np.array(
        [
            [-5.0, 1.0],
            [-1.0, 2.0],
            [-0.25, 3.5],
            [0.0, 5.0],
            [1e-12, 5 + 1e-9],
            [1e300, -1e300],
            [3e-15, 5 - 4e-15],  # an optimiser's bound: float noise, not a clipped command
            [0.0, 5 + 1e-7],
        ]
    )
    applied = np.array(
        [
            [-1.0, 2.0],
            [-1.0, 2.0],
            [-0.25, 3.5],
            [0.0, 5.0],
            [0.0, 5.0],
            [0.0, 2.0],
            [0.0, 5 - 4e-15],
            [0.0, 5.0],
        ]
    )
    traj = simulate(plant, _Scripted(commands), len(commands))
    np.testing.assert_array_equal(traj.u, applied)  # exactly the bound, not near it
    np.testing.assert_array_equal(traj.u_cmd, commands)  # the command as given, unclipped
    # Clipped by more than CLIP_TOLERANCE of max(1, |u|): 5 + 1e-9 is 2e-10 over (noise), 5 + 1e-7 is not.
    assert CLIP_TOLERANCE == 1e-9
    np.testing.assert_array_equal(traj.saturated, [True, False, False, False, False, True, False, True])
    x = 0.0  # the plant advanced with the applied input, x' = a + 2 b
    for k in range(len(commands)):
        assert traj.x[k, 0] == x
        x += plant.dt * (applied[k, 0] + 2 * applied[k, 1])


@pytest.mark.parametrize("plant_name", list(STEPS))
@pytest.mark.parametrize("name", list_controllers())
def test_every_controller_runs_every_plant_to_the_end_and_its_excess_is_clipped(plant_name, name):
    plant = make_plant(plant_name)
    # A fast spec, so that the first commands saturate; td3 runs at the K of its default agent (it
    # refuses a K no stored agent was trained for).
    K = get_preset(DEFAULT_PRESETS[plant_name]).K if name == "td3" else 20.0
    traj, _m = _run(plant, name, STEPS[plant_name], K=K)
    assert traj.stop == "" and len(traj.t) == STEPS[plant_name]
    assert np.all(np.isfinite(traj.u_cmd))
    low, high = plant.bounds
    above, below = traj.u_cmd > high, traj.u_cmd < low
    if name == "place":  # u = -k x with k from K = 20 starts far beyond the bounds (td3 and mpc stay in them)
        assert np.any(above | below), "no command beyond the bounds: the clipping was not exercised"
    np.testing.assert_array_equal(traj.u[above], np.broadcast_to(high, traj.u.shape)[above])
    np.testing.assert_array_equal(traj.u[below], np.broadcast_to(low, traj.u.shape)[below])
    inside = ~(above | below)
    np.testing.assert_array_equal(traj.u[inside], traj.u_cmd[inside])


@pytest.mark.parametrize("plant_name", list(STEPS))
@pytest.mark.parametrize("name", ["lqr", "mpc"])
def test_lqr_and_mpc_reach_the_reference(plant_name, name):
    plant = make_plant(plant_name)
    _, m = _run(plant, name, STEPS[plant_name])
    assert m.SSE < 0.5, m


def test_invalid_settings_are_refused():
    plant = make_plant("second_order")
    with pytest.raises(ConfigError, match="needs 2 poles"):
        make_controller("place", plant, PlaceSettings(poles=(-1.0,)))
    with pytest.raises(ConfigError, match="negative"):
        PlaceSettings(poles=(1.0, -1.0))
    with pytest.raises(ConfigError, match="R must be"):
        LQRSettings(R=(0.0,))
    with pytest.raises(ConfigError, match="2 and R 1"):
        make_controller("lqr", plant, LQRSettings(Q=(1.0,)))
    with pytest.raises(ConfigError, match="K must be"):
        DecayTarget(K=0.0)
    with pytest.raises(ConfigError, match="valid: place, lqr, mpc, ofmpc, pid, td3"):
        make_controller("pd", plant)


def _tank_rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    # A nonlinear tank (Torricelli outflow) defined only here: h' = (q_in - c sqrt(h)) / area.
    return [(u[0] - p["c"] * (x[0] ** 2 + 1e-6) ** 0.25) / p["area"]]


def _tank() -> Plant:
    return Plant(
        "test_tank",
        _tank_rhs,
        lambda x, p, ops: [x[0]],
        ("h",),
        ("q_in",),
        ("h",),
        (0.0,),
        (2.0,),
        (0.2,),
        (1.0,),
        params={"c": 1.0, "area": 2.0},
    )


@pytest.fixture
def user_plant():
    register_plant("test_tank", _tank)
    yield "test_tank"
    unregister_plant("test_tank")


@pytest.mark.parametrize("name", [n for n in list_controllers() if CONTROLLERS[n].model_based])
def test_a_user_registered_plant_runs_with_every_classical_controller(user_plant, name):
    assert user_plant in list_plants()
    plant = make_plant(user_plant)
    traj, _m = _run(plant, name, 600, K=1.0)
    assert traj.stop == ""
    assert traj.y[-1, 0] == pytest.approx(1.0, abs=0.01)
