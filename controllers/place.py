"""Pole placement with python-control's ``place``, poles derived from the specification's K.

The search space (:func:`search_space`) draws one second-order mode per pair of states, by natural
frequency and damping, and a real pole for an odd state left over, within the band that the sampling
time allows.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from typing import Any

import control
import numpy as np

from common import validate
from controllers.base import DecayTarget
from controllers.linear import DESIGN_ERRORS, StateFeedback, design_point, require_finite
from controllers.search import LogUniform, SearchSpace, Uniform
from controllers.settings import PlaceSettings
from plants import ConfigError, Linearisation, Plant

SLOWEST = 0.02
"""Slowest searched pole rate (a real pole's ``|s|``, a mode's natural frequency) times ``dt``: a time
constant of 50 samples, whose 2 % settling (4 time constants) takes the 200 samples of the shortest
shipped episode. A slower design cannot settle within an episode, so the band starts there (the
slow pole of a well-damped real pair, ``wn (zeta - sqrt(zeta^2 - 1))``, lies below it)."""
FASTEST_POLE = 1.0
"""Fastest searched real pole of a first-order mode (``n_x`` odd) times ``dt``. On the plant's Euler
update the sampled closed loop's eigenvalue is exactly ``1 + s dt`` (the design is continuous, the
plant's rule is ``x + dt f``): up to ``|s| dt = 1`` it lies in ``[0, 1)``, a monotone decay, and
``|s| dt = 1`` is deadbeat; beyond, the sampled loop alternates in sign, and it is unstable past 2."""
FASTEST_MODE = 0.4
"""Fastest searched natural frequency of a second-order mode times ``dt``: every mode of the box
(:data:`DAMPING`) is then stable on the plants' own updates. On forward Euler (the linear plants) a
complex pair needs ``|1 + s dt| < 1``, i.e. ``wn dt < 2 zeta`` (0.6 at the least damping, 0.3), and a
real pair's fast pole ``wn (zeta + sqrt(zeta^2 - 1))`` (3.73 wn at zeta 2) needs ``|s| dt < 2``, i.e.
``wn dt < 0.536``; on the pendulum's semi-implicit Euler step (velocity first, then angle) the loop
``x'' + 2 zeta wn x' + wn^2 x = 0`` has the characteristic polynomial ``z^2 - (2 - 2 zeta wn dt -
wn^2 dt^2) z + 1 - 2 zeta wn dt``, stable for ``wn dt < 0.472`` at zeta 2 (Jury). 0.4 keeps a margin
on all three and lies in Åström and Wittenmark's rule of thumb for a sampled loop, ``wn h`` of 0.2
to 0.6 (*Computer-Controlled Systems*)."""
DAMPING = (0.3, 2.0)
"""Damping band of a second-order mode: from a 37 % overshoot (zeta 0.3) through critical damping
(1) to two real poles 14 times apart (2)."""
POLE_DIGITS = 6
"""Significant digits of a searched pole's real and imaginary parts (recorded, and given back
exactly by ``--set place.poles=...``)."""


def default_poles(n_x: int, K: float) -> tuple[float, ...]:
    """``-K`` for one state, ``(-K, -1.5 K, -2 K, ...)`` beyond: the dominant pole gives ``e' = -K e``."""
    return tuple(-K * (1 + 0.5 * i) for i in range(n_x))


def make(plant: Plant, settings: PlaceSettings, spec: DecayTarget) -> StateFeedback:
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


def mode_poles(wn: float, zeta: float) -> tuple[complex, complex]:
    """The two poles of ``s^2 + 2 zeta wn s + wn^2`` (1/s), slow one first: a conjugate pair
    ``-zeta wn ± j wn sqrt(1 - zeta^2)`` below critical damping, else two real poles ``-wn (zeta ∓
    sqrt(zeta^2 - 1))`` (floats), each part to :data:`POLE_DIGITS` significant digits."""

    def rounded(x: float) -> float:
        return float(f"{x:.{POLE_DIGITS}g}")

    if zeta < 1:
        re, im = rounded(-zeta * wn), rounded(wn * math.sqrt(1 - zeta * zeta))
        return complex(re, im), complex(re, -im)
    root = math.sqrt(zeta * zeta - 1)
    return rounded(-wn * (zeta - root)), rounded(-wn * (zeta + root))


def _mode(slow: float, fast: float) -> tuple[float, float]:
    """``(wn, zeta)`` of the mode whose real poles are ``-slow`` and ``-fast`` (rates > 0)."""
    wn = math.sqrt(slow * fast)
    return wn, (slow + fast) / (2 * wn)


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """Closed-loop poles for ``plant``: one mode ``wn<i>``, ``zeta<i>`` per pair of states, and a real
    pole at ``-rate`` for an odd state left over (the only parameter of a first-order plant).

    Natural frequency and damping, rather than a categorical choice between "two real poles" and "a
    complex pair" with parameters of their own: the box (log ``wn``, ``zeta``) holds both structures,
    meeting at critical damping (``zeta = 1``), and the response varies smoothly across it, so that a
    model-based sampler (multivariate TPE) learns one smooth landscape instead of two conditional
    ones that it would sample independently. Rates are log-uniform between :data:`SLOWEST` and
    :data:`FASTEST_MODE` (:data:`FASTEST_POLE` for the real pole) over ``dt``, damping uniform in
    :data:`DAMPING`. The default (``spec``'s :func:`default_poles`) is the point whose modes pair
    the default poles in order (``-K, -1.5 K``: ``wn = 1.22 K``, ``zeta = 1.02``). Only ``zeta``
    exactly 1 (a repeated pole, which ``place`` refuses for a single input) is not a design.
    """
    dt = plant.dt
    parameters: dict[str, LogUniform | Uniform] = {}
    for i in range(1, plant.n_x // 2 + 1):
        parameters[f"wn{i}"] = LogUniform(SLOWEST / dt, FASTEST_MODE / dt)
        parameters[f"zeta{i}"] = Uniform(*DAMPING)
    if plant.n_x % 2:
        parameters["rate"] = LogUniform(SLOWEST / dt, FASTEST_POLE / dt)

    def compose(values: Mapping[str, Any]) -> dict[str, Any]:
        poles: list[complex] = []
        for i in range(1, plant.n_x // 2 + 1):
            poles.extend(mode_poles(values[f"wn{i}"], values[f"zeta{i}"]))
        if "rate" in values:
            poles.append(float(f"{-values['rate']:.{POLE_DIGITS}g}"))
        return {"poles": tuple(poles)}

    rates = [-p for p in default_poles(plant.n_x, spec.K)]
    default: dict[str, float] = {}
    for i in range(1, plant.n_x // 2 + 1):
        default[f"wn{i}"], default[f"zeta{i}"] = _mode(rates[2 * i - 2], rates[2 * i - 1])
    if plant.n_x % 2:
        default["rate"] = rates[-1]
    inside = all(parameters[name].contains(value) for name, value in default.items())
    return SearchSpace(parameters, compose, default if inside else None)
