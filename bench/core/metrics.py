"""The paper's response metrics and the disturbance-rejection and noise metrics, one definition for
every controller.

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
- ``O``: overshoot of the final value, in percent of the step size.
- ``SSE``: ``|y_r - y_final|`` in percent of the step size.

The *final value* ``y_final`` of every figure is the mean of the last :data:`SSE_TAIL` (5 %) of the
samples measured (:func:`final_value`), not the last sample: under sensor noise that is one noise
draw, and a settling band drawn around it can exclude a response that has settled (the paper does not
say which it used).
- ``CE_abs = sum |u| dt`` and ``CE_sq = sum u^2 dt`` over the applied input (the exact integrals for a
  zero-order hold; the paper does not say which it used); ``IAE = sum |e| dt``.
- ``TV_u``: total variation of the applied input per second, ``sum |u_k+1 - u_k| / (n dt)`` over the
  ``n`` applied steps (summed over the inputs); ``du_std``: the standard deviation of the
  sample-to-sample change ``u_k+1 - u_k``. Both measure how much of the measurement noise reaches the
  actuator (a square wave of amplitude a and period T has ``TV_u = 4 a / T``).
- ``sat_frac``: fraction of the applied steps in which the command was clipped; ``step_ms_*``:
  controller compute time per step, median and 99th percentile.

**An episode with a load** (a non-zero load disturbance, :attr:`bench.core.harness.Trajectory.load`; its
*onset* is the first sample whose applied input carries it) is measured in two parts. The step
metrics ``Tr``, ``Tr_10_90``, ``Ts`` and ``O`` are those of the response *before* the load (the
samples up to the onset, whose outputs it has not reached yet): measured against the final value of
the whole episode they would count a load's offset as overshoot. ``Ts`` is the settling time of that
part and is NaN, with the reason, unless the response also settles by the end of the horizon (the
same 2 % band and 10 % tail, around the final value): "settled within the horizon" then means before
the load and after it. ``SSE`` is the whole episode's, at its end. After the onset:

- ``IAE_load = sum |e| dt`` from the onset to the end;
- ``dev_peak``: the largest ``|y_r - y|`` from the onset on, in percent of the step size;
- ``T_rec``: the time from the onset after which the output stays within 2 % of the step size around
  the *reference* (0 where it never leaves that band; NaN, with the reason, where it is outside it at
  the end: a controller without integral action that settles at an offset does not recover).

A load present from the first sample (``white`` noise, or a step at time 0) leaves no part before it:
the step metrics are those of the whole episode, and the load metrics cover all of it. In an episode
without a load the three load metrics are NaN with no note (there is nothing to measure).

A step smaller than a stated minimum (``min_step``, in output units: a scenario's ``min_step``, whose
library default is 0.05) gives NaN step metrics, SSE, ``dev_peak`` and ``T_rec`` with the reason,
because percentages of a tiny step measure the transients of the initial state rather than a response
to the step (a 0.001 step with a 0.01 bump is a 1000 % overshoot). A response that never moves toward
the reference, or a zero step, gives NaN with the reason in ``notes``, never an invented number; so
does an episode the harness stopped because the loop diverged or the controller returned a
non-finite command (:attr:`bench.core.harness.Trajectory.stop`), and a sum that overflows the float range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import control
import numpy as np

from bench.core.harness import Trajectory
from reports.schema import (
    BELOW_MIN_STEP,
    COMPLETED,
    LOAD_METRICS,  # the metrics of the response to a load: NaN without one
    NOT_SETTLED,
    STOPPED,
)

SETTLING_BAND = 0.02
"""Settling band, as a fraction of the step size."""
SETTLED_TAIL = 0.1
"""Fraction of the horizon at the end that must lie inside the band for a response to count as settled."""
SSE_TAIL = 0.05
"""Fraction of the samples measured, at their end, whose mean is the final value (:func:`final_value`)."""
BELOW_MIN_STEP_NOTE = "is below the minimum step size"
"""Marker in ``notes`` of a response whose step was too small to be measured (:func:`step_metrics`)."""
TIMING_COLUMNS = ("step_ms_median", "step_ms_p99")
"""Columns that measure the machine rather than the closed loop: they differ between identical runs."""


@dataclass(frozen=True)
class StepMetrics:
    """Rise, settling, overshoot and steady-state error of one response, and its recovery from a load
    (NaN where undefined)."""

    Tr: float
    """Time to 90 % of the final value, s."""
    Tr_10_90: float
    """10 % to 90 % rise time, s."""
    Ts: float
    """2 % settling time, s."""
    O: float  # noqa: E741 - the paper's name
    """Overshoot, % of the step."""
    SSE: float
    """Steady-state error, % of the step (the mean of the last :data:`SSE_TAIL` of the samples)."""
    notes: str = ""
    """Why a figure is NaN, if any is."""
    measured: bool = True
    """Whether the step was measured at all (``False``: a zero step or one below ``min_step``)."""
    dev_peak: float = math.nan
    """Largest distance from the reference from the load's onset on, % of the step (NaN: no load)."""
    T_rec: float = math.nan
    """Time from the load's onset into the 2 % band around the reference for good, s (NaN: no load, or
    not recovered, which ``notes`` says)."""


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
    IAE_load: float
    """``sum |e| dt`` from the load's onset (NaN without a load)."""
    dev_peak: float
    """Peak distance from the reference after the load's onset, % of the step (NaN without a load)."""
    T_rec: float
    """Recovery time from the load's onset into the 2 % band around the reference, s."""
    TV_u: float
    """Total variation of the applied input per second, ``sum |du| / (n dt)``, u/s."""
    du_std: float
    """Standard deviation of the applied input's sample-to-sample change, u."""
    sat_frac: float
    """Fraction of the applied steps with the command clipped, in [0, 1] (NaN if none was applied)."""
    step_ms_median: float
    """Median controller compute time per step, ms."""
    step_ms_p99: float
    """99th-percentile controller compute time per step, ms."""
    failed_steps: int
    """Applied steps whose controller status was not ``"ok"`` (a stop is reported in ``notes``)."""
    outcome: str
    """How the episode ended, one of :data:`reports.schema.OUTCOMES` (``notes`` explains it)."""
    notes: str
    """Explanations of NaN values and failures."""


def progress(y: np.ndarray, y0: float, y_ref: float) -> np.ndarray:
    """Normalised progress ``(y - y0) / (y_ref - y0)``, shape as ``y``; requires ``y_ref != y0``."""
    return (np.asarray(y, dtype=float) - y0) / (y_ref - y0)


def _nearest_copy(y_ref: float, y_final: float) -> float:
    return y_ref + 2 * math.pi * round((y_final - y_ref) / (2 * math.pi))


def _tail(n: int, fraction: float, least: int = 1) -> int:
    """The number of samples in the last ``fraction`` of ``n`` (at least ``least``, at most ``n``)."""
    return min(n, max(least, math.ceil(fraction * n)))


def final_value(p: np.ndarray) -> float:
    """The final value of a response ``p``: the mean of its last :data:`SSE_TAIL` of samples (at least
    one), so that one noise draw on the last sample does not make it."""
    return float(np.mean(p[-_tail(len(p), SSE_TAIL) :]))


def _settled(p: np.ndarray) -> bool:
    """Whether the last :data:`SETTLED_TAIL` of ``p`` lies within the band around its final value."""
    tail = _tail(len(p), SETTLED_TAIL, least=2)
    return bool(np.all(np.abs(p[-tail:] - final_value(p)) < SETTLING_BAND))


def _recovery(t: np.ndarray, p: np.ndarray, onset: int) -> tuple[float, float, str]:
    """``dev_peak`` (% of the step) and ``T_rec`` (s) of the progress ``p`` from sample ``onset`` on,
    and the note of a response that does not recover."""
    deviation = np.abs(1.0 - p[onset:])
    outside = np.flatnonzero(deviation >= SETTLING_BAND)
    dev_peak = float(np.max(deviation)) * 100
    if len(outside) == 0:
        return dev_peak, 0.0, ""
    last = int(outside[-1])
    if last == len(deviation) - 1:
        why = f"not recovered: outside the {SETTLING_BAND:.0%} band around the reference at the end"
        return dev_peak, math.nan, why
    return dev_peak, float(t[onset + last + 1] - t[onset]), ""


def step_metrics(
    t: np.ndarray,
    y: np.ndarray,
    y_ref: float,
    *,
    angle: bool = False,
    min_step: float = 0.0,
    onset: int | None = None,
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
    onset : int, optional
        The sample at which a load begins (the first whose input carries it): ``Tr``, ``Tr_10_90``,
        ``Ts`` and ``O`` are measured on ``y[:onset + 1]`` (the whole response if ``onset`` is 0),
        ``dev_peak`` and ``T_rec`` on ``y[onset:]``; ``None``: no load.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    if angle:
        y = np.unwrap(y)
        y_ref = _nearest_copy(y_ref, float(y[-1]))
    step = y_ref - y[0]
    if step == 0:
        return StepMetrics(*(math.nan,) * 5, "zero step: the output starts on the reference", measured=False)
    if abs(step) < min_step:
        why = f"step |y_r - y0| = {abs(step):.3g} {BELOW_MIN_STEP_NOTE} {min_step:g}: step metrics undefined"
        return StepMetrics(*(math.nan,) * 5, why, measured=False)
    p = progress(y, y[0], y_ref)
    sse = abs(1 - final_value(p)) * 100
    notes: list[str] = []
    dev_peak = t_rec = math.nan
    if onset is not None:
        dev_peak, t_rec, why = _recovery(t, p, onset)
        notes += [why] if why else []
    before = p if not onset else p[: onset + 1]  # y[onset] is the last output the load has not moved
    step = _before_load(t[: len(before)], before, sse, loaded=bool(onset))
    if onset and step.notes == "" and not _settled(p):
        step = dataclasses.replace(step, Ts=math.nan, notes="not settled after the load: " + _UNSETTLED)
    notes = [step.notes] * bool(step.notes) + notes
    return dataclasses.replace(step, notes="; ".join(notes), dev_peak=dev_peak, T_rec=t_rec)


_UNSETTLED = f"leaves the {SETTLING_BAND:.0%} band in the last {SETTLED_TAIL:.0%} of the horizon"


def _before_load(t: np.ndarray, p: np.ndarray, sse: float, *, loaded: bool) -> StepMetrics:
    """Rise, settling and overshoot of the progress ``p`` (the part before a load where ``loaded``)."""
    part = " before the load" if loaded else ""
    if len(p) < 2:
        return StepMetrics(math.nan, math.nan, math.nan, math.nan, sse, "fewer than two samples")
    p_final = final_value(p)
    if p_final <= 0:
        why = f"never rises{part}: the output ends no closer to the reference than it started"
        return StepMetrics(math.nan, math.nan, math.nan, math.nan, sse, why)
    tr = control.step_info(p, t, yfinal=p_final, RiseTimeLimits=(0.0, 0.9))
    info = control.step_info(p, t, yfinal=p_final, SettlingTimeThreshold=SETTLING_BAND / p_final)
    settled = _settled(p)
    return StepMetrics(
        Tr=tr["RiseTime"],
        Tr_10_90=info["RiseTime"],
        Ts=info["SettlingTime"] if settled else math.nan,
        O=info["Overshoot"] * p_final,  # step_info's overshoot is relative to the final value
        SSE=sse,
        notes="" if settled else f"not settled{part}: {_UNSETTLED}",
    )


def load_onset(load: np.ndarray, applied: int) -> int | None:
    """The first of the ``applied`` samples whose load (n, n_u) is non-zero, or ``None`` if none is."""
    moved = np.flatnonzero(np.any(load[:applied] != 0, axis=1))
    return int(moved[0]) if len(moved) else None


def input_variation(u: np.ndarray, dt: float) -> tuple[float, float]:
    """``TV_u`` (u/s) and ``du_std`` (u) of applied inputs ``u`` (n, n_u) at sample time ``dt``: NaN
    for fewer than two samples."""
    if len(u) < 2:
        return math.nan, math.nan
    du = np.diff(u, axis=0)
    return float(np.sum(np.abs(du)) / (len(u) * dt)), float(np.std(du))


def _quantile_ms(step_s: np.ndarray, q: float) -> float:
    return float(np.quantile(step_s, q) * 1e3) if len(step_s) else math.nan


_EPISODE_METRICS = (
    "Tr",
    "Tr_10_90",
    "Ts",
    "O",
    "SSE",
    "CE_abs",
    "CE_sq",
    "IAE",
    *LOAD_METRICS,
    "TV_u",
    "du_std",
)
"""The metrics of the response as a whole: undefined (NaN) for an episode the harness stopped."""


def _response(traj: Trajectory, angle: bool, min_step: float) -> tuple[dict[str, float], list[str], str]:
    """The step, load and noise metrics, effort and IAE of a complete episode, or NaN with the reason
    if it stopped; and the episode's outcome (:data:`reports.schema.OUTCOMES`)."""
    if traj.stop:
        if traj.stop_kind not in STOPPED:
            raise ValueError(
                f"a stopped trajectory needs its stop_kind, one of {STOPPED}; got {traj.stop_kind!r}"
            )
        return (
            dict.fromkeys(_EPISODE_METRICS, math.nan),
            [traj.stop, "response metrics undefined"],
            traj.stop_kind,
        )
    onset = load_onset(traj.load, traj.applied)
    sm = step_metrics(traj.t, traj.y[:, 0], float(traj.r[-1, 0]), angle=angle, min_step=min_step, onset=onset)
    outcome = COMPLETED if math.isfinite(sm.Ts) else NOT_SETTLED
    outcome = outcome if sm.measured else BELOW_MIN_STEP
    values = {
        f.name: getattr(sm, f.name)
        for f in dataclasses.fields(StepMetrics)
        if f.name not in ("notes", "measured")
    }
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported below, not warned about
        error = np.abs(traj.e[:, 0])
        tv_u, du_std = input_variation(traj.u, traj.dt)
        values |= {
            "CE_abs": float(np.sum(np.abs(traj.u)) * traj.dt),
            "CE_sq": float(np.sum(traj.u**2) * traj.dt),
            "IAE": float(np.sum(error) * traj.dt),
            "IAE_load": math.nan if onset is None else float(np.sum(error[onset:]) * traj.dt),
            "TV_u": tv_u,
            "du_std": du_std,
        }
    notes = [sm.notes] if sm.notes else []
    overflowed = [name for name, value in values.items() if math.isinf(value)]
    if overflowed:  # metrics.csv holds finite numbers or NaN with a reason, never an infinity
        values |= dict.fromkeys(overflowed, math.nan)
        notes.append(f"{', '.join(overflowed)} overflowed the float range: NaN")
    return values, notes, outcome


def evaluate(traj: Trajectory, plant_name: str, *, angle: bool = False, min_step: float = 0.0) -> Metrics:
    """All metrics of one trajectory, on its first output and all its inputs.

    An episode the harness stopped (:attr:`bench.core.harness.Trajectory.stop`) has no response: its step
    metrics, ``CE_*``, ``IAE`` and the load and noise metrics are NaN with the reason in ``notes``.
    ``sat_frac``, the timings and ``failed_steps`` always cover the steps whose input was applied (NaN
    if there were none).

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
    values, notes, outcome = _response(traj, angle, min_step)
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
        outcome=outcome,
        notes="; ".join(notes),
    )
