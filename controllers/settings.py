"""Typed settings of every controller family (light to import: no solver is loaded here).

Every field is overridable from the command line as ``--set <controller>.<field>=<value>``; tuples are
written comma-separated (``--set lqr.Q=1,0.1``) and ``none`` restores a derived default.
"""

from __future__ import annotations

from dataclasses import dataclass

from common import validate
from common.limits import MAX_HORIZON, MAX_TRAIN_STEPS


def _weights(settings: object, field: str, key: str, *, strict: bool) -> None:
    """Validate (and store as floats) an optional vector of weights ``>= 0`` (``> 0`` if ``strict``)."""
    values = getattr(settings, field)
    if values is not None:
        object.__setattr__(settings, field, validate.numbers(values, key, low=0, low_open=strict))


@dataclass(frozen=True)
class PlaceSettings:
    """Pole placement (python-control ``place``) on the linearisation at the reference."""

    poles: tuple[float, ...] | None = None
    """Closed-loop poles in continuous time (1/s, negative real). ``None``: from the specification's
    ``K`` so that the nominal error obeys ``e' + K e = 0`` where the order allows, i.e. ``-K`` for a
    first-order plant and ``(-K, -1.5 K, -2 K, ...)`` beyond (the extra poles faster than the
    dominant one, and distinct, as ``place`` requires for a single input)."""

    def __post_init__(self) -> None:
        if self.poles is not None:
            poles = validate.numbers(
                self.poles, "place.poles", high=0, high_open=True, unit="1/s; negative: stable"
            )
            object.__setattr__(self, "poles", poles)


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
        _weights(self, "Q", "lqr.Q", strict=False)
        _weights(self, "R", "lqr.R", strict=True)
        object.__setattr__(self, "discrete", validate.boolean(self.discrete, "lqr.discrete"))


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
        horizon = validate.integer(self.horizon, "mpc.horizon", low=1, high=MAX_HORIZON, unit="samples")
        object.__setattr__(self, "horizon", horizon)
        _weights(self, "Q", "mpc.Q", strict=False)
        _weights(self, "R", "mpc.R", strict=True)
        terminal = validate.choice(self.terminal, "mpc.terminal", ("riccati", "none"))
        solver = validate.choice(self.solver, "mpc.solver", ("auto", "qrqp", "daqp", "osqp", "sqp", "ipopt"))
        object.__setattr__(self, "terminal", terminal)
        object.__setattr__(self, "solver", solver)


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
    steps: int | None = None
    """Training steps of the stored policy; ``None``: the preset's full length. An agent trained
    with ``--steps N`` is stored apart from the full-length one (``<trainer>-seed<S>-steps<N>``),
    and this selects it (1 to ``MAX_TRAIN_STEPS``)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.preset is not None:
            set_(self, "preset", validate.text(self.preset, "td3.preset"))
        set_(self, "seed", validate.seed(self.seed, "td3.seed"))
        set_(self, "trainer", validate.choice(self.trainer, "td3.trainer", ("auto", *TD3_TRAINERS)))
        if self.store is not None:
            set_(self, "store", validate.text(self.store, "td3.store"))
        if self.steps is not None:
            set_(self, "steps", validate.integer(self.steps, "td3.steps", low=1, high=MAX_TRAIN_STEPS))
