"""Linear-quadratic regulator with python-control (``dlqr`` by default, ``lqr`` optionally)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from controllers.base import DecayTarget
from controllers.linear import StateFeedback, design_point, lqr_design
from controllers.search import LogUniform, SearchSpace
from controllers.settings import LQRSettings
from plants import ConfigError, Plant

STATE_WEIGHTS = (1e-2, 1e4)
"""Band of each searched diagonal state weight ``Q<i>`` (log-uniform). The shipped plants' states and
inputs are of order one (inputs bounded by 1 or 2, states starting 1 or pi from their target), so
Bryson's rule (``Q_i = 1 / x_i,max^2``, ``R = 1 / u_max^2``) puts the weights near 0.1 to 1; the
bands hold that, the defaults (``Q`` 10 and 1, ``R`` 0.1) and the hand-tuned designs that meet the
shipped specifications (issue 16: ``Q`` up to 224 with ``R = 1``), with a decade or more to spare."""
INPUT_WEIGHTS = (1e-2, 1e2)
"""Band of each searched diagonal input weight ``R<j>`` (log-uniform). Only the ratios ``Q_i / R``
set the gain, from 1e-4 to 1e6 over both bands; searching ``R`` as well (as safe-control-gym does)
adds a direction along which nothing changes, which TPE tolerates, and keeps the default ``R = 0.1``
a point of the space."""


def weights(
    plant: Plant, Q: tuple[float, ...] | None, R: tuple[float, ...] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal weight matrices ``Q`` (n_x, n_x) and ``R`` (n_u, n_u).

    Defaults: 10 on the states the output measures (non-zero columns of ``C`` at the reference), 1 on
    the others, and 0.1 on each input. On the pendulum a weaker angle weight (``Q = I``) gives a
    negative angle gain, and with the wrapped angle error that law holds the pendulum upright, at
    the discontinuity of the error, instead of swinging it down: the default avoids that trap.
    """
    if Q is None:
        measured = np.any(design_point(plant, discrete=False).C != 0, axis=0)
        q = np.where(measured, 10.0, 1.0)
    else:
        q = np.asarray(Q, dtype=float)
    r = np.full(plant.n_u, 0.1) if R is None else np.asarray(R, dtype=float)
    if q.shape != (plant.n_x,) or r.shape != (plant.n_u,):
        raise ConfigError(
            f"Q needs {plant.n_x} and R {plant.n_u} diagonal entries for {plant.name!r}, "
            f"got {q.size} and {r.size}"
        )
    return np.diag(q), np.diag(r)


def make(plant: Plant, settings: LQRSettings, spec: DecayTarget) -> StateFeedback:
    """LQR on the linearisation at the reference (the pendulum: hanging at ``theta = pi``).

    The specification's K is not used: LQR trades error against effort through Q and R instead.

    Raises
    ------
    ConfigError
        For weights of the wrong size, a plant that is not controllable at the reference, or a
        design that fails numerically (see :func:`controllers.linear.lqr_design`).
    """
    Q, R = weights(plant, settings.Q, settings.R)
    lin = design_point(plant, discrete=settings.discrete)
    gain, _, poles = lqr_design(plant, lin, Q, R)
    method = "dlqr on the discrete update" if settings.discrete else "lqr on the continuous linearisation"
    summary = {"method": method, "Q": np.diag(Q).tolist(), "R": np.diag(R).tolist()}
    summary["closed_loop_poles"] = pole_summary(poles, plant.dt if settings.discrete else None)
    return StateFeedback("lqr", plant, gain, summary)


def pole_summary(poles: np.ndarray, dt: float | None) -> list[float | str]:
    """Closed-loop eigenvalues as continuous poles (1/s) for a design record: real ones as floats,
    complex ones as text ``"a+bj"``. ``dlqr``'s (``dt`` given) are discrete; they are given as
    ``ln(z) / dt``."""
    cont = np.log(poles.astype(complex)) / dt if dt is not None else poles
    return [float(p.real) if abs(p.imag) < 1e-12 else f"{p.real:.6g}{p.imag:+.6g}j" for p in cont]


def weight_parameters(plant: Plant) -> dict[str, LogUniform]:
    """``Q1 .. Q<n_x>`` and ``R1 .. R<n_u>`` (:data:`STATE_WEIGHTS`, :data:`INPUT_WEIGHTS`), in the
    order of the plant's states and inputs."""
    q = {f"Q{i + 1}": LogUniform(*STATE_WEIGHTS) for i in range(plant.n_x)}
    return q | {f"R{j + 1}": LogUniform(*INPUT_WEIGHTS) for j in range(plant.n_u)}


def weight_overrides(plant: Plant, values: Mapping[str, Any]) -> dict[str, tuple[float, ...]]:
    """``{"Q": (...), "R": (...)}`` of a point's values of :func:`weight_parameters`."""
    return {
        "Q": tuple(float(values[f"Q{i + 1}"]) for i in range(plant.n_x)),
        "R": tuple(float(values[f"R{j + 1}"]) for j in range(plant.n_u)),
    }


def default_weight_point(plant: Plant) -> dict[str, float]:
    """The point of :func:`weight_parameters` at the default weights (:func:`weights`)."""
    Q, R = weights(plant, None, None)
    point = {f"Q{i + 1}": float(q) for i, q in enumerate(np.diag(Q))}
    return point | {f"R{j + 1}": float(r) for j, r in enumerate(np.diag(R))}


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """Diagonal ``Q`` and ``R``, log-uniform (:func:`weight_parameters`); the default weights are its
    default point where they lie in the bands. ``spec`` is not used: neither is it by the design."""
    parameters = weight_parameters(plant)
    default = default_weight_point(plant)
    inside = all(parameters[name].contains(value) for name, value in default.items())
    return SearchSpace(
        parameters, lambda values: weight_overrides(plant, values), default if inside else None
    )
