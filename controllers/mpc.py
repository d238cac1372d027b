"""Model-predictive control with CasADi: input bounds as constraints, Riccati terminal cost.

The prediction model is the plant's own discrete update ``x_next`` from :meth:`Plant.symbolic` (Euler
for the linear plants, Gymnasium's semi-implicit step with the velocity clip for the pendulum), so
the MPC predicts with exactly the dynamics that are simulated. Over a horizon of ``N`` samples it
minimises

    sum_{k<N} (x_k - x_r)' Q (x_k - x_r) + (u_k - u_r)' R (u_k - u_r) + (x_N - x_r)' P (x_N - x_r)

subject to ``u_low <= u_k <= u_high``, where ``(x_r, u_r)`` is the steady state of the reference and
``P`` the discrete LQR cost-to-go of the linearisation at the reference (``terminal="riccati"``) or
zero (``"none"``). With inactive bounds and the Riccati terminal cost, the first input of the plan
is the discrete LQR input on a linear plant.

Both formulations are single shooting: the inputs are the only decision variables, the states are
eliminated by rolling the model out symbolically, and the only constraints are box bounds. The
problem is built once with the initial state and the reference as parameters and re-valued each
step:

- a linear (affine) plant gives a *condensed QP* whose Hessian is constant and precomputed; only its
  gradient changes with the parameters (``daqp`` by default, or ``qrqp``, ``osqp``);
- a nonlinear plant gives an NLP solved by SQP (``sqpmethod`` with ``qrqp`` on the exact Hessian),
  or by IPOPT. Each solve runs to convergence (at most :data:`SQP_MAX_ITER` iterations); an
  unconverged solve is a failure, not a real-time iteration passed off as a solution.

Angle states are handled by shifting the reference angle to the copy nearest the current angle,
``theta_r_eff = theta - wrap(theta - theta_r)``, passed as a parameter: the predicted cost is then
smooth in the inputs, and at the antipode (the pendulum upright, where the wrapped error jumps
between -pi and pi) it still has a gradient that starts the swing instead of a tie.

Every solve is checked: the solver's ``stats()["success"]``, a finite plan, and the bounds. On a
failure, :attr:`MPC.status` says what failed and the command comes from the documented fallback:
the next input of the previous successful plan while it lasts (fewer than ``N`` samples old), else
the LQR law ``u_r - K (x - x_r)`` of the terminal design. A non-finite input is never returned.

Size: one controller family whole (settings, the CasADi problem, warm start and fallback, the search
space); the offset-free member builds on it in :mod:`controllers.ofmpc`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from common.limits import MAX_NLP_HORIZON
from controllers.base import STATUS_OK, DecayTarget, Feedforward
from controllers.linear import design_point, lqr_design
from controllers.lqr import default_weight_point, weight_overrides, weight_parameters, weights
from controllers.search import Categorical, IntRange, SearchSpace
from controllers.settings import MPCSettings
from plants import ConfigError, Plant, SymbolicModel

QP_SOLVERS = ("qrqp", "daqp", "osqp")
"""Solvers of the condensed QP (linear plants only)."""
NLP_SOLVERS = ("sqp", "ipopt")
"""Solvers of the shooting NLP (any plant)."""
SQP_MAX_ITER = 50
"""Iteration limit of one SQP solve; reaching it counts as a failed solve."""
BOUND_TOL = 1e-9
"""How far (absolute) a plan may stray outside the input bounds before it is rejected."""

HORIZONS = (5, 60)
"""Band of the searched horizon in samples (log-uniform: as many short horizons as long ones). Below
5 samples the plan barely sees the input bound; 60 samples (1.5 times the default 40; 3 s at dt =
0.05 s) span the settling time that the shipped tune specifications ask for (Ts <= 3 s at most). The
shooting NLP's set-up grows steeply with the horizon (13 s at 100); up to 60 it stays near 0.1 s."""
TERMINALS = ("riccati", "none")
"""The searched terminal costs. The choice matters wherever the horizon is shorter than the
settling time: without the Riccati cost-to-go a short-horizon plan is a different, less aggressive
law, while with it the first input is LQR's whenever the bounds are inactive."""

_QRQP_QUIET = {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}


def is_affine(model: SymbolicModel) -> bool:
    """Whether the discrete update ``x_next`` is affine in ``(x, u)``, so the MPC problem is a QP."""
    return bool(ca.is_linear(model.x_next, ca.vertcat(model.x, model.u)))


def resolve_solver(name: str, plant: Plant, model: SymbolicModel) -> str:
    """The solver for ``mpc.solver=name``: ``"auto"`` picks ``daqp`` if the plant is affine, else ``sqp``.

    Raises
    ------
    ConfigError
        If a QP solver is asked for on a nonlinear plant.
    """
    affine = is_affine(model)
    if name == "auto":
        return "daqp" if affine else "sqp"
    if name in QP_SOLVERS and not affine:
        raise ConfigError(
            f"mpc.solver={name!r} solves QPs, but {plant.name!r} has nonlinear dynamics; "
            f"use one of {', '.join(('auto', *NLP_SOLVERS))}"
        )
    return name


def terminal_design(plant: Plant, Q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Discrete LQR on the linearisation at the default reference's steady state.

    Returns
    -------
    K : ndarray, shape (n_u, n_x)
        The LQR gain (the fallback law).
    P : ndarray, shape (n_x, n_x)
        Solution of the discrete algebraic Riccati equation, the infinite-horizon cost-to-go.
    """
    lin = design_point(plant, discrete=True)
    gain, riccati, _ = lqr_design(plant, lin, Q, R, "the MPC's terminal design (dlqr)")
    return gain, riccati


def shooting_cost(
    model: SymbolicModel,
    horizon: int,
    Q: np.ndarray,
    R: np.ndarray,
    P: np.ndarray,
    *,
    disturbance: bool = False,
) -> tuple[Any, list[Any], Any]:
    """The MPC cost as an expression of the stacked inputs and scalar parameters (single shooting).

    Parameters
    ----------
    model : SymbolicModel
        The plant's symbolic dynamics; ``x_next`` is rolled out ``horizon`` times.
    horizon : int
        ``N``, in samples.
    Q : ndarray, shape (n_x, n_x)
    R : ndarray, shape (n_u, n_u)
    P : ndarray, shape (n_x, n_x)
        Terminal weight (zero for no terminal cost).
    disturbance : bool
        Add a constant input disturbance ``d`` (n_u) to the parameters, predicted as the harness's
        load enters the plant: ``x_{k+1} = x_next(x_k, u_k + d)`` (offset-free MPC,
        :mod:`controllers.ofmpc`).

    Returns
    -------
    U : casadi.SX, shape (N n_u, 1)
        Inputs ``[u_0; u_1; ...; u_{N-1}]``.
    params : list of casadi.SX scalars
        ``[x_0 (n_x), x_r (n_x), u_r (n_u)]``, then ``d (n_u)`` with ``disturbance``: scalars,
        because CasADi converts a Python float into a function argument several times faster than a
        numpy vector.
    cost : casadi.SX, scalar
    """
    n_x, n_u = model.x.numel(), model.u.numel()
    step = ca.Function("x_next", [model.x, model.u], [model.x_next])
    U = ca.SX.sym("U", n_u * horizon)
    params = [ca.SX.sym(f"p{i}") for i in range(2 * n_x + n_u * (2 if disturbance else 1))]
    x = ca.vertcat(*params[:n_x])
    x_ref, u_ref = ca.vertcat(*params[n_x : 2 * n_x]), ca.vertcat(*params[2 * n_x : 2 * n_x + n_u])
    d = ca.vertcat(*params[2 * n_x + n_u :])
    cost: Any = 0
    for k in range(horizon):
        u_k = U[k * n_u : (k + 1) * n_u]
        cost += ca.bilin(ca.DM(Q), x - x_ref) + ca.bilin(ca.DM(R), u_k - u_ref)
        # Without a disturbance the expression is the plain MPC's, unchanged (no "+ 0" in it).
        x = step(x, u_k + d if disturbance else u_k)
    return U, params, cost + ca.bilin(ca.DM(P), x - x_ref)


def _shifted(v: Any, n_u: int) -> Any:
    """A plan advanced by one sample, its last input repeated: the warm start for the next step."""
    if v.numel() == n_u:  # CasADi slices v[n_u:] of a one-sample plan to 1-by-0, which vertcat stacks
        return v
    return ca.vertcat(v[n_u:], v[-n_u:])


class _Shooting:
    """What both formulations share: bounds over the horizon, the warm start, the check of a plan.

    A subclass builds :attr:`solver` (the CasADi function called each step; tests replace it to force
    failures) and ``_data``, a CasADi function of ``(*p, previous plan, previous multipliers)`` that
    returns the parameter-dependent solver input and both warm starts shifted by one sample. Taking
    the parameters as scalars and the warm start as the previous DM output means that no numpy array
    is converted to a DM in the loop: that conversion alone costs about 15 us per array.
    """

    solver: Any
    _data: Any

    def __init__(self, U: Any, bounds: tuple[np.ndarray, np.ndarray]) -> None:
        self.n_u = bounds[0].size
        self.horizon = U.numel() // self.n_u
        low, high = (np.tile(b, self.horizon) for b in bounds)
        self._lbx, self._ubx = ca.DM(low), ca.DM(high)
        self._low, self._high = low - BOUND_TOL, high + BOUND_TOL
        self.reset()

    def _shift_function(self, name: str, params: list[Any], first: Any) -> Any:
        prev, lam = ca.SX.sym("prev", self._lbx.numel()), ca.SX.sym("lam", self._lbx.numel())
        outputs = [first, _shifted(prev, self.n_u), _shifted(lam, self.n_u)]
        return ca.Function(name, [*params, prev, lam], outputs)

    def reset(self) -> None:
        """Forget the warm start (primal plan and bound multipliers)."""
        self._prev = ca.DM.zeros(self._lbx.numel())
        self._lam = ca.DM.zeros(self._lbx.numel())

    def _call(self, first: Any, warm: Any, lam: Any) -> list[Any]:
        raise NotImplementedError

    def solve(self, p: list[float]) -> tuple[np.ndarray | None, str]:
        """Solve for the parameters ``p`` (see :func:`shooting_cost`).

        Returns
        -------
        plan : ndarray, shape (N, n_u), or None
            The optimal inputs, or ``None`` if the solver failed or its plan is unusable.
        why : str
            :data:`~controllers.base.STATUS_OK` or what failed.
        """
        first, warm, lam = self._data(*p, self._prev, self._lam)
        try:
            # Both conic and nlpsol return the primal solution first and the bound multipliers 4th.
            out = self._call(first, warm, lam)
        except RuntimeError as exc:
            why = f"solver raised: {_first_line(exc)}"
        else:
            stats = self.solver.stats()
            plan = np.array(out[0].nonzeros())
            if not stats["success"]:
                why = f"solver failed ({stats.get('return_status', 'no status')})"
            # Comparisons with NaN are false, so this also rejects a non-finite plan.
            elif not ((plan >= self._low).all() and (plan <= self._high).all()):
                why = "solver returned a plan outside the input bounds or not finite"
            else:
                self._prev, self._lam = out[0], out[3]
                return plan.reshape(self.horizon, self.n_u), STATUS_OK
        # Keep the warm start moving with time, so that the next solve starts from the right sample.
        self._prev, self._lam = warm, lam
        return None, why


class CondensedQP(_Shooting):
    """MPC of an affine plant as a box-constrained QP in the inputs: ``min 0.5 U' H U + g(p)' U``.

    ``H`` is constant, computed once and passed as a prebuilt DM; only the gradient ``g``, affine in
    the parameters, changes. ``qrqp`` gets the primal warm start only: warm-started with the
    previous bound multipliers, it was seen (CasADi 3.8.2) to return points outside the bounds while
    reporting success. ``daqp`` (the default: a dual active-set method, faster than ``qrqp`` beyond
    a horizon of about 20) gets the primal warm start too; ``osqp`` gets both.
    """

    def __init__(
        self, U: Any, params: list[Any], cost: Any, bounds: tuple[np.ndarray, np.ndarray], solver: str
    ) -> None:
        super().__init__(U, bounds)
        hess, grad = ca.hessian(cost, U)
        if ca.depends_on(hess, ca.vertcat(U, *params)):
            raise ConfigError("the MPC cost is not quadratic in the inputs: the plant is not affine")
        self._H = ca.DM(ca.evalf(hess))
        if not np.all(np.isfinite(np.array(self._H))):
            raise ConfigError("the MPC's QP Hessian is not finite: the weights Q, R are too large")
        self._data = self._shift_function("mpc_qp_data", params, ca.substitute(grad, U, 0 * U))
        self._dual = solver == "osqp"
        if solver == "qrqp":
            opts: dict[str, Any] = dict(_QRQP_QUIET)
        elif solver == "daqp":
            opts = {"error_on_fail": False}
        else:
            # ADMM's default accuracy (1e-3) is far from the exact QP. No polishing: it prints a line
            # whenever no bound is active, and with these tolerances the plan is exact to ~1e-10.
            osqp = {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": False, "max_iter": 20000}
            opts = {"osqp": osqp, "warm_start_dual": True, "error_on_fail": False}
        qp = {"h": self._H.sparsity(), "a": ca.Sparsity(0, U.numel())}
        self.solver = ca.conic("mpc_qp", solver, qp, opts)

    def _call(self, first: Any, warm: Any, lam: Any) -> list[Any]:
        none = ca.DM()
        lam_x0 = lam if self._dual else none
        return self.solver.call(
            [self._H, first, none, none, none, self._lbx, self._ubx, warm, lam_x0, none, none, none]
        )


class ShootingNLP(_Shooting):
    """MPC of any plant as a single-shooting NLP in the inputs, with box bounds only.

    ``sqp``: CasADi's ``sqpmethod`` on the exact Hessian (the inner QP by ``qrqp``), run to
    convergence; from the shifted previous plan that typically takes one or two iterations.
    ``ipopt``: the same NLP by interior point (slower; for cross-checks).
    """

    def __init__(
        self, U: Any, params: list[Any], cost: Any, bounds: tuple[np.ndarray, np.ndarray], solver: str
    ) -> None:
        super().__init__(U, bounds)
        p = ca.vertcat(*params)
        self._data = self._shift_function("mpc_nlp_data", params, p)
        opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
        if solver == "sqp":
            opts |= {
                "hessian_approximation": "exact",
                "qpsol": "qrqp",
                "qpsol_options": _QRQP_QUIET,
                "max_iter": SQP_MAX_ITER,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
            }
            plugin = "sqpmethod"
        else:
            # IPOPT relaxes bounds by 1e-8 by default; the plan must lie within them.
            opts |= {"ipopt": {"print_level": 0, "sb": "yes", "bound_relax_factor": 0.0}}
            plugin = "ipopt"
        self.solver = ca.nlpsol("mpc_nlp", plugin, {"x": U, "p": p, "f": cost}, opts)

    def _call(self, first: Any, warm: Any, lam: Any) -> list[Any]:
        none = ca.DM()
        return self.solver.call([warm, first, self._lbx, self._ubx, none, none, lam, none])


def _first_line(exc: Exception) -> str:
    lines = [line for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


class MPC:
    """The controller: re-values the prebuilt problem each step and applies the first planned input.

    Attributes
    ----------
    formulation : str
        Which problem and solver, e.g. ``"condensed QP, qrqp"`` (for provenance).
    plan : ndarray, shape (N, n_u), or None
        The latest successful plan (inputs over the horizon).
    backend : CondensedQP or ShootingNLP
        The prebuilt problem; its ``solver`` is the CasADi function called each step.
    """

    name = "mpc"

    def __init__(
        self, plant: Plant, backend: CondensedQP | ShootingNLP, gain: np.ndarray, design: dict[str, Any]
    ) -> None:
        self.design = {**design, "fallback_gain": np.atleast_2d(gain).tolist()}
        self.formulation: str = design["formulation"]
        self.status = STATUS_OK
        self.plan: np.ndarray | None = None
        self.backend = backend
        self._gain = gain
        self._ff = Feedforward(plant)
        self._angles = np.asarray(plant.angle_states)
        self._has_angles = bool(self._angles.any())
        self._n_x = plant.n_x
        self._age = 0

    def reset(self) -> None:
        """Forget the warm start and the previous plan."""
        self.backend.reset()
        self.plan, self._age, self.status = None, 0, STATUS_OK

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input, shape (n_u,), for state ``x`` (n_x,) and reference ``r`` (n_y,) at ``t`` (s)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self._n_x,):
            raise ValueError(f"x must have shape ({self._n_x},), got {x.shape}")
        return self.command(x, *self._ff.steady_state(r))

    def command(
        self, x: np.ndarray, x_ss: np.ndarray, u_ss: np.ndarray, d: np.ndarray | None = None
    ) -> np.ndarray:
        """The first planned input, shape (n_u,), from state ``x`` (n_x,) toward the steady state
        ``(x_ss (n_x,), u_ss (n_u,))``; with ``d`` (n_u,), the input disturbance the problem was built
        for (:func:`build` with ``disturbance=True``), predicted as ``x_next(x, u + d)``."""
        if not np.isfinite(x).all():
            # qrqp was seen to report success (and return zeros) on a NaN gradient: do not ask it.
            return self._fallback(x, x_ss, u_ss, "state not finite")
        x_ref = x_ss
        if self._has_angles:
            # The copy of the reference angle nearest the current angle: a smooth cost in the inputs.
            x_ref = np.where(self._angles, x - self._ff.state_error(x, x_ss), x_ss)
        p = [*x.tolist(), *x_ref.tolist(), *u_ss.tolist()]
        plan, why = self.backend.solve(p if d is None else [*p, *d.tolist()])
        if plan is not None:
            self.plan, self._age, self.status = plan, 0, STATUS_OK
            return plan[0].copy()
        return self._fallback(x, x_ss, u_ss, why)

    def _fallback(self, x: np.ndarray, x_ss: np.ndarray, u_ss: np.ndarray, why: str) -> np.ndarray:
        """The next input of the previous plan while it lasts, else the LQR law; always finite."""
        self._age += 1
        if self.plan is not None and self._age < len(self.plan):
            self.status = f"fallback: {why}; applied input {self._age} of the plan of {self._age} step(s) ago"
            return self.plan[self._age].copy()
        u = u_ss - self._gain @ self._ff.state_error(x, x_ss)
        if np.all(np.isfinite(u)):
            self.status = f"fallback: {why}; applied the LQR law u_ss - K (x - x_ss)"
            return u
        self.status = f"fallback: {why}; applied the steady-state input u_ss (the LQR law is not finite)"
        return u_ss.copy()


def make(plant: Plant, settings: MPCSettings, spec: DecayTarget) -> MPC:
    """MPC for ``plant``: a condensed QP for an affine plant, a shooting NLP (SQP) otherwise.

    The weights default as LQR's (:func:`controllers.lqr.weights`); the terminal cost and the fallback
    gain come from ``dlqr`` on the linearisation at the default reference's steady state. The
    specification's K is not used: like LQR, MPC trades error against effort through Q and R.

    Raises
    ------
    ConfigError
        For weights of the wrong size, a QP solver on a nonlinear plant, a plant that is not
        controllable at the reference, or a terminal design or set-up that fails numerically.
    """
    return build(plant, settings)


def build(plant: Plant, settings: MPCSettings, *, disturbance: bool = False) -> MPC:
    """The MPC of :func:`make`; with ``disturbance``, its prediction model takes a constant input
    disturbance as a parameter (:func:`shooting_cost`), given to each :meth:`MPC.command`.

    Raises
    ------
    ConfigError
        As :func:`make`.
    """
    Q, R = weights(plant, settings.Q, settings.R)
    gain, riccati = terminal_design(plant, Q, R)
    P = riccati if settings.terminal == "riccati" else np.zeros_like(riccati)
    model = plant.symbolic()
    solver = resolve_solver(settings.solver, plant, model)
    if solver in NLP_SOLVERS and settings.horizon > MAX_NLP_HORIZON:
        raise ConfigError(
            f"mpc.horizon={settings.horizon} is beyond {MAX_NLP_HORIZON}, the bound for a shooting NLP "
            f"(solver {solver}, on {plant.name!r}): its CasADi set-up grows steeply with the horizon "
            f"(about 13 s at 100, 110 s at 150); give mpc.horizon <= {MAX_NLP_HORIZON}"
        )
    design = {
        "horizon": settings.horizon,
        "Q": np.diag(Q).tolist(),
        "R": np.diag(R).tolist(),
        "terminal": settings.terminal,
    }
    try:
        U, params, cost = shooting_cost(model, settings.horizon, Q, R, P, disturbance=disturbance)
        if solver in QP_SOLVERS:
            backend: CondensedQP | ShootingNLP = CondensedQP(U, params, cost, plant.bounds, solver)
            design["formulation"] = f"condensed QP, {solver}"
        else:
            backend = ShootingNLP(U, params, cost, plant.bounds, solver)
            design["formulation"] = "shooting NLP, " + ("sqpmethod + qrqp" if solver == "sqp" else solver)
    except RuntimeError as exc:  # CasADi refuses the problem at set-up
        raise ConfigError(
            f"MPC set-up failed for {plant.name!r} (horizon {settings.horizon}, solver {solver}): "
            f"{_first_line(exc)}"
        ) from None
    return MPC(plant, backend, gain, design)


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """Diagonal ``Q`` and ``R`` as LQR's (:func:`controllers.lqr.weight_parameters`), the horizon
    (:data:`HORIZONS`, at most :data:`~common.limits.MAX_NLP_HORIZON`) and the terminal cost
    (:data:`TERMINALS`); the default settings are its default point where they lie in the bands.
    ``spec`` is not used: neither is it by the design."""
    parameters: dict[str, Any] = weight_parameters(plant)
    parameters["horizon"] = IntRange(HORIZONS[0], min(HORIZONS[1], MAX_NLP_HORIZON), log=True)
    parameters["terminal"] = Categorical(TERMINALS)

    def compose(values: Mapping[str, Any]) -> dict[str, Any]:
        return weight_overrides(plant, values) | {
            "horizon": values["horizon"],
            "terminal": values["terminal"],
        }

    defaults = MPCSettings()
    default = default_weight_point(plant) | {"horizon": defaults.horizon, "terminal": defaults.terminal}
    inside = all(parameters[name].contains(value) for name, value in default.items())
    return SearchSpace(parameters, compose, default if inside else None)
