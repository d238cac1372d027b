"""PID against analytic answers: the IMC PI's exact error decay, its discrete poles, the placed poles
of the pendulum, anti-windup against windup, and the unsaturated command."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pytest

from bench.core.harness import simulate
from bench.core.metrics import evaluate
from controllers import DecayTarget, PIDSettings, make_controller
from controllers.pid import derive_gains, transfer_function
from plants import ConfigError, Plant, make_plant
from plants.ops import Ops


def _pid(plant: Plant, K: float, **settings: Any):
    return make_controller("pid", plant, PIDSettings(**settings), DecayTarget(K=K))


def _from_rest(step: float = 0.5) -> Plant:
    # From rest at the zero-input equilibrium to y_r = 0.5: the integrator's zero start is then
    # consistent with the plant's state (no initial transient of the cancelled pole), and the
    # largest command, kp * 0.5 = K / 6, stays inside |u| <= 1 for K <= 6, so the loop is linear.
    return make_plant("first_order").replace(x0=(0.0,), y_ref=(step,))


@pytest.mark.parametrize("K", [1.0, 4.0])
def test_the_imc_pi_on_first_order_gives_the_rise_time_of_e_dot_plus_k_e(K):
    plant = _from_rest()
    ctrl = _pid(plant, K)
    a, b = plant.params["a"], plant.params["b"]
    assert ctrl.design["rule"] == "imc"
    assert (ctrl.design["kp"], ctrl.design["ki"], ctrl.design["kd"]) == pytest.approx((K / b, K * a / b, 0))
    traj = simulate(plant, ctrl, round(12 / K / plant.dt) + 50)
    assert np.all(traj.u_cmd == traj.u), "the test condition must not saturate"
    m = evaluate(traj, plant.name)
    assert m.Tr == pytest.approx(math.log(10) / K, rel=0.05)
    assert m.SSE < 0.5 and m.O == pytest.approx(0.0, abs=1e-4)  # monotone: past the final mean only


@pytest.mark.parametrize("K", [1.0, 4.0])
def test_the_discrete_loop_has_the_euler_poles_and_the_error_decays_geometrically(K):
    plant = _from_rest()
    ctrl = _pid(plant, K)
    a, b, h, r = plant.params["a"], plant.params["b"], plant.dt, 0.5
    kp, ki = ctrl.design["kp"], ctrl.design["ki"]
    # Closed loop in (x, I) by hand: x+ = (1 - a h) x + b h (kp (r - x) + I), I+ = I + h ki (r - x).
    A = np.array([[1 - a * h - b * h * kp, b * h], [-h * ki, 1.0]])
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvals(A).real), np.sort([1 - a * h, 1 - K * h]), rtol=1e-12
    )
    traj = simulate(plant, ctrl, 60)
    k = np.arange(60)
    # From rest the plant's pole is not excited: e_k = r (1 - K h)^k exactly.
    np.testing.assert_allclose(r - traj.y[:, 0], r * (1 - K * h) ** k, rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize("K", [1.0, 2.0, 5.0])
def test_the_pendulum_gains_place_the_linearised_loop_on_minus_k_one_and_a_half_k_two_k(K):
    plant = make_plant("pendulum")
    num, den = transfer_function(plant)
    np.testing.assert_allclose(num, [3.0], rtol=1e-12)  # 3 / (m l^2) over s^2 + 3 g / (2 l), hanging
    np.testing.assert_allclose(den, [1.0, 0.0, 15.0], rtol=1e-12, atol=1e-12)
    d = _pid(plant, K).design
    assert d["rule"] == "place"
    # s (s^2 + 15) + 3 (kd s^2 + kp s + ki), the ideal PID's characteristic polynomial
    char = np.polyadd(np.polymul([1, 0], den), 3.0 * np.array([d["kd"], d["kp"], d["ki"]]))
    np.testing.assert_allclose(np.sort(np.roots(char).real), [-2 * K, -1.5 * K, -K], rtol=1e-9)
    np.testing.assert_allclose(np.roots(char).imag, 0, atol=1e-6 * K)


@pytest.mark.parametrize("a", [-1.0, 0.0])
def test_an_unstable_or_integrating_first_order_plant_gets_a_pi_with_placed_poles(a):
    K, b = 2.0, 0.5
    g = derive_gains(np.array([b]), np.array([1.0, a]), K)
    assert g.rule == "place" and g.kd == 0.0
    char = np.polyadd([1.0, a, 0.0], b * np.array([g.kp, g.ki]))  # s (s + a) + b (kp s + ki)
    np.testing.assert_allclose(np.sort(np.roots(char).real), [-1.5 * K, -K], rtol=1e-12)


def test_the_imc_pid_on_a_damped_second_order_plant_cancels_its_poles():
    plant = make_plant("second_order").with_params(wn=2.0, zeta=0.5)  # 4 / (s^2 + 2 s + 4)
    K = 3.0
    d = _pid(plant, K).design
    assert d["rule"] == "imc"
    assert (d["kd"], d["kp"], d["ki"]) == pytest.approx((K / 4, K * 2 / 4, K * 4 / 4), rel=1e-12)
    char = np.polyadd(np.polymul([1, 0], [1, 2, 4]), 4.0 * np.array([d["kd"], d["kp"], d["ki"]]))
    expected = np.roots(np.polymul([1, K], [1, 2, 4]))  # (s + K)(s^2 + 2 s + 4)
    np.testing.assert_allclose(np.sort_complex(np.roots(char)), np.sort_complex(expected), rtol=1e-9)
    assert _pid(plant.with_params(zeta=0.2), K).design["rule"] == "place"  # lightly damped: not cancelled


def _overshoot(plant: Plant, K: float, antiwindup: str) -> tuple[float, float]:
    traj = simulate(plant, _pid(plant, K, antiwindup=antiwindup), 400)
    m = evaluate(traj, plant.name)
    assert m.Ts == m.Ts, "the loop must settle for the comparison to mean anything"
    return m.O, m.sat_frac


@pytest.mark.parametrize(
    ("plant", "K"),
    [
        # A large step: u_ss = 0.4 (first order) or 0.8 (second order) leaves little headroom, and
        # the first commands (kp * 1.6 = 2.1, kp * 0.8 + ... = 3.2) are far beyond |u| <= 1.
        (make_plant("first_order").replace(x0=(-1.0,), y_ref=(0.6,)), 4.0),
        (make_plant("second_order").replace(x0=(0.0, 0.0), y_ref=(0.8,)), 4.0),
    ],
    ids=["first_order", "second_order"],
)
def test_anti_windup_keeps_the_overshoot_below_that_of_the_same_pid_without_it(plant, K):
    wound, sat_wound = _overshoot(plant, K, "none")
    back, sat_back = _overshoot(plant, K, "back-calculation")
    conditional, _ = _overshoot(plant, K, "conditional")
    assert sat_wound > 0 and sat_back > 0, "the step must saturate the input"
    assert wound > 10.0  # real windup: the variant without anti-windup overshoots clearly
    assert back < 0.6 * wound and conditional < 0.6 * wound


def test_the_command_is_returned_unsaturated_and_the_first_derivative_is_zero():
    plant = make_plant("first_order")  # x0 = 1 to y_r = 0, |u| <= 1
    K = 20.0
    ctrl = _pid(plant, K)
    traj = simulate(plant, ctrl, 5)
    b = plant.params["b"]
    assert traj.u_cmd[0, 0] == pytest.approx(-K / b)  # kp e with e = -1, no integral, no derivative
    assert traj.u_cmd[0, 0] < -1.0 and traj.u[0, 0] == -1.0
    again = simulate(plant, ctrl, 5)  # reset() clears the integrator, filter and last measurement
    np.testing.assert_array_equal(again.u_cmd, traj.u_cmd)


def test_the_derivative_acts_on_the_measurement_through_the_backward_euler_filter():
    plant = make_plant("second_order")
    ctrl = _pid(plant, 1.0, kp=0.0, ki=0.0, kd=2.0, tf=0.1)
    x = np.array([1.0, 0.0])
    r0, r1 = np.array([0.0]), np.array([5.0])
    assert ctrl.make_step(0.0, x, r0)[0] == 0.0
    # A reference step with the output unchanged moves nothing (no derivative kick) ...
    assert ctrl.make_step(0.05, x, r1)[0] == 0.0
    # ... an output step of 0.1 gives -kd 0.1 / (tf + dt), then decays by tf / (tf + dt) per sample.
    u2 = ctrl.make_step(0.1, x + np.array([0.1, 0.0]), r1)[0]
    u3 = ctrl.make_step(0.15, x + np.array([0.1, 0.0]), r1)[0]
    assert u2 == pytest.approx(-2.0 * 0.1 / 0.15) and u3 == pytest.approx(u2 * 0.1 / 0.15)


def _third_order_rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    return [x[1], x[2], -x[0] - 3 * x[1] - 3 * x[2] + u[0]]  # 1 / (s + 1)^3


def _third_order() -> Plant:
    names = ("x1", "x2", "x3")
    return Plant(
        "third",
        _third_order_rhs,
        lambda x, p, ops: [x[0]],
        names,
        ("u",),
        ("y",),
        (-5.0,),
        (5.0,),
        (0.0, 0.0, 0.0),
        (0.5,),
    )


def test_a_plant_without_a_rule_needs_all_three_gains():
    plant = _third_order()
    with pytest.raises(
        ConfigError, match=r"1 / \(s\^3 \+ 3 s\^2 \+ 3 s \+ 1\): give pid.kp, pid.ki and pid.kd"
    ):
        _pid(plant, 1.0)
    with pytest.raises(ConfigError, match=re.escape("give pid.kp")):
        _pid(plant, 1.0, kp=1.0, ki=0.5)
    ctrl = _pid(plant, 1.0, kp=1.0, ki=0.5, kd=1.0)
    assert ctrl.design["rule"] == "given" and ctrl.design["plant_tf"] is None
    m = evaluate(simulate(plant, ctrl, 1000), plant.name)
    assert m.SSE < 0.5  # integral action reaches the reference


def test_given_gains_replace_the_rules_one_by_one():
    plant = make_plant("first_order")
    d = _pid(plant, 4.0, ki=1.0).design
    assert d["ki"] == 1.0 and d["kp"] == pytest.approx(4.0 / 3) and d["given"] == ["ki"]


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match=re.escape("pid.kp must be a finite number >= 0")):
        PIDSettings(kp=-1.0)
    with pytest.raises(ConfigError, match=re.escape("pid.kd must be a finite number >= 0")):
        PIDSettings(kd=float("nan"))
    with pytest.raises(
        ConfigError, match=re.escape("pid.antiwindup must be one of back-calculation, conditional, none")
    ):
        PIDSettings(antiwindup="clamp")
    with pytest.raises(ConfigError, match=re.escape("pid.tt must be a finite number > 0")):
        PIDSettings(tt=0.0)
    with pytest.raises(ConfigError, match="no effect with antiwindup=none"):
        PIDSettings(tt=1.0, antiwindup="none")
    with pytest.raises(ConfigError, match=re.escape("pid.rule=imc cancels the plant's poles")):
        _pid(make_plant("pendulum"), 2.0, rule="imc")


def test_bench_run_sets_pid_fields_and_records_the_design(tmp_path):
    from bench.cli import main

    out = tmp_path / "run"
    sets = ["--set", "pid.kd=0.5", "--set", "pid.antiwindup=conditional", "--set", "pid.tf=none"]
    args = ["run", "--plant", "second_order", "--controllers", "pid", "--out", str(out), "--no-progress"]
    assert main([*args, *sets]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["controllers"]["pid"]["kd"] == 0.5 and config["controllers"]["pid"]["tf"] is None
    design = config["designs"]["pid"]
    assert design["kd"] == 0.5 and design["given"] == ["kd"] and design["antiwindup"] == "conditional"
    assert design["tf"] == pytest.approx(0.1) and design["plant_tf"]["text"] == "1 / (s^2 + s + 1)"
