"""Offset-free MPC (``ofmpc``, issue 17 item 3) against answers that do not come from it: the steady
state solved by hand, scipy's Riccati equation, the true load, and the plain MPC."""

from __future__ import annotations

import csv
import math

import control
import numpy as np
import pytest
import scipy.linalg

from bench.cli import main
from bench.core.harness import Trajectory, simulate
from bench.core.metrics import evaluate
from controllers import STATUS_OK, Feedforward, MPCSettings, make_controller
from controllers.estimation import KalmanFilter, augmented, require_detectable, steady_state_gain
from controllers.ofmpc import OffsetFreeMPC, noise_model, target
from controllers.settings import OffsetFreeMPCSettings
from plants import ConfigError, Linearisation, Plant, equilibrium, linearise, make_plant
from scenarios.disturbances import Disturbances

STEPS = {"first_order": 200, "second_order": 300, "pendulum": 200}
"""Samples per episode: 10 s, 15 s, 10 s; each settles well within (an MPC step costs milliseconds)."""


def _run(plant: Plant, name: str, steps: int, load: float | None = None) -> Trajectory:
    """``name`` with its default settings, under a constant ``load`` from the start (or none)."""
    controller = make_controller(name, plant)
    dist = Disturbances(load=np.full((steps, plant.n_u), load)) if load is not None else None
    traj = simulate(plant, controller, steps, disturbances=dist)
    assert traj.stop == "" and set(traj.status) == {STATUS_OK}
    return traj


def _sse(plant: Plant, traj: Trajectory) -> float:
    return evaluate(traj, plant.name, angle=plant.angle_outputs[0]).SSE


# -- 1. the target and the estimator's design --------------------------------------------------------
@pytest.mark.parametrize("name", ["first_order", "second_order"])
def test_the_target_solves_the_disturbed_steady_state_equations_of_the_linear_plant(name):
    plant, r, d = make_plant(name), np.array([0.4]), np.array([0.3])
    lin = linearise(plant, discrete=True)
    n_x = plant.n_x
    # [[A - I, B], [C, 0]] (x_s, u_s) = (-B d, r): the discrete steady state, solved by numpy.
    lhs = np.block([[lin.A - np.eye(n_x), lin.B], [lin.C, np.zeros((1, 1))]])
    want = np.linalg.solve(lhs, np.concatenate([-lin.B @ d, r]))
    x_s, u_s = target(Feedforward(plant), r, d)
    np.testing.assert_allclose(np.concatenate([x_s, u_s]), want, atol=1e-12)


def test_the_pendulum_target_holds_the_angle_against_gravity_and_the_load():
    plant, theta_r, d = make_plant("pendulum"), 2.5, np.array([0.3])
    g, m, length = (plant.params[k] for k in ("g", "m", "l"))
    x_s, u_s = target(Feedforward(plant), np.array([theta_r]), d)
    # theta'' = 3 g / (2 l) sin(theta) + 3 (u + d) / (m l^2) = 0 at rest.
    np.testing.assert_allclose(x_s, [theta_r, 0.0], atol=1e-12)
    np.testing.assert_allclose(u_s, [-m * g * length / 2 * math.sin(theta_r) - d[0]], atol=1e-10)
    np.testing.assert_allclose(plant.step(x_s, u_s + d), x_s, atol=1e-12)


@pytest.mark.parametrize("name", ["first_order", "second_order", "pendulum"])
def test_the_stationary_gain_is_the_one_of_scipys_riccati_equation(name):
    plant = make_plant(name)
    noise = noise_model(plant, OffsetFreeMPCSettings())
    A, C = augmented(linearise(plant, *equilibrium(plant), discrete=True))
    M, P = steady_state_gain(A, C, noise, "test")
    # The filtering DARE is the control DARE of the dual pair (A', C').
    P_ref = scipy.linalg.solve_discrete_are(A.T, C.T, noise.process, noise.measurement)
    M_ref = P_ref @ C.T @ np.linalg.inv(C @ P_ref @ C.T + noise.measurement)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(M, M_ref, rtol=1e-8, atol=1e-12)
    L, _, _ = control.dlqe(A, np.eye(len(A)), C, noise.process, noise.measurement)
    np.testing.assert_allclose(L, A @ M, rtol=1e-8, atol=1e-12)  # dlqe's predictor gain
    assert np.all(np.abs(np.linalg.eigvals(A - A @ M @ C)) < 1), "the estimator is not stable"


def test_the_ekf_on_a_linear_plant_converges_to_the_stationary_filter():
    plant = make_plant("second_order")
    noise = noise_model(plant, OffsetFreeMPCSettings())
    A, C = augmented(linearise(plant, discrete=True))
    M, P = steady_state_gain(A, C, noise, "test")
    ekf = KalmanFilter(plant, noise, 10 * P)  # started far from the stationary covariance
    ekf.start(np.array(plant.x0))
    rng = np.random.default_rng(0)
    for _ in range(400):
        ekf.update(rng.uniform(-1, 1, size=1), rng.normal(size=1))
    np.testing.assert_allclose(ekf.covariance, (np.eye(len(A)) - M @ C) @ P, rtol=1e-6, atol=1e-14)


def _lin(A: list[list[float]], B: list[list[float]], C: list[list[float]]) -> Linearisation:
    n_x, n_u = np.shape(B)
    zeros = np.zeros(n_x)
    return Linearisation(
        np.array(A), np.array(B), np.array(C), np.zeros((1, n_u)), zeros, np.zeros(n_u), 0.05
    )


def test_a_disturbance_the_output_cannot_see_is_refused():
    plant = make_plant("second_order")
    # y = x1 - x2 with equal steady gains: a constant input moves no output (a zero at z = 1).
    blind = _lin([[0.9, 0.0], [0.0, 0.8]], [[0.1], [0.2]], [[1.0, -1.0]])
    with pytest.raises(ConfigError, match=r"rank \[\[A - I, B\], \[C, 0\]\] = 2, not 3"):
        require_detectable(plant, blind)
    # An unstable mode that the output does not see: no estimator of the state converges.
    unseen = _lin([[1.1, 0.0], [0.0, 0.5]], [[1.0], [1.0]], [[0.0, 1.0]])
    with pytest.raises(ConfigError, match=r"do not see the mode z = 1\.1"):
        require_detectable(plant, unseen)
    require_detectable(plant, linearise(plant, discrete=True))


# -- 2. a constant load, or a wrong model, leaves no offset ------------------------------------------
@pytest.mark.parametrize(
    ("name", "load", "estimator"),
    [
        ("first_order", 0.3, "auto"),
        ("first_order", 0.3, "ekf"),
        ("second_order", -0.3, "auto"),
        ("second_order", -0.3, "ekf"),
        ("pendulum", 0.6, "auto"),  # the EKF: the pendulum is nonlinear
    ],
)
def test_a_constant_load_leaves_no_offset_and_is_estimated(name, load, estimator):
    plant = make_plant(name)
    plain = _run(plant, "mpc", STEPS[name], load)
    assert _sse(plant, plain) > 1.0, "the plain MPC shows no offset: the test proves nothing"
    controller = make_controller("ofmpc", plant, OffsetFreeMPCSettings(estimator=estimator))
    assert isinstance(controller, OffsetFreeMPC)
    expected = "extended" if name == "pendulum" or estimator == "ekf" else "stationary"
    assert controller.design["estimator"].startswith(expected)
    dist = Disturbances(load=np.full((STEPS[name], 1), load))
    traj = simulate(plant, controller, STEPS[name], disturbances=dist)
    assert traj.stop == "" and set(traj.status) == {STATUS_OK}
    assert _sse(plant, traj) < (0.5 if name == "pendulum" else 0.1)  # % of the step
    assert controller.estimator.disturbance == pytest.approx([load], rel=0.01)


def test_a_wrong_model_leaves_no_offset():
    nominal = make_plant("first_order")
    truth = nominal.with_params(a=2.6, b=2.4)  # the scenario mismatch's 30 %, both ways
    # A reference whose steady input is not zero, so that the wrong gain shows.
    nominal, truth = (p.replace(y_ref=(0.5,)) for p in (nominal, truth))
    plain = simulate(truth, make_controller("mpc", nominal), 200)
    assert _sse(truth, plain) > 1.0
    traj = simulate(truth, make_controller("ofmpc", nominal), 200)
    assert set(traj.status) == {STATUS_OK} and _sse(truth, traj) < 0.1


# -- 3. without a disturbance it is the plain MPC ----------------------------------------------------
@pytest.mark.parametrize("name", ["first_order", "second_order", "pendulum"])
def test_without_a_disturbance_it_follows_the_plain_mpcs_trajectory(name):
    # The estimator starts at the true state (the first measured one) with d_hat = 0; with the exact
    # model its innovation is zero at every sample, so the two problems differ only by d = 0 in the
    # prediction: round-off at most (the trajectories were seen equal bit for bit).
    plant = make_plant(name)
    plain, offset_free = _run(plant, "mpc", STEPS[name]), _run(plant, "ofmpc", STEPS[name])
    np.testing.assert_allclose(offset_free.x, plain.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(offset_free.u, plain.u, rtol=0, atol=1e-12)


def test_after_the_first_sample_it_reads_only_the_output():
    plant = make_plant("second_order")
    controllers = [make_controller("ofmpc", plant) for _ in range(2)]
    x, r = np.array(plant.x0), np.array(plant.y_ref)
    for k in range(40):
        garbled = x.copy()
        if k > 0:
            garbled[1] = 100.0 * (-1) ** k  # the velocity, which the output y = x1 does not measure
        u = controllers[0].make_step(k * plant.dt, x, r)
        assert np.array_equal(controllers[1].make_step(k * plant.dt, garbled, r), u)
        x = plant.step(x, plant.saturate(u))


def test_reset_repeats_the_episode():
    plant = make_plant("pendulum")
    controller = make_controller("ofmpc", plant)
    load = Disturbances(load=np.full((40, 1), 0.4))
    first, second = (simulate(plant, controller, 40, disturbances=load) for _ in range(2))
    np.testing.assert_array_equal(first.u, second.u)


# -- 4. settings and the command line ----------------------------------------------------------------
def test_bad_settings_are_refused_with_the_controllers_name():
    with pytest.raises(ConfigError, match=r"ofmpc\.horizon"):
        OffsetFreeMPCSettings(horizon=0)
    with pytest.raises(ConfigError, match=r"ofmpc\.noise_d"):
        OffsetFreeMPCSettings(noise_d=(0.0,))
    with pytest.raises(ConfigError, match=r"^mpc\.horizon"):
        MPCSettings(horizon=0)
    with pytest.raises(ConfigError, match="nonlinear dynamics; use ekf"):
        make_controller("ofmpc", make_plant("pendulum"), OffsetFreeMPCSettings(estimator="kalman"))
    with pytest.raises(ConfigError, match=r"ofmpc\.noise_x needs 2 entries"):
        make_controller("ofmpc", make_plant("second_order"), OffsetFreeMPCSettings(noise_x=(1e-6,)))


def test_bench_run_compares_it_with_the_plain_mpc_under_a_load_step(tmp_path):
    out = tmp_path / "run"
    args = ["run", "--plant", "first_order", "--controllers", "mpc,ofmpc", "--scenario", "load-step"]
    assert main([*args, "--set", "ofmpc.noise_d=1e-3", "--out", str(out), "--no-progress"]) == 0
    sse = {row["controller"]: float(row["SSE"]) for row in csv.DictReader((out / "metrics.csv").open())}
    assert sse["mpc"] > 1.0 and sse["ofmpc"] < 0.1, sse
