"""The controller interface shared by every controller family, model-based or learned.

A controller is built once from a plant and its typed settings, reset at the start of each episode,
and asked once per sample for the commanded input. It returns what it *wants*; the closed-loop harness
saturates that command to the plant's bounds, identically for every controller, and logs both.

The model-based controllers (``place``, ``lqr``, ``mpc``) design their laws from the plant's model
(its linearisation or dynamics, and its equilibria) when they are built. TD3's policy is learned from
interaction with the simulated plant and never reads its dynamics, but it is not model-free in the
strict sense: its observation holds the target state ``x_tg``, the steady state whose output is the
reference, which :class:`~controllers.td3.observation.ErrorObserver` computes from the plant's equations with
:func:`plants.equilibrium`, exactly as the feedforward of the others (:class:`Feedforward`) does. The
comparison is between designed and learned control laws given the same steady-state target.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from common import validate
from plants import Plant, equilibrium, wrap_angle

STATUS_OK = "ok"
"""The status of a step on which the controller computed its command as designed."""


@dataclass(frozen=True)
class DecayTarget:
    """The decay target a controller is designed (or trained) for: not a specification, which is a set
    of constraints on the metrics (:class:`bench.core.spec.Spec`) that a design is judged against.

    The paper asks the closed-loop error to follow ``e' + K e = 0``: a first-order decay with rate
    ``K`` (rise time ``ln 10 / K`` from the start to 90 %).
    """

    K: float = 1.0
    """Desired error-decay rate in 1/s; must be finite and > 0."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", validate.number(self.K, "K", low=0, low_open=True, unit="1/s"))


@runtime_checkable
class Controller(Protocol):
    """What the harness needs of a controller."""

    name: str
    """Registry name, e.g. ``"lqr"``."""
    status: str
    """Outcome of the latest :meth:`make_step`: :data:`STATUS_OK`, or what went wrong and which
    documented fallback produced the command (e.g. ``"fallback: solver failed (...)"``)."""
    design: Mapping[str, Any]
    """The resolved design as JSON-serialisable values (poles, weights, gains, solver), recorded
    with every result so that a number in a report traces back to the exact controller."""

    def reset(self) -> None:
        """Forget per-episode state (warm starts, filters) before a new episode."""

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input at time ``t`` (s) for state ``x`` (n_x,) and reference ``r`` (n_y,).

        Returns an array of shape (n_u,). It may lie outside the input bounds; the harness saturates.
        """
        ...


@runtime_checkable
class Learned(Protocol):
    """A controller that was trained: it can show how its training went."""

    def training_curve(self) -> list[dict[str, float]]:
        """The return of each training episode, rows ``{"episode", "steps", "return"}``."""
        ...


class Feedforward:
    """Steady state ``(x_ss, u_ss)`` for a reference, cached while the reference does not change.

    Linear state-feedback laws ``u = u_ss - K (x - x_ss)`` use it so that the closed loop settles on
    the reference; errors on angle states are wrapped to the shortest signed angle.
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self._angles = np.asarray(plant.angle_states)
        self._wrap = bool(self._angles.any())
        self._r: list[Any] | None = None
        self._ss: tuple[np.ndarray, np.ndarray] = (np.zeros(plant.n_x), np.zeros(plant.n_u))

    def steady_state(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(x_ss (n_x,), u_ss (n_u,))`` with ``f(x_ss, u_ss) = 0`` and ``g(x_ss) = r``."""
        r = np.asarray(r, dtype=float)
        # The test of np.array_equal (a NaN equals nothing, -0.0 equals 0.0) on Python floats, several
        # times faster on a vector this short, and this runs every sample.
        key = r.tolist()
        if self._r is None or key != self._r:
            self._ss = equilibrium(self.plant, r)
            self._r = key
        return self._ss

    def state_error(self, x: np.ndarray, x_ss: np.ndarray) -> np.ndarray:
        """``x - x_ss`` with angle components wrapped, shape (n_x,)."""
        dx = np.asarray(x, dtype=float) - x_ss
        return np.where(self._angles, wrap_angle(dx), dx) if self._wrap else dx
