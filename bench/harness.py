"""The closed loop every controller runs in, and the record it leaves.

One loop for all controllers: at each sample the controller proposes a command, the harness saturates
it to the plant's bounds with :meth:`plants.Plant.saturate` (the only place saturation is applied),
and the plant advances by its own update rule. Each step records the time, state, output, reference,
error, commanded and applied input, the controller's status and its compute time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from controllers import STATUS_OK, Controller
from plants import Plant


class NonFiniteCommandError(RuntimeError):
    """A controller returned a NaN or infinite command; it is never applied to the plant."""


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop episode; sample ``k`` holds the state at ``t_k`` and the input held after it.

    Arrays have ``N`` rows, one per control step.
    """

    controller: str
    """Registry name of the controller that ran."""
    t: np.ndarray
    """Sample times in s, shape (N,)."""
    x: np.ndarray
    """States, shape (N, n_x)."""
    y: np.ndarray
    """Outputs, shape (N, n_y)."""
    r: np.ndarray
    """References, shape (N, n_y)."""
    e: np.ndarray
    """Tracking errors ``r - y`` (wrapped on angle outputs), shape (N, n_y)."""
    u_cmd: np.ndarray
    """Commanded inputs, shape (N, n_u)."""
    u: np.ndarray
    """Applied (saturated) inputs, shape (N, n_u)."""
    status: tuple[str, ...]
    """Controller status per step (``"ok"`` or what failed and which fallback acted), length N."""
    step_s: np.ndarray
    """Controller compute time per step in s (wall clock of ``make_step``), shape (N,)."""
    dt: float
    """Sample time in s."""

    @property
    def saturated(self) -> np.ndarray:
        """Per step, whether any input channel was clipped, shape (N,)."""
        return np.any(self.u != self.u_cmd, axis=1)

    @property
    def failed_steps(self) -> int:
        """Number of steps whose status was not ``"ok"``."""
        return sum(s != STATUS_OK for s in self.status)


def _reference_rows(plant: Plant, reference: np.ndarray | None, steps: int) -> np.ndarray:
    r = np.asarray(plant.y_ref if reference is None else reference, dtype=float)
    if r.shape == (plant.n_y,):
        return np.broadcast_to(r, (steps, plant.n_y))
    if r.shape != (steps, plant.n_y):
        raise ValueError(f"reference must have shape ({plant.n_y},) or ({steps}, {plant.n_y}), got {r.shape}")
    return r


def simulate(
    plant: Plant,
    controller: Controller,
    steps: int,
    *,
    x0: np.ndarray | None = None,
    reference: np.ndarray | None = None,
) -> Trajectory:
    """Run ``controller`` on ``plant`` in closed loop for ``steps`` samples.

    Parameters
    ----------
    plant : Plant
    controller : Controller
        Reset before the first step.
    steps : int
        Number of control steps N (>= 1).
    x0 : ndarray, shape (n_x,), optional
        Initial state; the plant's test condition by default.
    reference : ndarray, shape (n_y,) or (N, n_y), optional
        Output reference, constant or per step; the plant's default by default.

    Returns
    -------
    Trajectory

    Raises
    ------
    NonFiniteCommandError
        If the controller returns a non-finite command (the plant is not advanced with it).
    """
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    r = _reference_rows(plant, reference, steps)
    x = np.asarray(plant.x0 if x0 is None else x0, dtype=float).reshape(plant.n_x)
    xs, u_cmds, us = np.empty((steps, plant.n_x)), np.empty((steps, plant.n_u)), np.empty((steps, plant.n_u))
    step_s, status = np.empty(steps), []
    t = np.arange(steps) * plant.dt
    controller.reset()
    for k in range(steps):
        start = time.perf_counter()
        u_cmd = np.asarray(controller.make_step(float(t[k]), x, r[k]), dtype=float).reshape(plant.n_u)
        step_s[k] = time.perf_counter() - start
        if not np.all(np.isfinite(u_cmd)):
            raise NonFiniteCommandError(
                f"controller {controller.name!r} returned the non-finite command {u_cmd.tolist()} "
                f"at step {k} (t = {t[k]:.3f} s, x = {x.tolist()}); status: {controller.status}"
            )
        u = plant.saturate(u_cmd)
        xs[k], u_cmds[k], us[k] = x, u_cmd, u
        status.append(controller.status)
        x = plant.step(x, u)
    y = plant.output(xs)
    return Trajectory(
        controller=controller.name,
        t=t,
        x=xs,
        y=y,
        r=np.array(r),
        e=plant.error(r, y),
        u_cmd=u_cmds,
        u=us,
        status=tuple(status),
        step_s=step_s,
        dt=plant.dt,
    )
