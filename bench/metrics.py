"""The paper's response metrics, one definition for every controller.

All step metrics are computed on the *progress* of the first output from its initial value toward the
reference, ``p = (y - y0) / (y_r - y0)``: 0 at the start, 1 on the reference, whatever the direction
or size of the step. For an angle output the reference is taken as the copy ``y_r + 2 pi n`` nearest
the final angle, so a pendulum that swings down either way is measured toward where it went.

python-control's ``step_info`` computes the rise, settling and overshoot figures on ``p``; the
definitions below fix its thresholds so that every figure is in percent of the step size.

- ``Tr``: first sample time at which ``p`` reaches 90 % of its final value (the paper's rise time);
  ``Tr_10_90`` the usual 10-90 % rise time.
- ``Ts``: time after which ``p`` stays within 2 % of the step size around its final value. A response
  that is still outside that band during the last 10 % of the horizon has not settled: NaN.
- ``O``: overshoot of the final value, in percent of the step size. ``SSE``: ``|y_r - y_final|`` in
  percent of the step size (``y_final`` is the last sample).
- ``CE_abs = sum |u| dt`` and ``CE_sq = sum u^2 dt`` over the applied input (the exact integrals for a
  zero-order hold; the paper does not say which it used); ``IAE = sum |e| dt``.
- ``sat_frac``: fraction of the applied steps in which the command was clipped; ``step_ms_*``:
  controller compute time per step, median and 99th percentile.

A step smaller than a stated minimum (``min_step``, in output units: a scenario's ``min_step``, whose
library default is 0.05) gives NaN step metrics and SSE with the reason, because percentages of a
tiny step measure the transients of the initial state rather than a response to the step (a
0.001 step with a 0.01 bump is a 1000 % overshoot). A response that never moves toward the
reference, or a zero step, gives NaN with the reason in ``notes``, never an invented number; so
does an episode the harness stopped because the loop diverged or the controller returned a
non-finite command (:attr:`bench.harness.Trajectory.stop`), and a sum that overflows the float range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import control
import numpy as np

from bench.harness import Trajectory

SETTLING_BAND = 0.02
"""Settling band, as a fraction of the step size."""
SETTLED_TAIL = 0.1
"""Fraction of the horizon at the end that must lie inside the band for a response to count as settled."""
BELOW_MIN_STEP = "is below the minimum step size"
"""Marker in ``notes`` of a response whose step was too small to be measured (:func:`step_metrics`)."""
TIMING_COLUMNS = ("step_ms_median", "step_ms_p99")
"""Columns that measure the machine rather than the closed loop: they differ between identical runs."""


@dataclass(frozen=True)
class StepMetrics:
    """Rise, settling, overshoot and steady-state error of one response (NaN where undefined)."""

    Tr: float
    """Time to 90 % of the final value, s."""
    Tr_10_90: float
    """10 % to 90 % rise time, s."""
    Ts: float
    """2 % settling time, s."""
    O: float  # noqa: E741 - the paper's name
    """Overshoot, % of the step."""
    SSE: float
    """Steady-state error, % of the step."""
    notes: str = ""
    """Why a figure is NaN, if any is."""


@dataclass(frozen=True)
class Metrics:
    """One row of ``metrics.csv``: every metric of one controller's closed-loop response."""

    plant: str
    controller: str
    Tr: float
    Tr_10_90: float
    Ts: float
    O: float  # noqa: E741 - the paper's name
    SSE: float
    CE_abs: float
    """``sum |u| dt`` over the applied input."""
    CE_sq: float
    """``sum u^2 dt`` over the applied input."""
    IAE: float
    """``sum |e| dt``."""
    sat_frac: float
    """Fraction of the applied steps with the command clipped, in [0, 1] (NaN if none was applied)."""
    step_ms_median: float
    """Median controller compute time per step, ms."""
    step_ms_p99: float
    """99th-percentile controller compute time per step, ms."""
    failed_steps: int
    """Applied steps whose controller status was not ``"ok"`` (a stop is reported in ``notes``)."""
    notes: str
    """Explanations of NaN values and failures."""


def progress(y: np.ndarray, y0: float, y_ref: float) -> np.ndarray:
    """Normalised progress ``(y - y0) / (y_ref - y0)``, shape as ``y``; requires ``y_ref != y0``."""
    return (np.asarray(y, dtype=float) - y0) / (y_ref - y0)


def _nearest_copy(y_ref: float, y_final: float) -> float:
    return y_ref + 2 * math.pi * round((y_final - y_ref) / (2 * math.pi))


def _undefined(sse: float, why: str) -> StepMetrics:
    return StepMetrics(math.nan, math.nan, math.nan, math.nan, sse, why)


def step_metrics(
    t: np.ndarray, y: np.ndarray, y_ref: float, *, angle: bool = False, min_step: float = 0.0
) -> StepMetrics:
    """Step-response metrics of a sampled response ``y`` (N,) at times ``t`` (N,) toward ``y_ref``.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times in s, starting at the step.
    y : ndarray, shape (N,)
        Output samples; ``y[0]`` is the initial value.
    y_ref : float
        Reference.
    angle : bool
        The output is an angle in rad: unwrap it and measure toward the nearest copy of ``y_ref``.
    min_step : float
        Smallest ``|y_ref - y[0]|`` (output units) whose step metrics are computed; below it they
        and the SSE are NaN with the reason.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if angle:
        y = np.unwrap(y)
        y_ref = _nearest_copy(y_ref, float(y[-1]))
    step = y_ref - y[0]
    if step == 0:
        return StepMetrics(*(math.nan,) * 5, "zero step: the output starts on the reference")
    if abs(step) < min_step:
        why = f"step |y_r - y0| = {abs(step):.3g} {BELOW_MIN_STEP} {min_step:g}: step metrics undefined"
        return StepMetrics(*(math.nan,) * 5, why)
    p = progress(y, y[0], y_ref)
    p_final = float(p[-1])
    sse = abs(1 - p_final) * 100
    if p_final <= 0:
        return _undefined(sse, "never rises: the output ends no closer to the reference than it started")
    tr = control.step_info(p, t, yfinal=p_final, RiseTimeLimits=(0.0, 0.9))
    info = control.step_info(p, t, yfinal=p_final, SettlingTimeThreshold=SETTLING_BAND / p_final)
    tail = max(2, math.ceil(SETTLED_TAIL * len(p)))
    settled = bool(np.all(np.abs(p[-tail:] - p_final) < SETTLING_BAND))
    notes = (
        ""
        if settled
        else (
            f"not settled: leaves the {SETTLING_BAND:.0%} band in the last {SETTLED_TAIL:.0%} of the horizon"
        )
    )
    return StepMetrics(
        Tr=tr["RiseTime"],
        Tr_10_90=info["RiseTime"],
        Ts=info["SettlingTime"] if settled else math.nan,
        O=info["Overshoot"] * p_final,  # step_info's overshoot is relative to the final value
        SSE=sse,
        notes=notes,
    )


def _quantile_ms(step_s: np.ndarray, q: float) -> float:
    return float(np.quantile(step_s, q) * 1e3) if len(step_s) else math.nan


_EPISODE_METRICS = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE")
"""The metrics of the response as a whole: undefined (NaN) for an episode the harness stopped."""


def _response(traj: Trajectory, angle: bool, min_step: float) -> tuple[dict[str, float], list[str]]:
    """The step metrics, effort and IAE of a complete episode, or NaN with the reason if it stopped."""
    if traj.stop:
        return dict.fromkeys(_EPISODE_METRICS, math.nan), [traj.stop, "response metrics undefined"]
    sm = step_metrics(traj.t, traj.y[:, 0], float(traj.r[-1, 0]), angle=angle, min_step=min_step)
    values = {f.name: getattr(sm, f.name) for f in dataclasses.fields(StepMetrics) if f.name != "notes"}
    with np.errstate(over="ignore"):  # an overflow is reported below, not warned about
        values |= {
            "CE_abs": float(np.sum(np.abs(traj.u)) * traj.dt),
            "CE_sq": float(np.sum(traj.u**2) * traj.dt),
            "IAE": float(np.sum(np.abs(traj.e[:, 0])) * traj.dt),
        }
    notes = [sm.notes] if sm.notes else []
    overflowed = [name for name, value in values.items() if math.isinf(value)]
    if overflowed:  # metrics.csv holds finite numbers or NaN with a reason, never an infinity
        values |= dict.fromkeys(overflowed, math.nan)
        notes.append(f"{', '.join(overflowed)} overflowed the float range: NaN")
    return values, notes


def evaluate(traj: Trajectory, plant_name: str, *, angle: bool = False, min_step: float = 0.0) -> Metrics:
    """All metrics of one trajectory, on its first output and all its inputs.

    An episode the harness stopped (:attr:`bench.harness.Trajectory.stop`) has no response: its step
    metrics, ``CE_*`` and ``IAE`` are NaN with the reason in ``notes``. ``sat_frac``, the timings
    and ``failed_steps`` always cover the steps whose input was applied (NaN if there were none).

    Parameters
    ----------
    traj : Trajectory
    plant_name : str
        Recorded in the row.
    angle : bool
        Whether the first output is an angle (see :func:`step_metrics`).
    min_step : float
        Smallest step with step metrics (see :func:`step_metrics`).
    """
    values, notes = _response(traj, angle, min_step)
    applied = traj.applied
    if traj.failed_steps:
        first = next(s for s in traj.status[:applied] if s != "ok")
        notes.append(f"{traj.failed_steps} step(s) not ok, first: {first}")
    return Metrics(
        plant=plant_name,
        controller=traj.controller,
        **values,
        sat_frac=float(np.mean(traj.saturated[:applied])) if applied else math.nan,
        step_ms_median=_quantile_ms(traj.step_s[:applied], 0.5),
        step_ms_p99=_quantile_ms(traj.step_s[:applied], 0.99),
        failed_steps=traj.failed_steps,
        notes="; ".join(notes),
    )
