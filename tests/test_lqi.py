"""LQR with integral action (``lqi``, issue 17) against references computed here, independently.

The plants' matrices are written out from their equations (forward Euler of ``x' = -a x + b u`` and
of ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``), the Riccati equations are solved with scipy, the step
response comes from ``scipy.signal``, and the offset of plain LQR under a load from its steady-state
equations.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import control
import numpy as np
import optuna
import pytest
import scipy.linalg
import scipy.signal

from bench.core.harness import simulate
from bench.core.metrics import evaluate
from common.errors import ConfigError
from controllers import DecayTarget, LQISettings, LQRSettings, get_controller, make_controller
from controllers.lqi import INTEGRATOR_WEIGHT
from plants import Plant, make_plant
from plants.ops import Ops
from scenarios.disturbances import Disturbances

DRAWS = 50
"""Seeded points drawn from each plant's search space."""
WIDE = 1e3
"""Input bound that no command of these tests reaches: the loop is linear."""


def _matrices(plant: Plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous ``(A, B, C)`` of the linear plants, from their equations (not from CasADi)."""
    p = plant.params
    if plant.name == "first_order":
        return np.array([[-p["a"]]]), np.array([[p["b"]]]), np.array([[1.0]])
    wn, zeta = p["wn"], p["zeta"]
    A = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    return A, np.array([[0.0], [wn**2]]), np.array([[1.0, 0.0]])


def _augmented(plant: Plant, *, discrete: bool) -> tuple[np.ndarray, np.ndarray]:
    """The plant with ``z' = r - y`` (continuous) or forward Euler of it and of the plant (discrete)."""
    A, B, C = _matrices(plant)
    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, 1))], [-C, np.zeros((1, 1))]])
    Ba = np.vstack([B, [[0.0]]])
    if discrete:
        return np.eye(n + 1) + plant.dt * Aa, plant.dt * Ba
    return Aa, Ba


def _dlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


def _weights(plant: Plant) -> tuple[tuple[float, ...], np.ndarray, np.ndarray]:
    q = (*(10.0, 1.0, 5.0)[: plant.n_x], 3.0)
    return q, np.diag(q), np.array([[0.2]])


@pytest.mark.parametrize("plant_name", ["first_order", "second_order"])
def test_the_gain_is_dlqr_of_the_sampled_augmented_plant_and_the_loop_evolves_by_a_minus_bk(plant_name):
    """The simulated loop, reconstructed sample by sample from the trajectory (``z`` as the sum of
    ``dt e``), is ``w_{k+1} = (A_a - B_a K) w_k``: its poles are those eigenvalues, which the design
    records as ``ln(z) / dt``."""
    plant = make_plant(plant_name).replace(u_low=(-WIDE,), u_high=(WIDE,), y_ref=(0.4,))
    q, Q, R = _weights(plant)
    ctrl = make_controller("lqi", plant, LQISettings(Q=q, R=(0.2,)))
    Aa, Ba = _augmented(plant, discrete=True)
    K = _dlqr(Aa, Ba, Q, R)
    np.testing.assert_allclose(ctrl.gain, K, rtol=1e-8)
    # python-control's integral action integrates y - r per sample, z_pc = -z / dt: its weight is
    # q_z dt^2 and its integrator gain -dt K_z.
    n, dt = plant.n_x, plant.dt
    Q_pc = Q.copy()
    Q_pc[n, n] *= dt**2
    K_pc, _, _ = control.dlqr(Aa[:n, :n], Ba[:n], Q_pc, R, integral_action=_matrices(plant)[2])
    np.testing.assert_allclose(K_pc, np.hstack([K[:, :n], -dt * K[:, n:]]), rtol=1e-8)
    closed = Aa - Ba @ K
    eig = np.linalg.eigvals(closed)
    assert np.all(np.abs(eig) < 1)
    recorded = _poles(ctrl)  # 6 significant digits where complex
    np.testing.assert_allclose(
        np.sort_complex(recorded), np.sort_complex(np.log(eig.astype(complex)) / plant.dt), rtol=1e-5
    )

    traj = simulate(plant, ctrl, 120)
    x_ss = np.array([0.4, 0.0][: plant.n_x])  # y = x1 = r, at rest
    z = np.concatenate([[0.0], plant.dt * np.cumsum(traj.e[:-1, 0])])
    w = np.column_stack([traj.x - x_ss, z])
    np.testing.assert_allclose(w[1:], w[:-1] @ closed.T, atol=1e-12)


def _poles(ctrl: object) -> np.ndarray:
    """The design's recorded closed-loop poles (floats, and ``"a+bj"`` text for complex ones)."""
    poles = ctrl.design["closed_loop_poles"]  # type: ignore[attr-defined]
    return np.array([complex(p) for p in poles])


@pytest.mark.parametrize("plant_name", ["first_order", "second_order"])
def test_the_continuous_design_is_lqr_of_the_augmented_plant_with_z_dot_r_minus_y(plant_name):
    plant = make_plant(plant_name)
    q, Q, R = _weights(plant)
    ctrl = make_controller("lqi", plant, LQISettings(Q=q, R=(0.2,), discrete=False))
    Aa, Ba = _augmented(plant, discrete=False)
    P = scipy.linalg.solve_continuous_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R, Ba.T @ P)
    np.testing.assert_allclose(ctrl.gain, K, rtol=1e-8)
    assert K[0, -1] < 0  # z grows while y < r; the plant's gain is positive, so -K_z z raises u
    eig = np.linalg.eigvals(Aa - Ba @ K)
    np.testing.assert_allclose(np.sort_complex(_poles(ctrl)), np.sort_complex(eig), rtol=1e-5)


def _loaded(steps: int, start: int, size: float) -> Disturbances:
    load = np.zeros((steps, 1))
    load[start:] = size
    return Disturbances(load=load)


@pytest.mark.parametrize("plant_name", ["first_order", "second_order"])
def test_a_constant_load_leaves_no_offset_where_lqr_keeps_its_analytic_one(plant_name):
    """The load-step scenario's disturbance (30 % of the input bound, after the saturation, from
    t = 5 s) over 100 s: LQR settles where ``f(x, u_ss - K (x - x_ss) + d) = 0``, LQI on the reference."""
    plant = make_plant(plant_name)
    steps, d = 2000, 0.3 * plant.u_high[0]
    dist = _loaded(steps, round(5.0 / plant.dt), d)
    lqi = simulate(plant, make_controller("lqi", plant), steps, disturbances=dist)
    lqr_ctrl = make_controller("lqr", plant)
    lqr = simulate(plant, lqr_ctrl, steps, disturbances=dist)
    assert lqi.stop == "" and lqr.stop == ""
    # LQR: 0 = A dx + B (d - K dx), so dx = (A - B K)^-1 (-B d) (Euler's fixed point is f = 0).
    A, B, C = _matrices(plant)
    offset = (C @ np.linalg.solve(A - B @ lqr_ctrl.gain, -B * d))[0, 0]
    assert abs(offset) > 1e-2
    assert lqr.y[-1, 0] == pytest.approx(offset, abs=1e-9)
    assert abs(lqi.y[-1, 0]) < 1e-6
    assert evaluate(lqi, plant.name).SSE < 1e-6  # % of the step from x0 = 1 to 0


def test_on_the_pendulum_a_constant_load_leaves_no_offset_either():
    """Linearised hanging (as lqr), started upright: it swings down and holds pi against 0.6 N m."""
    plant = make_plant("pendulum")
    steps = 1000
    dist = _loaded(steps, 100, 0.3 * plant.u_high[0])
    traj = simulate(plant, make_controller("lqi", plant), steps, disturbances=dist)
    lqr = simulate(plant, make_controller("lqr", plant), steps, disturbances=dist)
    assert traj.stop == ""
    assert abs(traj.e[-1, 0]) < 1e-6 and abs(lqr.e[-1, 0]) > 1e-2


@pytest.mark.parametrize("plant_name", ["first_order", "second_order"])
def test_a_reference_step_overshoots_as_the_closed_loop_transfer_function_predicts(plant_name):
    """From the steady state of r = 0 to r = 0.5, unsaturated: the closed loop with the reference
    as its input, ``w+ = [[A_d - B_d K_x, -B_d K_z], [-dt C, 1]] w + [[B_d (N_u + K_x N_x)], [dt]] r``,
    stepped by scipy.signal; ``N_x``, ``N_u`` from the plants' steady-state equations."""
    nominal = make_plant(plant_name)
    plant = nominal.replace(x0=(0.0,) * nominal.n_x, y_ref=(0.5,), u_low=(-WIDE,), u_high=(WIDE,))
    ctrl = make_controller("lqi", plant)
    A, B, C = _matrices(plant)
    n, dt = A.shape[0], plant.dt
    Ad, Bd = np.eye(n) + dt * A, dt * B
    Kx, Kz = ctrl.gain[:, :n], ctrl.gain[:, n:]
    if plant_name == "first_order":  # 0 = -a x + b u at x = r
        Nx, Nu = np.array([[1.0]]), np.array([[plant.params["a"] / plant.params["b"]]])
    else:  # x = [r, 0], 0 = -wn^2 r + wn^2 u
        Nx, Nu = np.array([[1.0], [0.0]]), np.array([[1.0]])
    Acl = np.block([[Ad - Bd @ Kx, -Bd @ Kz], [-dt * C, np.eye(1)]])
    Bcl = np.vstack([Bd @ (Nu + Kx @ Nx), [[dt]]])
    Ccl = np.hstack([C, np.zeros((1, 1))])
    steps = 600
    _, (response,) = scipy.signal.dstep((Acl, Bcl, Ccl, np.zeros((1, 1)), dt), n=steps)
    predicted = 100 * (response.max() - 1.0)  # a unit step; the integrator makes the final value 1
    traj = simulate(plant, ctrl, steps)
    m = evaluate(traj, plant.name)
    assert m.sat_frac == 0
    assert predicted > 0.1  # the integrator overshoots; compared relatively below
    assert m.O == pytest.approx(predicted, rel=0.01)
    np.testing.assert_allclose(traj.y[:, 0], 0.5 * response[:, 0], atol=1e-9)


@pytest.mark.parametrize("plant_name", ["first_order", "second_order", "pendulum"])
def test_every_sampled_point_gives_a_design_or_a_clear_refusal_and_the_default_lies_inside(plant_name):
    plant, spec = make_plant(plant_name), DecayTarget(K=4.0)
    entry = get_controller("lqi")
    space = entry.space(plant, spec)
    assert space is not None and space.default is not None and space.contains(space.default)
    assert list(space.parameters) == [*(f"Q{i + 1}" for i in range(plant.n_x + 1)), "R1"]
    default = space.settings(entry.settings(), space.default)
    assert make_controller("lqi", plant, default, spec).design == make_controller("lqi", plant).design
    assert default.Q[-1] == INTEGRATOR_WEIGHT

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=17))
    refused = []
    for _ in range(DRAWS):
        trial = study.ask()
        point = space.suggest(trial)
        study.tell(trial, 0.0)
        try:
            ctrl = make_controller("lqi", plant, space.settings(entry.settings(), point), spec)
        except ConfigError as exc:
            assert "lqi" in str(exc) or "LQI design" in str(exc)
            refused.append(str(exc))
            continue
        u = ctrl.make_step(0.0, np.asarray(plant.x0), np.asarray(plant.y_ref))
        assert u.shape == (1,) and np.all(np.isfinite(u))
        assert len(ctrl.design["Q"]) == plant.n_x + 1
    assert not refused, refused


def test_conditional_integration_stops_the_windup_that_none_shows():
    """The PID's windup test: first_order from -1 to 0.6, where the state feedback saturates.
    Back-calculation stops it too, but drags the rise (its integrator cancels the saturated excess
    of the state feedback, not only its own)."""
    plant = make_plant("first_order").replace(x0=(-1.0,), y_ref=(0.6,))
    metrics = {}
    for antiwindup, tt in (("none", None), ("conditional", None), ("back-calculation", 0.2)):
        ctrl = make_controller("lqi", plant, LQISettings(antiwindup=antiwindup, tt=tt))
        assert ctrl.design["antiwindup"] == antiwindup and ctrl.design["tt"] == tt
        metrics[antiwindup] = evaluate(simulate(plant, ctrl, 400), plant.name)
    assert metrics["none"].O > 10 and metrics["conditional"].O < 1
    assert metrics["back-calculation"].O < 1
    assert metrics["back-calculation"].Tr > 2 * metrics["conditional"].Tr


def test_the_integrator_holds_only_while_integrating_pushes_a_saturated_command_further_out():
    r = np.zeros(1)
    plant = make_plant("first_order")  # |u| <= 1
    ctrl = make_controller("lqi", plant)
    kz = ctrl.gain[0, -1]
    u_far = ctrl.make_step(0.0, np.array([-1.0]), r)  # e = 1: the command far above +1
    assert u_far[0] > 1
    np.testing.assert_array_equal(ctrl.make_step(0.05, np.array([-1.0]), r), u_far)  # held
    ctrl.reset()
    u_in = ctrl.make_step(0.0, np.array([-0.01]), r)  # inside the bounds: it integrates dt e
    assert abs(u_in[0]) < 1
    assert ctrl.make_step(0.05, np.array([-0.01]), r)[0] == pytest.approx(u_in[0] - kz * 0.05 * 0.01)

    plant = make_plant("second_order")
    ctrl = make_controller("lqi", plant)
    kz = ctrl.gain[0, -1]
    x = np.array([-0.01, 2.0])  # below the reference (e > 0) and rising fast: u far below -1
    u_low = ctrl.make_step(0.0, x, r)
    assert u_low[0] < -1
    # integrating raises the command, back toward the bound: it integrates
    assert ctrl.make_step(0.05, x, r)[0] == pytest.approx(u_low[0] - kz * 0.05 * 0.01)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        (dict(Q=(1.0,)), "lqi.Q needs 2 diagonal entries (1 states, then 1 integrator(s)) and lqi.R 1"),
        (dict(R=(1.0, 1.0)), "and lqi.R 1 for 'first_order', got 2 and 2"),
        (dict(Q=(1.0, 0.0)), "integrator weight(s) (the last 1) must be > 0"),
    ],
)
def test_weights_of_the_wrong_size_or_an_unweighted_integrator_are_refused(settings, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        make_controller("lqi", make_plant("first_order"), LQISettings(**settings))


def _washout_rhs(x: Sequence[Any], u: Sequence[Any], p: Mapping[str, float], ops: Ops) -> list[Any]:
    return [-x[0] + u[0], x[0] - x[1]]


@pytest.mark.parametrize("discrete", [True, False])
def test_a_plant_with_a_zero_at_s_0_is_refused_saying_why(discrete):
    """``y = x1 - x2``, ``s / (s + 1)^2``: controllable (lqr designs for it), but no constant input
    holds its output off 0, so its integral cannot be steered."""
    washout = Plant(
        "washout",
        _washout_rhs,
        lambda x, p, ops: [x[0] - x[1]],
        ("x1", "x2"),
        ("u",),
        ("y",),
        (-1.0,),
        (1.0,),
        (0.0, 0.0),
        (0.0,),
    )
    make_controller("lqr", washout)
    with pytest.raises(
        ConfigError, match=r"augmented with its integrator is not controllable .* zero at s = 0"
    ):
        make_controller("lqi", washout, LQISettings(discrete=discrete))


def test_back_calculation_needs_its_tracking_time_and_only_it_takes_one():
    with pytest.raises(ConfigError, match=r"back-calculation needs its tracking time lqi.tt"):
        LQISettings(antiwindup="back-calculation")
    with pytest.raises(ConfigError, match=r"lqi.tt is the tracking time"):
        LQISettings(tt=0.2)
    with pytest.raises(ConfigError, match=r"lqi.antiwindup must be one of"):
        LQISettings(antiwindup="clamp")


def test_on_the_pendulum_to_upright_it_catches_a_small_tilt_but_does_not_swing_up_as_lqr():
    """Linearised upright (the reference): from hanging every command of both laws saturates, the
    integrator holds, and lqi applies exactly lqr's inputs; from 0.3 rad both reach upright."""
    upright = make_plant("pendulum").replace(y_ref=(0.0,))
    from_hanging = upright.replace(x0=(math.pi, 0.0))
    lqi = simulate(from_hanging, make_controller("lqi", from_hanging), 400)
    lqr = simulate(from_hanging, make_controller("lqr", from_hanging), 400)
    assert np.all(lqi.saturated) and np.all(lqr.saturated)
    np.testing.assert_array_equal(lqi.u, lqr.u)
    assert np.min(np.abs(lqi.e[200:, 0])) > 0.1  # never near the top in the last 10 s
    tilted = upright.replace(x0=(0.3, 0.0))
    for name in ("lqi", "lqr"):
        traj = simulate(tilted, make_controller(name, tilted), 400)
        assert abs(traj.e[-1, 0]) < 1e-6, name


@pytest.mark.parametrize(
    ("plant_name", "steps"), [("first_order", 200), ("second_order", 400), ("pendulum", 200)]
)
def test_lqi_reaches_the_reference_on_every_plant_as_lqr_does(plant_name, steps):
    """The paper's test conditions; on the pendulum from upright to hanging, as lqr."""
    plant = make_plant(plant_name)
    for name, settings in (("lqi", None), ("lqr", LQRSettings())):
        traj = simulate(plant, make_controller(name, plant, settings), steps)
        m = evaluate(traj, plant.name, angle=plant.angle_outputs[0])
        assert traj.stop == "" and m.SSE < 0.05, (name, m)
