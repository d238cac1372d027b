"""Typed settings of every controller family (light to import: no solver is loaded here).

Every field is overridable from the command line as ``--set <controller>.<field>=<value>``; tuples are
written comma-separated (``--set lqr.Q=1,0.1``) and ``none`` restores a derived default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plants import ConfigError


def _check_positive(values: tuple[float, ...] | None, what: str, *, strict: bool) -> None:
    if values is None:
        return
    ok = all(math.isfinite(v) and (v > 0 if strict else v >= 0) for v in values)
    if not values or not ok:
        bound = "> 0" if strict else ">= 0"
        raise ConfigError(f"{what} must be a non-empty list of finite numbers {bound}, got {values}")


@dataclass(frozen=True)
class PlaceSettings:
    """Pole placement (python-control ``place``) on the linearisation at the reference."""

    poles: tuple[float, ...] | None = None
    """Closed-loop poles in continuous time (1/s, negative real). ``None``: from the specification's
    ``K`` so that the nominal error obeys ``e' + K e = 0`` where the order allows, i.e. ``-K`` for a
    first-order plant and ``(-K, -1.5 K, -2 K, ...)`` beyond (the extra poles faster than the
    dominant one, and distinct, as ``place`` requires for a single input)."""

    def __post_init__(self) -> None:
        if self.poles is not None and not all(math.isfinite(p) and p < 0 for p in self.poles):
            raise ConfigError(f"place.poles must be finite and negative (stable), got {self.poles}")


@dataclass(frozen=True)
class LQRSettings:
    """Linear-quadratic regulator (python-control ``dlqr`` or ``lqr``) with reference feed-forward."""

    Q: tuple[float, ...] | None = None
    """Diagonal state weights, one per state. ``None``: 10 on the states the output measures and 1
    on the others (see :func:`controllers.lqr.weights`)."""
    R: tuple[float, ...] | None = None
    """Diagonal input weights, one per input. ``None``: 0.1 each."""
    discrete: bool = True
    """Design with ``dlqr`` on the plant's own discrete update rule (what is simulated); ``False``
    designs with ``lqr`` on the continuous-time linearisation."""

    def __post_init__(self) -> None:
        _check_positive(self.Q, "lqr.Q", strict=False)
        _check_positive(self.R, "lqr.R", strict=True)


@dataclass(frozen=True)
class MPCSettings:
    """Model-predictive control with CasADi: input bounds as constraints, Riccati terminal cost."""

    horizon: int = 40
    """Prediction horizon in samples."""
    Q: tuple[float, ...] | None = None
    """Diagonal state weights, one per state. ``None``: as LQR's default."""
    R: tuple[float, ...] | None = None
    """Diagonal input weights, one per input. ``None``: 0.1 each (as LQR)."""
    terminal: str = "riccati"
    """Terminal cost: ``"riccati"`` (the discrete LQR cost-to-go of the linearisation at the
    reference) or ``"none"``."""
    solver: str = "auto"
    """``"auto"``: a QP (daqp) for linear plants and SQP for nonlinear ones; or one of ``qrqp``,
    ``daqp``, ``osqp`` (QPs, linear plants only), ``sqp``, ``ipopt``."""

    def __post_init__(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ConfigError(f"mpc.horizon must be an integer >= 1 (samples), got {self.horizon!r}")
        _check_positive(self.Q, "mpc.Q", strict=False)
        _check_positive(self.R, "mpc.R", strict=True)
        if self.terminal not in ("riccati", "none"):
            raise ConfigError(f"mpc.terminal must be 'riccati' or 'none', got {self.terminal!r}")
        solvers = ("auto", "qrqp", "daqp", "osqp", "sqp", "ipopt")
        if self.solver not in solvers:
            raise ConfigError(f"mpc.solver must be one of {', '.join(solvers)}, got {self.solver!r}")


TD3_TRAINERS = ("population", "sb3")
"""The trainers whose policies the model store holds (``sb3`` is the reference)."""


@dataclass(frozen=True)
class TD3Settings:
    """The trained TD3 agent (model-free), loaded from the model store."""

    preset: str | None = None
    """Preset whose policy is evaluated (``--preset`` sets it); ``None``: the plant's default."""
    seed: int = 0
    """Training seed of the stored policy."""
    trainer: str = "auto"
    """Which trainer made the stored policy: ``sb3`` (the reference), ``population``, or ``auto``:
    the one the store's ``defaults.json`` names for the preset, else SB3's where the store holds one
    for this preset and seed, else the population one (:meth:`ModelStore.preferred_trainer`)."""
    store: str | None = None
    """Model store directory; ``None``: the store shipped with the project (``models/``)."""

    def __post_init__(self) -> None:
        if self.trainer != "auto" and self.trainer not in TD3_TRAINERS:
            valid = ", ".join(("auto", *TD3_TRAINERS))
            raise ConfigError(f"td3.trainer must be one of {valid}, got {self.trainer!r}")
