"""Metric definitions against analytic answers and python-control's step_info."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from bench.harness import Trajectory
from bench.metrics import evaluate, step_metrics

DT = 0.01


@pytest.mark.parametrize("K", [0.5, 1.0, 4.0])
def test_first_order_decay_matches_analytic_rise_and_settling(K):
    t = np.arange(4000) * DT
    m = step_metrics(t, np.exp(-K * t), 0.0)  # e' = -K e from 1 to 0
    assert m.Tr == pytest.approx(math.log(10) / K, abs=DT)
    assert m.Tr_10_90 == pytest.approx(math.log(9) / K, abs=DT)
    assert m.Ts == pytest.approx(math.log(50) / K, abs=DT)
    assert m.O == 0.0
    assert m.SSE == pytest.approx(100 * math.exp(-K * t[-1]), abs=1e-9)
    assert m.notes == ""


def test_direction_and_size_of_the_step_do_not_matter():
    t = np.arange(2000) * DT
    down = step_metrics(t, np.exp(-t), 0.0)
    up = step_metrics(t, 3 - 5 * np.exp(-t), 3.0)  # from -2 up to 3
    assert (down.Tr, down.Ts, down.O) == (up.Tr, up.Ts, up.O)


def test_underdamped_second_order_matches_analytic_overshoot_and_step_info():
    zeta = 0.5
    sys = control.tf([1], [1, 2 * zeta, 1])
    t = np.arange(4000) * DT
    _, y = control.step_response(sys, t)
    m = step_metrics(t, y, 1.0)
    assert m.O == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)
    info = control.step_info(sys, T=t)  # the final value is 1 here, so both definitions coincide
    assert m.Tr_10_90 == pytest.approx(info["RiseTime"], abs=DT)
    assert m.Ts == pytest.approx(info["SettlingTime"], abs=DT)
    assert m.O == pytest.approx(info["Overshoot"], rel=1e-3)


def test_overshoot_and_settling_are_in_percent_of_the_step():
    t = np.arange(3000) * DT
    y = 0.9 * (1 - np.exp(-t))  # settles 10 % short of the reference
    m = step_metrics(t, y, 1.0)
    assert m.SSE == pytest.approx(10.0, abs=1e-6)
    # within 2 % of the step (0.02) of the final value 0.9: 0.9 e^-t < 0.02 -> t > ln 45
    assert m.Ts == pytest.approx(math.log(45), abs=DT)


def test_never_rising_response_gives_nan_with_a_reason():
    t = np.arange(500) * DT
    m = step_metrics(t, 1 + 0.1 * t, 0.0)  # moves away from the reference
    assert all(math.isnan(v) for v in (m.Tr, m.Tr_10_90, m.Ts, m.O))
    assert "never rises" in m.notes
    assert m.SSE > 100


def test_unsettled_response_gives_nan_settling_time_with_a_reason():
    t = np.arange(1000) * DT
    m = step_metrics(t, 0.3 * np.cos(3 * t), 0.0)  # sustained oscillation around the reference
    assert math.isnan(m.Ts)
    assert "not settled" in m.notes


def test_zero_step_gives_nan():
    m = step_metrics(np.arange(10) * DT, np.zeros(10), 0.0)
    assert math.isnan(m.Tr) and math.isnan(m.SSE) and "zero step" in m.notes


def test_a_step_below_the_minimum_has_no_step_metrics_instead_of_a_huge_percentage():
    t = np.arange(400) * DT
    # A 0.002 step whose output first swings 0.02 past it (an initial velocity): without the
    # minimum this is an overshoot of hundreds of percent of the step.
    y = 0.002 * (1 - np.exp(-t)) + 0.02 * t * np.exp(-3 * t) * 3
    raw = step_metrics(t, y, 0.002)
    assert raw.O > 250
    small = step_metrics(t, y, 0.002, min_step=0.05)
    assert all(math.isnan(v) for v in (small.Tr, small.Tr_10_90, small.Ts, small.O, small.SSE))
    assert "step |y_r - y0| = 0.002 is below the minimum step size 0.05" in small.notes
    # A step at the minimum is measured as before.
    big = step_metrics(t, 25 * y, 0.05, min_step=0.05)
    assert big.Tr == raw.Tr and big.SSE == pytest.approx(raw.SSE)


def test_angle_response_is_measured_toward_the_copy_it_reached():
    t = np.arange(2000) * DT
    theta = -math.pi * (1 - np.exp(-t))  # swings to -pi, the same point as the reference pi
    wrapped = (theta + math.pi) % (2 * math.pi) - math.pi
    m = step_metrics(t, wrapped, math.pi, angle=True)
    assert m.Tr == pytest.approx(math.log(10), abs=DT)
    assert m.SSE < 1e-6


def test_effort_integrals_saturation_and_timing_columns():
    n, dt = 100, 0.05
    u_cmd = np.full((n, 1), 2.0)
    u_cmd[50:] = 0.5
    u = np.clip(u_cmd, -1, 1)
    t = np.arange(n) * dt
    y = np.exp(-t)[:, None]
    traj = Trajectory(
        "c", t, y, y, np.zeros((n, 1)), -y, u_cmd, u, ("ok",) * 99 + ("fallback: x",), np.full(n, 2e-4), dt
    )
    m = evaluate(traj, "p")
    assert m.CE_abs == pytest.approx(50 * dt * 1.0 + 50 * dt * 0.5)
    assert m.CE_sq == pytest.approx(50 * dt * 1.0 + 50 * dt * 0.25)
    assert m.IAE == pytest.approx(np.sum(np.exp(-t)) * dt)
    assert m.sat_frac == pytest.approx(0.5)
    assert m.step_ms_median == pytest.approx(0.2)
    assert m.failed_steps == 1 and "fallback: x" in m.notes


RESPONSE = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE")


def _stopped(n: int, stop: str, dt: float = 0.1) -> Trajectory:
    """A trajectory of ``n`` rows whose last is a stop sample (no input applied there)."""
    t = np.arange(n) * dt
    y = np.linspace(1.0, 3.0, n)[:, None]
    u_cmd = np.full((n, 1), 2.0)
    u = np.clip(u_cmd, -1, 1)
    u_cmd[-1], u[-1] = np.nan, np.nan
    status = ("ok",) * (n - 2) + ("fallback: x",) * min(1, n - 1) + (f"stopped: {stop}",)
    step_s = np.append(np.full(n - 1, 1e-3), np.nan)
    return Trajectory("c", t, y, y, np.zeros((n, 1)), -y, u_cmd, u, status, step_s, dt, stop)


def test_a_stopped_episode_has_nan_response_metrics_and_its_reason():
    stop = "diverged at t = 0.4 s (step 4 of 10): |x| = 3 exceeded the divergence limit 2"
    m = evaluate(_stopped(5, stop), "p")
    assert all(math.isnan(getattr(m, name)) for name in RESPONSE)
    assert m.notes == f"{stop}; response metrics undefined; 1 step(s) not ok, first: fallback: x"
    # Over the 4 applied steps: all clipped, one not ok (the stop sample counts for neither).
    assert m.sat_frac == 1.0 and m.failed_steps == 1 and m.step_ms_median == pytest.approx(1.0)


def test_an_episode_stopped_at_its_first_sample_gives_nan_without_an_error():
    m = evaluate(_stopped(1, "controller returned the non-finite command [nan] at t = 0 s"), "p")
    assert all(math.isnan(v) for v in (m.sat_frac, m.step_ms_median, m.step_ms_p99, m.Tr, m.IAE))
    assert m.failed_steps == 0 and m.notes.startswith("controller returned the non-finite command")


def test_a_sum_beyond_the_float_range_is_nan_with_a_reason():
    n, dt = 20, 0.05
    t = np.arange(n) * dt
    y = np.exp(-t)[:, None]
    u = np.full((n, 1), 1e300)  # finite, but sum u^2 dt is not
    traj = Trajectory("c", t, y, y, np.zeros((n, 1)), -y, u, u, ("ok",) * n, np.full(n, 1e-4), dt)
    m = evaluate(traj, "p")
    assert m.CE_abs == pytest.approx(n * dt * 1e300) and math.isnan(m.CE_sq)
    assert "CE_sq overflowed the float range: NaN" in m.notes
