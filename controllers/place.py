"""Pole placement with python-control's ``place``, poles derived from the specification's K."""

from __future__ import annotations

import control
import numpy as np

from controllers.base import Specification
from controllers.linear import StateFeedback, design_point
from controllers.settings import PlaceSettings
from plants import ConfigError, Plant


def default_poles(n_x: int, K: float) -> tuple[float, ...]:
    """``-K`` for one state, ``(-K, -1.5 K, -2 K, ...)`` beyond: the dominant pole gives ``e' = -K e``."""
    return tuple(-K * (1 + 0.5 * i) for i in range(n_x))


def make(plant: Plant, settings: PlaceSettings, spec: Specification) -> StateFeedback:
    """Place the continuous-time closed-loop poles of the linearisation at the reference.

    The gain is designed in continuous time (the specification is ``e' + K e = 0``) and applied to
    the sampled plant, as an engineer would; at ``dt = 0.05`` s the discretisation shifts a pole at
    ``-K`` to about ``ln(1 - K dt) / dt`` (``-4.46`` for ``K = 4``).
    """
    poles = settings.poles if settings.poles is not None else default_poles(plant.n_x, spec.K)
    if len(poles) != plant.n_x:
        raise ConfigError(f"place.poles needs {plant.n_x} poles for {plant.name!r}, got {len(poles)}")
    lin = design_point(plant, discrete=False)
    gain = control.place(lin.A, lin.B, np.asarray(poles))
    return StateFeedback("place", plant, gain, {"poles": list(poles)})
