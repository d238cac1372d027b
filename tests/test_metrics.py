"""Metric definitions against analytic answers and python-control's step_info."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from bench.core.harness import Trajectory
from bench.core.metrics import evaluate, step_metrics

DT = 0.01


@pytest.mark.parametrize("K", [0.5, 1.0, 4.0])
def test_first_order_decay_matches_analytic_rise_and_settling(K):
    t = np.arange(4000) * DT
    m = step_metrics(t, np.exp(-K * t), 0.0)  # e' = -K e from 1 to 0
    assert m.Tr == pytest.approx(math.log(10) / K, abs=DT)
    assert m.Tr_10_90 == pytest.approx(math.log(9) / K, abs=DT)
    assert m.Ts == pytest.approx(math.log(50) / K, abs=DT)
    # A monotone decay passes its final value (the mean of the last 5 %) by what it still decays there.
    assert m.O == pytest.approx(0.0, abs=1e-4)
    # SSE: the mean of the last 5 % (200 samples) of e^-Kt, a geometric series summed by hand.
    m_tail, r = 200, math.exp(-K * DT)
    tail_mean = math.exp(-K * t[-m_tail]) * (1 - r**m_tail) / (m_tail * (1 - r))
    assert m.SSE == pytest.approx(100 * tail_mean, rel=1e-9, abs=1e-12)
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
    kind = "diverged" if stop.startswith("diverged") else "non-finite"
    return Trajectory("c", t, y, y, np.zeros((n, 1)), -y, u_cmd, u, status, step_s, dt, stop, kind)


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


# -- SSE at the end of the horizon, the load and the noise metrics (issue 17) ----------------------


def test_sse_is_the_mean_of_the_last_five_percent_not_one_noisy_last_sample():
    t = np.arange(400) * DT
    jitter = 0.01 * (-1.0) ** np.arange(400)  # +-1 % of the step on alternate samples, from y0 = 1
    m = step_metrics(t, (1 - jitter[0]) * np.exp(-5 * t) + jitter, 0.0)
    # The last sample alone reads 1 % (its jitter); the 20 samples of the last 5 % cancel: e^-5t is
    # below 1e-7 % there.
    assert m.SSE == pytest.approx(0.0, abs=1e-6)
    assert step_metrics(t, 0.99 * np.exp(-5 * t) + 0.01, 0.0).SSE == pytest.approx(1.0, abs=1e-6)


def _loaded(y: np.ndarray, onset: int, dt: float = DT, size: float = 0.3) -> Trajectory:
    """A trajectory toward 0 of outputs ``y`` with a load of ``size`` from sample ``onset`` on."""
    n = len(y)
    t, u = np.arange(n) * dt, np.zeros((n, 1))
    d = np.zeros((n, 1))
    d[onset:] = size
    y2 = y[:, None]
    return Trajectory("c", t, y2, y2, np.zeros((n, 1)), -y2, u, u, ("ok",) * n, np.full(n, 1e-4), dt, d=d)


def test_a_known_exponential_recovery_from_a_load():
    # Settled at the reference (e^-10t) when a load at t = 4 s kicks the output to D and it recovers
    # as D e^{-a (t - 4)}: dev_peak = 100 D, T_rec = ln(D / 0.02) / a, IAE_load = D dt / (1 - e^{-a dt}).
    n, onset, D, a = 1200, 400, 0.25, 2.0
    t = np.arange(n) * DT
    y = np.exp(-10 * t)
    y[onset + 1 :] += D * np.exp(-a * (t[onset + 1 :] - t[onset + 1]))
    m = evaluate(_loaded(y, onset), "p")
    assert m.dev_peak == pytest.approx(100 * (D + math.exp(-10 * t[onset + 1])), rel=1e-9)
    # The first sample of the load's effect is t[onset + 1]: recovered DT later than the decay alone.
    assert m.T_rec == pytest.approx(math.log(D / 0.02) / a + DT, abs=DT)
    geometric = D * DT / (1 - math.exp(-a * DT))  # the sum of D e^{-a k dt} dt over k >= 0
    assert m.IAE_load == pytest.approx(geometric + DT * np.sum(np.exp(-10 * t[onset:])), rel=1e-3)
    # The step metrics are those of e^-10t before the load (Tr = ln 10 / 10), not of the whole episode.
    assert m.Tr == pytest.approx(math.log(10) / 10, abs=DT) and m.O == pytest.approx(0.0, abs=1e-4)
    assert m.Ts == pytest.approx(math.log(50) / 10, abs=DT)
    # SSE: the mean of the last 60 samples (5 %) of D e^{-a (t - t1)}, a geometric series.
    r, first = math.exp(-a * DT), D * math.exp(-a * (t[-60] - t[onset + 1]))
    assert m.SSE == pytest.approx(100 * first * (1 - r**60) / (60 * (1 - r)), rel=1e-6) and m.notes == ""


def test_an_offset_left_by_a_load_is_not_overshoot_and_does_not_recover():
    # As pole placement under a load: on the reference, then settled at an offset of 20 % of the step.
    n, onset = 1000, 300
    t = np.arange(n) * DT
    y = np.exp(-5 * t)
    y[onset + 1 :] += 0.2 * (1 - np.exp(-3 * (t[onset + 1 :] - t[onset])))
    m = evaluate(_loaded(y, onset), "p")
    whole = step_metrics(t, y, 0.0)  # what the whole episode would report: the offset as overshoot
    assert whole.O > 15 and m.O == pytest.approx(0.0, abs=1e-4)
    assert m.SSE == pytest.approx(20.0, rel=1e-3)
    assert math.isfinite(m.Ts)  # settled before the load and, at the offset, after it
    assert math.isnan(m.T_rec) and "not recovered" in m.notes
    assert m.dev_peak == pytest.approx(20.0, rel=1e-3)


def test_an_episode_that_has_not_settled_after_the_load_has_no_settling_time():
    n, onset = 1000, 500
    t = np.arange(n) * DT
    y = np.exp(-5 * t)
    y[onset + 1 :] += 0.1 * np.sin(4 * t[onset + 1 :])  # still swinging at the end
    m = evaluate(_loaded(y, onset), "p")
    assert math.isnan(m.Ts) and "not settled after the load" in m.notes
    assert m.Tr == pytest.approx(math.log(10) / 5, abs=DT)


def test_a_load_from_the_first_sample_leaves_the_step_metrics_of_the_whole_episode():
    t = np.arange(800) * DT
    y = np.exp(-2 * t)
    m = evaluate(_loaded(y, 0), "p")
    assert m.Tr == step_metrics(t, y, 0.0).Tr and m.T_rec == pytest.approx(math.log(50) / 2, abs=DT)
    assert m.IAE_load == pytest.approx(m.IAE)


def test_without_a_load_the_load_metrics_are_nan_without_a_note():
    t = np.arange(400) * DT
    y = np.exp(-2 * t)[:, None]
    u = np.zeros((400, 1))
    m = evaluate(
        Trajectory("c", t, y, y, np.zeros((400, 1)), -y, u, u, ("ok",) * 400, np.full(400, 1e-4), DT), "p"
    )
    assert all(math.isnan(v) for v in (m.IAE_load, m.dev_peak, m.T_rec)) and m.notes == ""


@pytest.mark.parametrize(("amplitude", "period_samples"), [(0.5, 20), (2.0, 8)])
def test_a_square_wave_input_has_its_known_total_variation(amplitude, period_samples):
    dt, n = 0.05, 400
    k = np.arange(n)
    u = np.where((k // (period_samples // 2)) % 2 == 0, amplitude, -amplitude)[:, None]
    t, y = k * dt, np.exp(-k * dt)[:, None]
    traj = Trajectory("c", t, y, y, np.zeros((n, 1)), -y, u, u, ("ok",) * n, np.full(n, 1e-4), dt)
    m = evaluate(traj, "p")
    jumps = 2 * n // period_samples - 1  # one every half period, the first at sample period/2
    assert m.TV_u == pytest.approx(jumps * 2 * amplitude / (n * dt), rel=1e-12)
    # Over whole periods that is 4 a / T, less the one jump the window's end cuts off.
    assert m.TV_u == pytest.approx(4 * amplitude / (period_samples * dt), rel=2 * period_samples / n)
    # du: `jumps` changes of 2a, alternating in sign (the first down), zero elsewhere.
    mean = -2 * amplitude * (jumps % 2) / (n - 1)
    assert m.du_std == pytest.approx(math.sqrt(jumps * (2 * amplitude) ** 2 / (n - 1) - mean**2), rel=1e-9)
