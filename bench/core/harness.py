"""The closed loop every controller runs in, and the record it leaves.

One loop for all controllers: at each sample the controller proposes a command, the harness saturates
it to the plant's bounds with :meth:`plants.Plant.saturate` (the only place saturation is applied),
and the plant advances by its own update rule. Each step records the time, state, output, reference,
error, commanded and applied input, the controller's status and its compute time.

The harness also ends an episode that cannot go on, and says why (:attr:`Trajectory.stop`): a
state or output that is not finite or exceeds :func:`divergence_limit` (the loop diverged), a
non-finite command (never applied to the plant), or a sample time beyond the float range. That is a
result, not a failure of the run: the episode's record ends at the sample where it stopped, and its
response metrics are NaN with the reason (:func:`bench.core.metrics.evaluate`).

The plant the harness steps is the *truth* of the episode: the runner builds every controller on the
nominal plant and may hand the harness a perturbed copy (a scenario's model error). The disturbances
of a real loop enter through :class:`Disturbances`, drawn before the episode from one generator per
episode (:mod:`scenarios.episodes`), so that every controller meets the same noise and loads:

- measurement noise on the state the controller is given (the metrics use the true output);
- a load (input) disturbance added to the applied input after the saturation, so that the command,
  the applied input and the disturbance stay three records;
- process noise added to the state after each update.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from controllers import STATUS_OK, Controller
from plants import Plant
from reports.schema import DIVERGED, NON_FINITE
from scenarios.disturbances import NO_DISTURBANCES, Disturbances

__all__ = [
    "CLIP_TOLERANCE",
    "DIVERGENCE_CEILING",
    "DIVERGENCE_FACTOR",
    "Trajectory",
    "divergence_limit",
    "simulate",
]

DIVERGENCE_FACTOR = 1e6
"""A state or output larger in magnitude than this many times the scale of the test condition
(:func:`divergence_limit`) means the loop has diverged. A stable loop stays within a small multiple
of that scale: its transients are set by the initial state, the reference and what the bounded input
can drive. Six orders of magnitude leave room for any lightly damped or slow loop, and still stop an
unstable one (which grows geometrically) after a few dozen samples, long before float64 overflows and
the metrics turn into infinities."""
CLIP_TOLERANCE = 1e-9
"""A command counts as clipped (:attr:`Trajectory.saturated`, the metric ``sat_frac``) where the
saturation moved it by more than this, relative to ``max(1, |applied input|)``. An optimiser that
plans on its bound (the MPC) returns the bound to a few float64 ulps, above or below it by chance of
the machine's kernels (3e-15 seen), so an exact test counted float noise: 10 or 38 of the pendulum's
400 MPC steps on two machines. Far above that noise and far below any deliberate excess of a
command, 1e-9 counts a command beyond its bound, not one that sits on it."""
DIVERGENCE_CEILING = 1e150
"""Upper cap on the divergence limit, whatever the scale (input bounds of 1e308 give a scale of
1e308): below it, squares and sums of recorded values stay far inside float64 (``(1e150)**2 = 1e300``).
A test condition that itself lies beyond it is held only to twice its own magnitude (or to staying
finite, where that overflows)."""


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop episode; sample ``k`` holds the state at ``t_k`` and the input held after it.

    Arrays have ``n`` rows, one per sample the episode reached. An episode that ran to the end has
    ``n = N`` (the steps asked for), every input applied and every value finite. One that the harness
    stopped (``stop`` is not empty) has ``n <= N`` rows and ends with the sample at which it stopped:
    its time, state, output and error as reached (NaN where not finite), and no input (``u_cmd`` and
    ``u`` NaN: none was applied). No array ever holds an infinity.
    """

    controller: str
    """Registry name of the controller that ran."""
    t: np.ndarray
    """Sample times in s, shape (n,)."""
    x: np.ndarray
    """States, shape (n, n_x)."""
    y: np.ndarray
    """Outputs, shape (n, n_y)."""
    r: np.ndarray
    """References, shape (n, n_y)."""
    e: np.ndarray
    """Tracking errors ``r - y`` (wrapped on angle outputs), shape (n, n_y)."""
    u_cmd: np.ndarray
    """Commanded inputs, shape (n, n_u)."""
    u: np.ndarray
    """Applied (saturated) inputs, shape (n, n_u)."""
    status: tuple[str, ...]
    """Controller status per step (``"ok"`` or what failed and which fallback acted), length n; the
    stop sample of a stopped episode holds ``"stopped: "`` and the reason."""
    step_s: np.ndarray
    """Controller compute time per step in s (wall clock of ``make_step``), shape (n,); a stop sample
    holds the time of the refused command, or NaN."""
    dt: float
    """Sample time in s."""
    stop: str = ""
    """Why the harness ended the episode early, with the time and step (``""`` if it ran to the end)."""
    stop_kind: str = ""
    """What ended it early: :data:`~reports.schema.DIVERGED` or :data:`~reports.schema.NON_FINITE`
    (``""`` if it ran to the end)."""
    x_meas: np.ndarray | None = None
    """The states the controller was given (true state plus measurement noise), shape (n, n_x);
    equal to ``x`` without noise (``None`` is read as ``x``: see :attr:`measured`)."""
    d: np.ndarray | None = None
    """Load disturbance added to the applied input, shape (n, n_u); ``None``: none (zeros)."""

    @property
    def measured(self) -> np.ndarray:
        """The states the controller was given, shape (n, n_x)."""
        return self.x if self.x_meas is None else self.x_meas

    @property
    def load(self) -> np.ndarray:
        """The load disturbance per row, shape (n, n_u) (zeros without one; NaN at a stop sample)."""
        if self.d is not None:
            return self.d
        d = np.zeros_like(self.u)
        d[~np.isfinite(self.u)] = np.nan
        return d

    @property
    def applied(self) -> int:
        """Number of steps whose input was applied to the plant: the rows before a stop sample."""
        return len(self.t) - (1 if self.stop else 0)

    @property
    def saturated(self) -> np.ndarray:
        """Per row, whether any input channel was clipped by more than :data:`CLIP_TOLERANCE` (relative)
        (False where no input was applied), shape (n,)."""
        with np.errstate(invalid="ignore"):  # a stop sample's NaN row, and 1e300 - (-1e300) overflows to inf
            moved = np.abs(self.u_cmd - self.u) > CLIP_TOLERANCE * np.maximum(1.0, np.abs(self.u))
        return np.any(moved, axis=1) & np.all(np.isfinite(self.u), axis=1)

    @property
    def failed_steps(self) -> int:
        """Number of applied steps whose status was not ``"ok"`` (a stop sample is not counted)."""
        return sum(s != STATUS_OK for s in self.status[: self.applied])


def divergence_limit(plant: Plant, x0: np.ndarray, reference: np.ndarray) -> float:
    """Magnitude beyond which a state or output means the loop diverged.

    ``DIVERGENCE_FACTOR`` times the scale of the test condition ``max(1, |x0|, |r|, |u_low|, |u_high|)``
    (largest component), capped at ``DIVERGENCE_CEILING`` but never below twice the largest ``|x0|``
    or ``|r|`` (a loop is not diverged where it starts or where it is asked to go). Angle states and
    outputs are exempt from it (a pendulum that keeps turning winds its angle up without diverging);
    they must only stay finite.
    """
    condition = float(np.max(np.concatenate([np.abs(x0).ravel(), np.abs(reference).ravel()])))
    scale = max(1.0, condition, float(np.max(np.abs(plant.bounds))))
    return max(min(DIVERGENCE_FACTOR * scale, DIVERGENCE_CEILING), 2 * condition)


def _reference_rows(plant: Plant, reference: np.ndarray | None, steps: int) -> np.ndarray:
    r = np.asarray(plant.y_ref if reference is None else reference, dtype=float)
    if r.shape == (plant.n_y,):
        return np.broadcast_to(r, (steps, plant.n_y))
    if r.shape != (steps, plant.n_y):
        raise ValueError(f"reference must have shape ({plant.n_y},) or ({steps}, {plant.n_y}), got {r.shape}")
    return r


def _out_of_range(
    values: np.ndarray, names: tuple[str, ...], angles: tuple[bool, ...], limit: float, what: str
) -> str:
    """Why ``values`` (one sample) means divergence, or ``""``: a non-finite entry, or a non-angle
    entry beyond ``limit``."""
    for value, name, angle in zip(values, names, angles, strict=True):
        if not math.isfinite(value):
            return f"the {what} {name} became {value}"
        if not angle and abs(value) > limit:
            return f"|{name}| = {abs(value):.3g} exceeded the divergence limit {limit:.3g}"
    return ""


def _where(t: float, k: int, steps: int) -> str:
    return f"t = {t:.6g} s (step {k} of {steps})"


def simulate(
    plant: Plant,
    controller: Controller,
    steps: int,
    *,
    x0: np.ndarray | None = None,
    reference: np.ndarray | None = None,
    disturbances: Disturbances | None = None,
) -> Trajectory:
    """Run ``controller`` on ``plant`` in closed loop for ``steps`` samples, or until it must stop.

    Parameters
    ----------
    plant : Plant
        The plant that is simulated (the episode's truth); the controller may have been designed on
        another (the nominal model).
    controller : Controller
        Reset before the first step.
    steps : int
        Number of control steps N (>= 1).
    x0 : ndarray, shape (n_x,), optional
        Initial state; the plant's test condition by default.
    reference : ndarray, shape (n_y,) or (N, n_y), optional
        Output reference, constant or per step; the plant's default by default.
    disturbances : Disturbances, optional
        Measurement noise, load and process noise of the episode (:class:`Disturbances`); none by
        default.

    Returns
    -------
    Trajectory
        Stopped early, with the reason in :attr:`Trajectory.stop`, at the first sample whose time,
        state or output is not finite, whose state or output exceeds :func:`divergence_limit`, or at
        which the controller returns a non-finite command (which is never applied).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    dist = NO_DISTURBANCES if disturbances is None else disturbances
    dist.check(plant, steps)
    r = _reference_rows(plant, reference, steps)
    x = np.asarray(plant.x0 if x0 is None else x0, dtype=float).reshape(plant.n_x)
    limit = divergence_limit(plant, x, r)
    xs, u_cmds, us = np.empty((steps, plant.n_x)), np.empty((steps, plant.n_u)), np.empty((steps, plant.n_u))
    # Without a disturbance the loop below is exactly the undisturbed one: nothing is added, not zeros.
    x_meas = np.empty((steps, plant.n_x)) if dist.noise_z is not None else None
    load, process = dist.load, dist.process
    step_s, status = np.empty(steps), []
    with np.errstate(over="ignore"):  # an overflow to inf is detected below, not warned about
        t = np.arange(steps) * plant.dt
    times, n_u = t.tolist(), plant.n_u  # a step's Python overhead is most of its time: hoisted here
    controller.reset()
    kind = stop = ""
    for k in range(steps):
        xs[k] = x
        kind, stop = _state_stop(plant, x, times[k], k, steps, limit)
        if stop:
            step_s[k] = math.nan
            if x_meas is not None:
                x_meas[k] = x  # nothing was measured: the controller was not asked
            break
        seen = x
        if x_meas is not None:
            seen = x_meas[k] = dist.measured(x, k)
        start = time.perf_counter()
        u_cmd = np.asarray(controller.make_step(times[k], seen, r[k]), dtype=float).reshape(n_u)
        step_s[k] = time.perf_counter() - start
        if not np.isfinite(u_cmd).all():
            kind = NON_FINITE
            stop = (
                f"controller returned the non-finite command {u_cmd.tolist()} at {_where(t[k], k, steps)}; "
                f"it was not applied (controller status: {controller.status})"
            )
            break
        u = plant.saturate(u_cmd)
        u_cmds[k], us[k] = u_cmd, u
        status.append(controller.status)
        with np.errstate(over="ignore", invalid="ignore"):  # non-finite states end the episode
            x = plant.step(x, u if load is None else u + load[k])
            if process is not None:
                x = x + process[k]
    traj = _record(plant, controller.name, (t, xs, r, u_cmds, us, step_s), status, (kind, stop), limit)
    return _with_disturbances(traj, x_meas, load)


def _with_disturbances(traj: Trajectory, x_meas: np.ndarray | None, load: np.ndarray | None) -> Trajectory:
    """``traj`` with the measured states and the load of the rows it kept (unchanged without them)."""
    if x_meas is None and load is None:
        return traj
    n = len(traj.t)
    d = None
    if load is not None:
        d = np.array(load[:n], dtype=float)
        if traj.stop:
            d[n - 1] = math.nan  # no input was applied at the stop sample
    measured = None if x_meas is None else _finite_or_nan(x_meas[:n])
    return dataclasses.replace(traj, x_meas=measured, d=d)


def _state_stop(plant: Plant, x: np.ndarray, t: float, k: int, steps: int, limit: float) -> tuple[str, str]:
    """``(kind, why)`` the episode must stop at sample ``k`` before the controller is asked, or
    ``("", "")``."""
    if not math.isfinite(t):
        return (
            NON_FINITE,
            f"the sample time overflowed the float range at step {k} of {steps} (dt = {plant.dt:.3g} s)",
        )
    why = _out_of_range(x, plant.state_names, plant.angle_states, limit, "state")
    return (DIVERGED, f"diverged at {_where(t, k, steps)}: {why}") if why else ("", "")


def _record(
    plant: Plant,
    name: str,
    arrays: tuple[np.ndarray, ...],
    status: list[str],
    stopped: tuple[str, str],
    limit: float,
) -> Trajectory:
    """The trajectory of the rows that ran, checked on its outputs and errors, with a stop sample."""
    t, xs, r, u_cmds, us, step_s = arrays
    kind, stop = stopped
    n = len(status) + (1 if stop else 0)
    with np.errstate(over="ignore", invalid="ignore"):
        y = plant.output(xs[:n])
        e = plant.error(r[:n], y)
    # An output or error beyond range ends the episode at that sample: found for all rows at once (a
    # loop per row here cost a third of the harness's time per step), explained for the first one.
    ran = len(status)
    bounds = np.where(plant.angle_outputs, np.inf, limit)
    with np.errstate(invalid="ignore"):
        fine = np.all(np.isfinite(y[:ran]) & (np.abs(y[:ran]) <= bounds), axis=1)
    bad = np.flatnonzero(~(fine & np.all(np.isfinite(e[:ran]), axis=1)))
    if bad.size:
        j = int(bad[0])
        why = _out_of_range(y[j], plant.output_names, plant.angle_outputs, limit, "output")
        why = why or f"the error became {e[j].tolist()}"
        stop, n = f"diverged at {_where(t[j], j, len(t))}: {why}", j + 1
        kind = DIVERGED
        step_s[j] = math.nan
    if stop:
        u_cmds[n - 1], us[n - 1] = math.nan, math.nan
        status = [*status[: n - 1], f"stopped: {stop}"]
    return Trajectory(
        controller=name,
        t=_finite_or_nan(t[:n]),
        x=_finite_or_nan(xs[:n]),
        y=_finite_or_nan(y[:n]),
        r=np.array(r[:n]),
        e=_finite_or_nan(e[:n]),
        u_cmd=u_cmds[:n].copy(),
        u=us[:n].copy(),
        status=tuple(status),
        step_s=step_s[:n].copy(),
        dt=plant.dt,
        stop=stop,
        stop_kind=kind,
    )


def _finite_or_nan(values: np.ndarray) -> np.ndarray:
    """A copy of ``values`` with infinities replaced by NaN (a trajectory never holds an infinity)."""
    return np.where(np.isfinite(values), values, np.nan)
