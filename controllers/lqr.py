"""Linear-quadratic regulator with python-control (``dlqr`` by default, ``lqr`` optionally)."""

from __future__ import annotations

import numpy as np

from controllers.base import Specification
from controllers.linear import StateFeedback, design_point, lqr_design
from controllers.settings import LQRSettings
from plants import ConfigError, Plant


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


def make(plant: Plant, settings: LQRSettings, spec: Specification) -> StateFeedback:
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
    # dlqr's closed-loop eigenvalues are discrete; also give them as continuous poles ln(z) / dt.
    cont = np.log(poles.astype(complex)) / plant.dt if settings.discrete else poles
    summary["closed_loop_poles"] = [
        float(p.real) if abs(p.imag) < 1e-12 else f"{p.real:.6g}{p.imag:+.6g}j" for p in cont
    ]
    return StateFeedback("lqr", plant, gain, summary)
