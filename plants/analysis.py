"""Linearisation and equilibria, computed from a plant's one dynamics definition with CasADi.

CasADi's algorithmic differentiation gives exact Jacobians of the same expressions the simulator
evaluates, so a linear design (pole placement, LQR, the MPC's terminal cost) sees exactly the model
that is simulated, with no finite-difference step to tune.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plants.base import ConfigError, Plant


@dataclass(frozen=True)
class Linearisation:
    """State-space matrices of a plant at an operating point ``(x_op, u_op)``.

    ``A`` (n_x, n_x), ``B`` (n_x, n_u), ``C`` (n_y, n_x), ``D`` (n_y, n_u). With ``discrete=True``
    they describe ``x_{k+1} = A x_k + B u_k`` of the plant's own update rule over one sample ``dt``;
    otherwise ``x' = A x + B u``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x_op: np.ndarray
    u_op: np.ndarray
    dt: float | None
    """Sample time for a discrete-time linearisation, ``None`` for continuous time."""


def linearise(
    plant: Plant,
    x_op: np.ndarray | None = None,
    u_op: np.ndarray | None = None,
    *,
    discrete: bool = False,
) -> Linearisation:
    """Jacobians of the plant's dynamics and output map at ``(x_op, u_op)``.

    Parameters
    ----------
    plant : Plant
        The system.
    x_op : ndarray, shape (n_x,), optional
        Operating state; the plant's ``x0`` by default.
    u_op : ndarray, shape (n_u,), optional
        Operating input; zero by default.
    discrete : bool
        Linearise the discrete update rule (Euler, RK4 or the plant's own) instead of ``f``.

    Returns
    -------
    Linearisation
    """
    import casadi as ca

    x_op = np.asarray(plant.x0 if x_op is None else x_op, dtype=float).reshape(plant.n_x)
    u_op = np.zeros(plant.n_u) if u_op is None else np.asarray(u_op, dtype=float).reshape(plant.n_u)
    m = plant.symbolic()
    dyn = m.x_next if discrete else m.f
    jac = ca.Function(
        "linearisation",
        [m.x, m.u],
        [ca.jacobian(dyn, m.x), ca.jacobian(dyn, m.u), ca.jacobian(m.y, m.x), ca.jacobian(m.y, m.u)],
    )
    A, B, C, D = (np.array(M, dtype=float) for M in jac(x_op, u_op))
    return Linearisation(A, B, C, D, x_op, u_op, plant.dt if discrete else None)


def equilibrium(
    plant: Plant, y_ref: np.ndarray | None = None, x_guess: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The steady state ``(x_ss, u_ss)`` with ``f(x_ss, u_ss) = 0`` and ``g(x_ss) = y_ref``.

    Solved by Newton's method (CasADi ``rootfinder``) on the continuous dynamics; the plants here have
    as many inputs as outputs, so the system is square. For a linear plant one Newton step is exact.

    Parameters
    ----------
    plant : Plant
    y_ref : ndarray, shape (n_y,), optional
        Output reference; the plant's default by default.
    x_guess : ndarray, shape (n_x,), optional
        Starting state for Newton; the plant's ``x0`` by default.

    Returns
    -------
    x_ss : ndarray, shape (n_x,)
    u_ss : ndarray, shape (n_u,)

    Raises
    ------
    ConfigError
        If the plant is not square or no steady state is found for this reference.
    """
    import casadi as ca

    if plant.n_u != plant.n_y:
        raise ConfigError(
            f"reference feed-forward needs as many inputs as outputs; {plant.name!r} has "
            f"{plant.n_u} inputs and {plant.n_y} outputs"
        )
    y_ref = np.asarray(plant.y_ref if y_ref is None else y_ref, dtype=float).reshape(plant.n_y)
    m = plant.symbolic()
    z = ca.vertcat(m.x, m.u)
    ref = ca.SX.sym("r", plant.n_y)
    equations = ca.vertcat(m.f, m.y - ref)
    residual = ca.Function("residual", [z, ref], [equations])
    unreachable = f"no steady state of {plant.name!r} reaches the reference y_ref={y_ref.tolist()}"
    rank = ca.sprank(ca.jacobian(equations, z))
    if rank < z.numel():
        # CasADi's Newton refuses such a system at set-up (a RuntimeError): say why instead.
        raise ConfigError(
            f"{unreachable}: the steady-state equations f(x, u) = 0, y(x) = y_ref do not depend on "
            f"enough of x and u (structural rank {rank} of {z.numel()}), so the input cannot hold the "
            "output at a reference; is an input gain or another parameter zero?"
        )
    solver = ca.rootfinder("steady_state", "newton", residual, {"error_on_fail": False})
    guess = np.asarray(plant.x0 if x_guess is None else x_guess, dtype=float)
    z0 = np.concatenate([guess.reshape(plant.n_x), np.zeros(plant.n_u)])
    try:
        z_ss = np.array(solver(z0, y_ref), dtype=float).ravel()
    except RuntimeError as exc:  # a numerically singular Jacobian on the way, for instance
        raise ConfigError(f"{unreachable}: Newton's method failed ({_last_line(exc)})") from None
    if not (np.all(np.isfinite(z_ss)) and np.allclose(np.array(residual(z_ss, y_ref)), 0, atol=1e-8)):
        raise ConfigError(unreachable)
    return z_ss[: plant.n_x], z_ss[plant.n_x :]


def _last_line(exc: Exception) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__
