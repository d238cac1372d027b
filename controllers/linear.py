"""State feedback with reference feed-forward, shared by pole placement, LQR and the MPC's terminal cost.

The design boundary is here too: :func:`design_point` refuses a plant that its input cannot steer
(the one controllability check of ``place``, ``lqr`` and ``mpc``), and :func:`lqr_design` turns a
numerical failure of python-control or scipy into a :class:`~plants.ConfigError` that says what failed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import control
import numpy as np

from controllers.base import STATUS_OK, Feedforward
from plants import ConfigError, Linearisation, Plant, equilibrium, linearise

DESIGN_ERRORS = (ValueError, ArithmeticError, np.linalg.LinAlgError)
"""What python-control and scipy raise when a design is numerically impossible (``LinAlgError`` is a
``ValueError``; listed for the reader)."""
WEIGHT_SPREAD = 1e12
"""Largest ratio of the largest to the smallest non-zero LQR weight that a failed design is not
blamed on: beyond it the Riccati equation is numerically singular in double precision."""
WEIGHT_SIZE = 1e100
"""Largest LQR weight a failed design is not blamed on: the Riccati iteration squares products of
the weights, which overflow beyond about 1e154."""


def _vector(v: np.ndarray) -> list[float]:
    return [float(f"{x:.6g}") for x in np.ravel(v)]


def require_controllable(plant: Plant, lin: Linearisation) -> None:
    """Refuse a linearisation whose input cannot steer every state.

    Uses python-control's controllability matrix ``[B, AB, ..., A^(n-1) B]`` and numpy's rank.

    Raises
    ------
    ConfigError
        If the matrix is not finite or its rank is below ``n_x``; the message gives the rank and the
        operating point.
    """
    where = f"at x = {_vector(lin.x_op)}, u = {_vector(lin.u_op)}"
    with np.errstate(all="ignore"):  # an overflow is reported below, as a bad input
        ctrb = np.asarray(control.ctrb(lin.A, lin.B), dtype=float)
    if not np.all(np.isfinite(ctrb)):
        raise ConfigError(
            f"the linearisation of {plant.name!r} {where} overflows (A, B or A^k B is not finite): "
            "the plant parameters or dt are too large to design for"
        )
    rank = int(np.linalg.matrix_rank(ctrb))
    if rank < plant.n_x:
        inputs = ", ".join(plant.input_names)
        raise ConfigError(
            f"the plant {plant.name!r} is not controllable from {inputs} at this operating point ({where}): "
            f"controllability matrix rank {rank} of {plant.n_x}; check the input gains and parameters "
            f"(params: {dict(plant.params)})"
        )


def _steady_state(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    try:
        return equilibrium(plant)
    except ConfigError:
        # An input that cannot act on the plant also leaves no steady state; name the root cause
        # where it is that, checked at the plant's initial state with zero input.
        require_controllable(plant, linearise(plant))
        raise


def design_point(plant: Plant, *, discrete: bool) -> Linearisation:
    """Linearisation at the steady state of the plant's default reference (where the loop settles).

    Raises
    ------
    ConfigError
        If no steady state reaches the reference, or the plant is not controllable there.
    """
    x_ss, u_ss = _steady_state(plant)
    lin = linearise(plant, x_ss, u_ss, discrete=discrete)
    require_controllable(plant, lin)
    return lin


def require_finite(what: str, **arrays: np.ndarray) -> None:
    """Refuse a design whose result (gain, Riccati solution) is not finite."""
    bad = [
        name for name, value in arrays.items() if not np.all(np.isfinite(np.asarray(value, dtype=complex)))
    ]
    if bad:
        raise ConfigError(
            f"{what} produced a non-finite {' and '.join(bad)}: the design is numerically singular"
        )


def _weight_hint(Q: np.ndarray, R: np.ndarray) -> str:
    q, r = np.diag(Q), np.diag(R)
    weights = np.abs(np.concatenate([q, r]))
    nonzero = weights[weights > 0]
    with np.errstate(over="ignore"):  # a spread beyond the float range is inf, and still too wide
        spread = nonzero.max() / nonzero.min() if nonzero.size else 1.0
    if spread > WEIGHT_SPREAD:
        return (
            f"the weights are numerically singular (Q up to {q.max():g}, R down to {r.min():g}): only "
            f"their ratio sets the gain, so scale them closer together (within about {WEIGHT_SPREAD:g})"
        )
    if nonzero.size and nonzero.max() > WEIGHT_SIZE:
        return (
            f"the weights are too large for double precision (up to {nonzero.max():g}): only their "
            "ratio sets the gain, so scale them down"
        )
    return "check the weights and the plant parameters"


def lqr_design(
    plant: Plant, lin: Linearisation, Q: np.ndarray, R: np.ndarray, what: str = "LQR design"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``dlqr`` on a discrete linearisation, ``lqr`` on a continuous one, checked.

    Returns
    -------
    gain : ndarray, shape (n_u, n_x)
    riccati : ndarray, shape (n_x, n_x)
        Solution of the algebraic Riccati equation (the cost-to-go).
    poles : ndarray, shape (n_x,)
        Closed-loop eigenvalues.

    Raises
    ------
    ConfigError
        If the solver fails or returns a non-finite gain or Riccati solution.
    """
    design = control.dlqr if lin.dt is not None else control.lqr
    try:
        with np.errstate(all="ignore"):  # overflow shows up as the failure or as a non-finite result
            gain, riccati, poles = design(lin.A, lin.B, Q, R)
    except DESIGN_ERRORS as exc:
        raise ConfigError(f"{what} failed for {plant.name!r}: {_weight_hint(Q, R)} ({exc})") from None
    gain, riccati = np.atleast_2d(gain), np.atleast_2d(riccati)
    try:
        require_finite(what, gain=gain, riccati=riccati, poles=poles)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; {_weight_hint(Q, R)}") from None
    return gain, riccati, np.asarray(poles)


class StateFeedback:
    """``u = u_ss(r) - K (x - x_ss(r))`` with a fixed gain ``K`` (n_u, n_x)."""

    def __init__(self, name: str, plant: Plant, gain: np.ndarray, design: Mapping[str, Any]) -> None:
        self.name = name
        self.status = STATUS_OK
        self.gain = np.atleast_2d(np.asarray(gain, dtype=float))
        self.design = {**design, "gain": self.gain.tolist()}
        self._ff = Feedforward(plant)

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input, shape (n_u,)."""
        x_ss, u_ss = self._ff.steady_state(r)
        return u_ss - self.gain @ self._ff.state_error(x, x_ss)
