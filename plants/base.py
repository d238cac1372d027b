"""The plant interface: one frozen description per system, dynamics written once.

A :class:`Plant` carries its continuous-time right-hand side ``x' = f(x, u; p)`` and output map
``y = g(x; p)`` as plain functions of scalar components and an :class:`~plants.ops.Ops` namespace.
The same definition is evaluated on numpy arrays (simulation, learning environments, batched over a
leading axis) and on CasADi symbols (linearisation, the MPC model).

The discrete update rule is explicit: an integrator from :data:`INTEGRATORS` applied to ``f``
(forward Euler, as the paper, by default), or a plant's own rule where the plant is defined by one
(Gymnasium's Pendulum-v1 uses a semi-implicit step with a velocity clip).

Input saturation is :func:`saturate`, beside the bounds. Nothing in this module saturates on its own:
the closed-loop harness and the learning environment call it, so that every controller sees the same
limits.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from common import validate
from common.errors import ConfigError
from plants.ops import NUMPY, Ops, casadi_ops
from plants.ranges import ParameterRange

__all__ = ["INTEGRATORS", "ConfigError", "Plant", "SymbolicModel", "euler", "rk4", "saturate", "wrap_angle"]


Components = list[Any]
"""Scalar components of a vector: numpy arrays of one batch shape, or CasADi scalars."""

RHS = Callable[[Components, Components, Mapping[str, float], Ops], Sequence[Any]]
"""``rhs(x, u, params, ops) -> dx/dt`` on components."""

OutputMap = Callable[[Components, Mapping[str, float], Ops], Sequence[Any]]
"""``output(x, params, ops) -> y`` on components."""

UpdateRule = Callable[[Components, Components, Mapping[str, float], float, Ops], Sequence[Any]]
"""``update(x, u, params, dt, ops) -> x_next`` on components: a plant's own discrete rule."""


def euler(rhs: RHS, x: Components, u: Components, p: Mapping[str, float], dt: float, ops: Ops) -> list[Any]:
    """Forward Euler step ``x + dt f(x, u)`` (the paper's integrator)."""
    dx = rhs(x, u, p, ops)
    return [xi + dt * di for xi, di in zip(x, dx, strict=True)]


def rk4(rhs: RHS, x: Components, u: Components, p: Mapping[str, float], dt: float, ops: Ops) -> list[Any]:
    """Classical fourth-order Runge-Kutta step with ``u`` held over the sample (zero-order hold)."""

    def shifted(k: Sequence[Any], h: float) -> list[Any]:
        return [xi + h * ki for xi, ki in zip(x, k, strict=True)]

    k1 = rhs(x, u, p, ops)
    k2 = rhs(shifted(k1, dt / 2), u, p, ops)
    k3 = rhs(shifted(k2, dt / 2), u, p, ops)
    k4 = rhs(shifted(k3, dt), u, p, ops)
    return [xi + dt / 6 * (a + 2 * b + 2 * c + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)]


INTEGRATORS: Mapping[str, Callable[..., list[Any]]] = MappingProxyType({"euler": euler, "rk4": rk4})
"""Integrators a plant without its own update rule may use, by name."""


def saturate(u: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Clip a commanded input to the box ``[low, high]``.

    Parameters
    ----------
    u : ndarray, shape (..., n_u)
        Commanded input; any leading batch shape.
    low, high : ndarray, shape (n_u,)
        Input bounds.

    Returns
    -------
    ndarray, shape (..., n_u)
        The applied input. Non-finite commands pass through unchanged (``clip`` keeps NaN), so the
        caller can detect them rather than apply a silently invented value.
    """
    return np.clip(u, low, high)


def wrap_angle(a: Any) -> Any:
    """Shortest signed angle equivalent to ``a``, in ``[-pi, pi)`` (Gymnasium's ``angle_normalize``)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _components(x: np.ndarray, n: int, what: str) -> Components:
    x = np.asarray(x, dtype=float)
    if x.shape[-1:] != (n,):
        raise ValueError(f"{what} must have trailing dimension {n}, got shape {x.shape}")
    return [x[..., i] for i in range(n)]


def _stack(parts: Sequence[Any]) -> np.ndarray:
    if all(np.ndim(part) == 0 for part in parts):
        # One sample (a closed loop's step): the same array as stacking, without the broadcast, which
        # cost most of a step's time.
        return np.array(parts)
    return np.stack(np.broadcast_arrays(*parts), axis=-1)


def _finite_tuple(values: Sequence[float], what: str, n: int | None = None) -> tuple[float, ...]:
    return validate.numbers(values, what, n=n)


@dataclass(frozen=True)
class Plant:
    """A dynamical system behind the interface every controller and the harness use.

    Build one with a plant module's ``make()`` or :func:`plants.make_plant`; derive perturbed copies
    with :meth:`with_params` and :meth:`replace`. Instances are immutable and validated on creation.
    """

    name: str
    """Registry name, e.g. ``"first_order"``."""
    rhs: RHS = field(repr=False)
    """Continuous-time dynamics ``x' = f(x, u; p)``, written once on components."""
    output_map: OutputMap = field(repr=False)
    """Output map ``y = g(x; p)``."""
    state_names: tuple[str, ...]
    """Names of the state components (their number is ``n_x``)."""
    input_names: tuple[str, ...]
    """Names of the input components (``n_u``)."""
    output_names: tuple[str, ...]
    """Names of the output components (``n_y``)."""
    u_low: tuple[float, ...]
    """Lower input bounds, one per input."""
    u_high: tuple[float, ...]
    """Upper input bounds, one per input; each strictly above its lower bound."""
    x0: tuple[float, ...]
    """Default initial state (the paper's test condition)."""
    y_ref: tuple[float, ...]
    """Default output reference (the paper's test condition)."""
    params: Mapping[str, float] = field(default_factory=dict)
    """Named physical parameters passed to ``rhs`` and ``output_map``."""
    dt: float = 0.05
    """Sample time in seconds (the paper: 0.05 s)."""
    integrator: str = "euler"
    """Integrator for the discrete update when the plant has no ``update_rule`` of its own."""
    update_rule: UpdateRule | None = field(default=None, repr=False)
    """The plant's own discrete update, overriding ``integrator`` (e.g. Gymnasium's pendulum step)."""
    angle_outputs: tuple[bool, ...] = ()
    """Per output: True where the output is an angle, so its error is wrapped. Empty: none are."""
    angle_states: tuple[bool, ...] = ()
    """Per state: True where the state is an angle. Empty: none are."""
    description: str = ""
    """One line for ``bench list``."""
    ranges: Mapping[str, ParameterRange] = field(default_factory=dict)
    """Valid range of each named parameter where the plant's physics has one
    (:class:`~plants.ranges.ParameterRange`); a parameter not named has none. Not enforced here: a
    scenario that draws a truth outside it is refused (:func:`scenarios.episodes.draw_episodes`)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        n_x, n_u, n_y = len(self.state_names), len(self.input_names), len(self.output_names)
        if min(n_x, n_u, n_y) == 0:
            raise ConfigError(f"plant {self.name!r} needs at least one state, input and output")
        set_(self, "u_low", _finite_tuple(self.u_low, "u_low", n_u))
        set_(self, "u_high", _finite_tuple(self.u_high, "u_high", n_u))
        if any(lo >= hi for lo, hi in zip(self.u_low, self.u_high, strict=True)):
            raise ConfigError(
                f"input bounds of {self.name!r} are empty: need u_low < u_high, "
                f"got u_low={self.u_low}, u_high={self.u_high}"
            )
        set_(self, "x0", _finite_tuple(self.x0, "x0", n_x))
        set_(self, "y_ref", _finite_tuple(self.y_ref, "y_ref", n_y))
        set_(self, "dt", validate.number(self.dt, "dt", low=0, low_open=True, unit="seconds"))
        if self.update_rule is None and self.integrator not in INTEGRATORS:
            raise ConfigError(f"unknown integrator {self.integrator!r}; valid: {', '.join(INTEGRATORS)}")
        params = {k: validate.number(v, f"parameter {k} of {self.name!r}") for k, v in self.params.items()}
        set_(self, "params", MappingProxyType(params))
        unknown = sorted(set(self.ranges) - set(params))
        if unknown:
            raise ConfigError(
                f"ranges of {self.name!r} name no parameter: {unknown}; parameters: {list(params)}"
            )
        set_(self, "ranges", MappingProxyType(dict(self.ranges)))
        set_(self, "angle_outputs", tuple(bool(a) for a in self.angle_outputs) or (False,) * n_y)
        set_(self, "angle_states", tuple(bool(a) for a in self.angle_states) or (False,) * n_x)
        if len(self.angle_outputs) != n_y or len(self.angle_states) != n_x:
            raise ConfigError("angle_outputs / angle_states must have one flag per output / state")
        self._probe()

    def __getstate__(self) -> dict[str, Any]:
        """The fields to pickle, ``params`` as a dict (a mapping proxy does not pickle), so that a plant
        travels to worker processes; its functions travel by their import path."""
        state = {k: v for k, v in self.__dict__.items() if k != "_limits"}  # a cache, built again
        return state | {"params": dict(self.params), "ranges": dict(self.ranges)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        ranges = MappingProxyType(dict(state["ranges"]))
        self.__dict__.update(state, params=MappingProxyType(dict(state["params"])), ranges=ranges)

    def _probe(self) -> None:
        """Refuse parameters with which the dynamics cannot be evaluated at all.

        Finite parameters can still break the equations (``m = 0`` divides by zero, ``wn = 1e300``
        overflows ``wn**2`` on Python floats): that is a bad input, found here once, at ``x0`` with the
        middle of the input bounds, rather than as a traceback in whatever evaluates the plant first.
        """
        x, u = np.asarray(self.x0), np.asarray(self.u_low) / 2 + np.asarray(self.u_high) / 2  # no overflow
        try:
            with np.errstate(all="ignore"):
                values = np.concatenate([self.f(x, u), self.step(x, u), self.output(x)])
        except (ArithmeticError, ValueError) as exc:
            raise ConfigError(
                f"the dynamics of {self.name!r} cannot be evaluated with params {dict(self.params)} "
                f"and dt={self.dt:g} ({type(exc).__name__}: {exc})"
            ) from None
        if not np.all(np.isfinite(values)):
            raise ConfigError(
                f"the dynamics of {self.name!r} are not finite at x0={list(self.x0)} with params "
                f"{dict(self.params)}, dt={self.dt:g} and the middle of the input bounds "
                f"u={u.tolist()}: a parameter, dt or an input bound is too large"
            )

    # -- sizes and bounds -------------------------------------------------------------------------
    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def n_y(self) -> int:
        """Number of outputs."""
        return len(self.output_names)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Input bounds ``(low, high)`` as arrays of shape (n_u,)."""
        return np.asarray(self.u_low), np.asarray(self.u_high)

    @functools.cached_property
    def _limits(self) -> tuple[np.ndarray, np.ndarray]:
        """:attr:`bounds`, built once and read-only (the harness saturates every sample)."""
        low, high = self.bounds
        low.flags.writeable, high.flags.writeable = False, False
        return low, high

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """Apply the input bounds with :func:`saturate`; shape (..., n_u) in and out."""
        return saturate(np.asarray(u, dtype=float), *self._limits)

    # -- numpy evaluation (batched over leading axes) ----------------------------------------------
    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Continuous-time derivative; ``x`` of shape (..., n_x), ``u`` (..., n_u) -> (..., n_x)."""
        xs, us = _components(x, self.n_x, "x"), _components(u, self.n_u, "u")
        return _stack(self.rhs(xs, us, self.params, NUMPY))

    def step(self, x: np.ndarray, u: np.ndarray, params: Mapping[str, Any] | None = None) -> np.ndarray:
        """Discrete update over one sample ``dt`` with ``u`` held; shapes as :meth:`f`.

        ``u`` is used as given: saturate it first (the harness does). ``params`` replaces
        :attr:`params` for this update, with values that broadcast against the batch: arrays of shape
        (B,) for states (B, n_x) give every row its own parameters (a population trained on
        per-agent truths); they are not validated here.
        """
        xs, us = _components(x, self.n_x, "x"), _components(u, self.n_u, "u")
        return _stack(self._update(xs, us, NUMPY, self.params if params is None else params))

    def output(self, x: np.ndarray) -> np.ndarray:
        """Output map; ``x`` of shape (..., n_x) -> (..., n_y)."""
        return _stack(self.output_map(_components(x, self.n_x, "x"), self.params, NUMPY))

    def error(self, y_ref: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Tracking error ``y_ref - y``, wrapped to the shortest signed angle on angle outputs."""
        e = np.asarray(y_ref, dtype=float) - np.asarray(y, dtype=float)
        if not any(self.angle_outputs) and e.shape[-1:] == (self.n_y,):
            return e  # what the wrap below leaves, without computing it (a PID asks every sample)
        return np.where(self.angle_outputs, wrap_angle(e), e)

    def _update(
        self, xs: Components, us: Components, ops: Ops, params: Mapping[str, Any] | None = None
    ) -> Sequence[Any]:
        p = self.params if params is None else params
        if self.update_rule is not None:
            return self.update_rule(xs, us, p, self.dt, ops)
        return INTEGRATORS[self.integrator](self.rhs, xs, us, p, self.dt, ops)

    # -- symbolic evaluation ------------------------------------------------------------------------
    def symbolic(self, sym: str = "SX") -> SymbolicModel:
        """The same dynamics as CasADi expressions (``sym`` is ``"SX"`` or ``"MX"``)."""
        import casadi as ca

        kind = getattr(ca, sym)
        x, u = kind.sym("x", self.n_x), kind.sym("u", self.n_u)
        xs, us, ops = [x[i] for i in range(self.n_x)], [u[i] for i in range(self.n_u)], casadi_ops()
        return SymbolicModel(
            x=x,
            u=u,
            f=ca.vertcat(*self.rhs(xs, us, self.params, ops)),
            x_next=ca.vertcat(*self._update(xs, us, ops)),
            y=ca.vertcat(*self.output_map(xs, self.params, ops)),
        )

    # -- copies --------------------------------------------------------------------------------------
    def with_params(self, **changes: float) -> Plant:
        """A copy with some named parameters changed (e.g. a perturbed plant for robustness)."""
        unknown = sorted(set(changes) - set(self.params))
        if unknown:
            valid = ", ".join(self.params) or "(none)"
            raise ConfigError(f"unknown parameter(s) {unknown} for plant {self.name!r}; valid: {valid}")
        return dataclasses.replace(self, params={**self.params, **changes})

    def replace(self, **changes: Any) -> Plant:
        """A validated copy with fields changed, e.g. ``plant.replace(dt=0.01, x0=(0.5,))``."""
        valid = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ConfigError(f"unknown plant field(s) {unknown}; valid: {', '.join(sorted(valid))}")
        return dataclasses.replace(self, **changes)

    def describe(self) -> dict[str, Any]:
        """A JSON-serialisable summary of the resolved plant, for provenance."""
        return {
            "name": self.name,
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "output_names": list(self.output_names),
            "u_low": list(self.u_low),
            "u_high": list(self.u_high),
            "x0": list(self.x0),
            "y_ref": list(self.y_ref),
            "params": dict(self.params),
            "dt": self.dt,
            "update": "own rule" if self.update_rule is not None else self.integrator,
        }


@dataclass(frozen=True)
class SymbolicModel:
    """CasADi expressions of one plant in the symbols ``x`` (n_x, 1) and ``u`` (n_u, 1)."""

    x: Any
    """State symbol."""
    u: Any
    """Input symbol."""
    f: Any
    """Continuous-time derivative ``f(x, u)``."""
    x_next: Any
    """Discrete update ``x_{k+1}(x, u)`` (the plant's integrator or own rule)."""
    y: Any
    """Output ``g(x)``."""
