"""Pole placement with python-control's ``place``, poles derived from the specification's K."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import control
import numpy as np

from common import validate
from controllers.base import Specification
from controllers.linear import DESIGN_ERRORS, StateFeedback, design_point, require_finite
from controllers.settings import PlaceSettings
from plants import ConfigError, Linearisation, Plant


def default_poles(n_x: int, K: float) -> tuple[float, ...]:
    """``-K`` for one state, ``(-K, -1.5 K, -2 K, ...)`` beyond: the dominant pole gives ``e' = -K e``."""
    return tuple(-K * (1 + 0.5 * i) for i in range(n_x))


def make(plant: Plant, settings: PlaceSettings, spec: Specification) -> StateFeedback:
    """Place the continuous-time closed-loop poles of the linearisation at the reference.

    The gain is designed in continuous time (the specification is ``e' + K e = 0``) and applied to
    the sampled plant, as an engineer would; at ``dt = 0.05`` s the discretisation shifts a pole at
    ``-K`` to about ``ln(1 - K dt) / dt`` (``-4.46`` for ``K = 4``).

    Raises
    ------
    ConfigError
        For the wrong number of poles, a pole repeated more often than ``B`` has independent
        columns, a plant that is not controllable at the reference, or a non-finite gain.
    """
    poles = settings.poles if settings.poles is not None else default_poles(plant.n_x, spec.K)
    if len(poles) != plant.n_x:
        raise ConfigError(f"place.poles needs {plant.n_x} poles for {plant.name!r}, got {len(poles)}")
    lin = design_point(plant, discrete=False)
    _require_placeable(plant, lin, poles)
    try:
        with np.errstate(all="ignore"):  # overflow shows up as the failure or as a non-finite gain
            gain = control.place(lin.A, lin.B, np.asarray(poles))
    except DESIGN_ERRORS as exc:
        raise ConfigError(
            f"pole placement failed for {plant.name!r} at poles {_listing(poles)}: {exc}"
        ) from None
    require_finite(f"pole placement at poles {_listing(poles)}", gain=gain)
    recorded = [p if isinstance(p, float) else validate.pole_text(p) for p in poles]
    return StateFeedback("place", plant, gain, {"poles": recorded})


def _shown(pole: complex) -> str:
    return f"{pole:g}" if isinstance(pole, float) else f"{pole.real:g}{pole.imag:+g}j"


def _listing(poles: Sequence[complex]) -> str:
    """``[-1e+308, -2+3j, -2-3j]``: real poles as Python prints a list of floats."""
    return "[" + ", ".join(repr(p) if isinstance(p, float) else _shown(p) for p in poles) + "]"


def _require_placeable(plant: Plant, lin: Linearisation, poles: Sequence[complex]) -> None:
    """``place`` (scipy's ``place_poles``) can give a pole at most ``rank(B)`` times."""
    rank = int(np.linalg.matrix_rank(lin.B))
    counts = Counter(poles)
    repeated = {pole: n for pole, n in counts.items() if n > rank}
    if repeated:
        listing = ", ".join(f"{_shown(pole)} ({n} times)" for pole, n in repeated.items())
        raise ConfigError(
            f"place.poles repeats {listing}, but with {rank} independent input(s) (rank of B) each pole "
            f"may appear at most {rank} time(s): give distinct poles, e.g. place.poles="
            + ",".join(f"{p:g}" for p in default_poles(plant.n_x, -min(p.real for p in poles)))
        )
