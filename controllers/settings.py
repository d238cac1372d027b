"""Typed settings of every controller family (light to import: no solver is loaded here).

Every field is overridable from the command line as ``--set <controller>.<field>=<value>``; tuples are
written comma-separated (``--set lqr.Q=1,0.1``) and ``none`` restores a derived default.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from common import validate
from common.errors import ConfigError
from common.limits import MAX_HORIZON, MAX_TRAIN_STEPS


def _weights(settings: object, field: str, key: str, *, strict: bool) -> None:
    """Validate (and store as floats) an optional vector of weights ``>= 0`` (``> 0`` if ``strict``)."""
    values = getattr(settings, field)
    if values is not None:
        object.__setattr__(settings, field, validate.numbers(values, key, low=0, low_open=strict))


@dataclass(frozen=True)
class PlaceSettings:
    """Pole placement (python-control ``place``) on the linearisation at the reference."""

    poles: tuple[complex, ...] | None = None
    """Closed-loop poles in continuous time (1/s), one per state, each with a negative real part: real
    ones (``-2``) and complex conjugate pairs written ``a+bj`` (``-2+3j,-2-3j``: a second-order mode of
    natural frequency ``|s|`` and damping ``-Re(s) / |s|``). Real poles are kept as floats. ``None``:
    from the specification's ``K`` so that the nominal error obeys ``e' + K e = 0`` where the order
    allows, i.e. ``-K`` for a first-order plant and ``(-K, -1.5 K, -2 K, ...)`` beyond (the extra
    poles faster than the dominant one, and distinct, as ``place`` requires for a single input)."""

    def __post_init__(self) -> None:
        if self.poles is not None:
            poles = validate.poles(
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

    _key: ClassVar[str] = "mpc"
    """The controller name that messages put before a field (``mpc.horizon``)."""

    def __post_init__(self) -> None:
        key = self._key
        horizon = validate.integer(self.horizon, f"{key}.horizon", low=1, high=MAX_HORIZON, unit="samples")
        object.__setattr__(self, "horizon", horizon)
        _weights(self, "Q", f"{key}.Q", strict=False)
        _weights(self, "R", f"{key}.R", strict=True)
        terminal = validate.choice(self.terminal, f"{key}.terminal", ("riccati", "none"))
        solvers = ("auto", "qrqp", "daqp", "osqp", "sqp", "ipopt")
        object.__setattr__(self, "terminal", terminal)
        object.__setattr__(self, "solver", validate.choice(self.solver, f"{key}.solver", solvers))


OFMPC_ESTIMATORS = ("auto", "kalman", "ekf")
"""Estimators of :class:`OffsetFreeMPCSettings` (see :mod:`controllers.ofmpc`)."""
NOISE_X = 1e-6
"""Default process-noise variance per state and sample of :class:`OffsetFreeMPCSettings`: the model
is trusted, and what it misses (a load, a parameter error) is left to the disturbance."""
NOISE_D = 1e-4
"""Default random-walk variance per input and sample of the disturbance (std 0.01 per sample). As
large as ``NOISE_Y``: on the shipped plants the estimator's poles then have time constants of 0.17 s
(first_order) to 0.66 s (second_order) at dt = 0.05 s, and it passes less sensor noise to the input
than at 1e-3 (``combined``: the output's spread over the last 2 s of first_order 0.012, not 0.016;
the plain MPC's 0.014). At 1e-5 the linear plants pass less noise still, but on the pendulum the
estimate has not caught up with a load 5 s after it (docs/reference/controllers.md, offset-free MPC)."""
NOISE_Y = 1e-4
"""Default measurement-noise variance per output (std 0.01 output units, half the sensor noise of
the shipped ``sensor-noise`` scenario)."""


@dataclass(frozen=True)
class OffsetFreeMPCSettings(MPCSettings):
    """Offset-free MPC: the MPC's settings, and the estimator of the state and a constant input
    disturbance from the measured output (:mod:`controllers.ofmpc`).

    The noise variances are per sample and only their ratios set the estimator's gain."""

    _key: ClassVar[str] = "ofmpc"

    estimator: str = "auto"
    """``kalman``: the steady-state Kalman filter (python-control ``dlqe``) of the augmented
    linearisation, for plants with affine dynamics only; ``ekf``: an extended Kalman filter on the
    plant's CasADi dynamics; ``auto``: ``kalman`` on an affine plant, else ``ekf``."""
    noise_x: tuple[float, ...] | None = None
    """Process-noise variance per state and sample (state units squared), >= 0. ``None``:
    :data:`NOISE_X` (1e-6) each: the model is trusted, what it misses is left to the disturbance."""
    noise_d: tuple[float, ...] | None = None
    """Variance per input and sample of the disturbance's random walk (input units squared), > 0:
    how fast the disturbance estimate follows a load. ``None``: :data:`NOISE_D` (1e-4) each."""
    noise_y: tuple[float, ...] | None = None
    """Measurement-noise variance per output (output units squared), > 0. ``None``:
    :data:`NOISE_Y` (1e-4) each, a standard deviation of 0.01."""

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(
            self, "estimator", validate.choice(self.estimator, "ofmpc.estimator", OFMPC_ESTIMATORS)
        )
        _weights(self, "noise_x", "ofmpc.noise_x", strict=False)
        _weights(self, "noise_d", "ofmpc.noise_d", strict=True)
        _weights(self, "noise_y", "ofmpc.noise_y", strict=True)


PID_ANTIWINDUP = ("back-calculation", "conditional", "none")
"""Anti-windup schemes of :class:`PIDSettings` (see :mod:`controllers.pid` for why conditional)."""
PID_RULES = ("auto", "imc", "place")
"""Tuning rules of :class:`PIDSettings` (see :func:`controllers.pid.derive_gains`)."""


def _optional(settings: object, field: str, key: str, *, unit: str, strict: bool = False) -> None:
    """Validate (and store as a float) an optional number ``>= 0`` (``> 0`` if ``strict``)."""
    value = getattr(settings, field)
    if value is not None:
        object.__setattr__(settings, field, validate.number(value, key, low=0, low_open=strict, unit=unit))


@dataclass(frozen=True)
class PIDSettings:
    """PID with the derivative on the measurement, a first-order derivative filter and anti-windup.

    ``u = kp e + ki ∫e dt - kd s/(tf s + 1) y`` with ``e = r - y``. A gain left ``None`` comes from
    ``rule`` on the plant's linearisation at the reference and the specification's K
    (:func:`controllers.pid.derive_gains`); given gains replace the rule's one by one.
    """

    kp: float | None = None
    """Proportional gain (input units per output unit), >= 0. ``None``: from ``rule``."""
    ki: float | None = None
    """Integral gain (input units per output unit and second), >= 0; 0 is a PD. ``None``: from ``rule``."""
    kd: float | None = None
    """Derivative gain (input units · s per output unit), >= 0; 0 is a PI. ``None``: from ``rule``."""
    tf: float | None = None
    """Time constant of the derivative's first-order filter in s, >= 0 (0: unfiltered backward
    difference). ``None``: ``0.1 / K``, a decade above the designed closed-loop rate."""
    antiwindup: str = "conditional"
    """What the integrator does while the input saturates: ``conditional`` (the default: it stops
    while integrating would push the command further beyond the bound), ``back-calculation`` (it tracks the
    saturated input with time constant ``tt``) or ``none`` (it integrates regardless: windup)."""
    tt: float | None = None
    """Tracking time constant of ``back-calculation`` in s, > 0 (at least one sample is used).
    ``None``: ``sqrt(Ti Td)`` (Åström & Hägglund), ``Ti`` for a PI. Only with back-calculation."""
    rule: str = "auto"
    """Tuning rule of the gains left ``None``: ``imc`` (direct synthesis, pole-zero cancellation;
    stable, damped first- and second-order linearisations), ``place`` (the closed-loop poles at
    ``(-K, -1.5 K, -2 K)``, a PI's at ``(-K, -1.5 K)``) or ``auto`` (``imc`` where it applies,
    else ``place``)."""

    def __post_init__(self) -> None:
        _optional(self, "kp", "pid.kp", unit="input per output unit")
        _optional(self, "ki", "pid.ki", unit="input per output unit and second")
        _optional(self, "kd", "pid.kd", unit="input · s per output unit")
        _optional(self, "tf", "pid.tf", unit="s")
        _optional(self, "tt", "pid.tt", unit="s", strict=True)
        antiwindup = validate.choice(self.antiwindup, "pid.antiwindup", PID_ANTIWINDUP)
        object.__setattr__(self, "antiwindup", antiwindup)
        object.__setattr__(self, "rule", validate.choice(self.rule, "pid.rule", PID_RULES))
        if self.tt is not None and antiwindup != "back-calculation":
            raise ConfigError(
                f"pid.tt is the tracking time of antiwindup=back-calculation and has no effect with "
                f"antiwindup={antiwindup}: leave pid.tt unset (none) or choose back-calculation"
            )


@dataclass(frozen=True)
class LQISettings:
    """LQR with integral action (python-control ``dlqr`` or ``lqr`` on the plant augmented with the
    integral of the output error), reference feed-forward and anti-windup (:mod:`controllers.lqi`)."""

    Q: tuple[float, ...] | None = None
    """Diagonal weights, one per state and then one per output's integrator (``n_x + n_y``); the
    integrator weights must be > 0 (an unweighted integrator has no stabilising gain). ``None``: the
    LQR default on the states (10 on the measured ones, 1 on the others) and 10 on each integrator
    (see :func:`controllers.lqi.weights`)."""
    R: tuple[float, ...] | None = None
    """Diagonal input weights, one per input. ``None``: 0.1 each (as LQR)."""
    discrete: bool = True
    """Design with ``dlqr`` on the plant's own discrete update augmented with the sampled integrator
    (what is simulated); ``False`` designs with ``lqr`` on the continuous-time augmentation."""
    antiwindup: str = "conditional"
    """What the integrator does while the input saturates: ``conditional`` (it holds while
    integrating would push the predicted command further beyond the bound), ``back-calculation``
    (the integral's share of the command tracks the saturated input with time constant ``tt``) or
    ``none`` (it integrates regardless: windup)."""
    tt: float | None = None
    """Tracking time constant of ``back-calculation`` in s, > 0 (at least one sample is used); needed
    by back-calculation and only by it: no rule of thumb sets it for a state feedback's integrator
    (:mod:`controllers.lqi`)."""

    def __post_init__(self) -> None:
        _weights(self, "Q", "lqi.Q", strict=False)
        _weights(self, "R", "lqi.R", strict=True)
        object.__setattr__(self, "discrete", validate.boolean(self.discrete, "lqi.discrete"))
        antiwindup = validate.choice(self.antiwindup, "lqi.antiwindup", PID_ANTIWINDUP)
        object.__setattr__(self, "antiwindup", antiwindup)
        _optional(self, "tt", "lqi.tt", unit="s", strict=True)
        if self.tt is not None and antiwindup != "back-calculation":
            raise ConfigError(
                f"lqi.tt is the tracking time of antiwindup=back-calculation and has no effect with "
                f"antiwindup={antiwindup}: leave lqi.tt unset (none) or choose back-calculation"
            )
        if self.tt is None and antiwindup == "back-calculation":
            raise ConfigError(
                "lqi.antiwindup=back-calculation needs its tracking time lqi.tt (s, > 0), e.g. "
                "lqi.tt=0.2; or choose antiwindup=conditional (the default) or none"
            )


TD3_TRAINERS = ("population", "sb3")
"""The trainers whose policies the model store holds (``sb3`` is the reference)."""
TD3_OBSERVATIONS = ("paper", "integral", "increment")
"""What a TD3 agent observes: the paper's observation (eq. 3: states, target state, ``m = e' + K e``,
``m_tg``, ``K``), that followed by the error's integral (:mod:`controllers.td3.integral`), or that
followed by its previous command, whose change per sample its action then is
(:mod:`controllers.td3.increment`)."""


@dataclass(frozen=True)
class TD3Settings:
    """The trained TD3 agent (model-free), loaded from the model store.

    Which agent: ``agent`` (a label or a hash) if given; else the agent of ``preset`` (``--preset``
    sets it); else the plant's default preset's agent where its K is the run's; else the stored agent
    of the run's plant and K (:func:`controllers.td3.controller.select`)."""

    agent: str | None = None
    """Label (``table1-1/population-seed0``, or a design name with ``seed`` and ``trainer``) or hash
    (at least 8 hex digits) of the stored agent to evaluate."""
    preset: str | None = None
    """Preset whose policy is evaluated (``--preset`` sets it); ``None``: the plant's default."""
    seed: int = 0
    """Training seed of the stored policy."""
    trainer: str = "auto"
    """Which trainer made the stored policy: ``sb3`` (the reference), ``population``, or ``auto``:
    the one the store's ``defaults.json`` names for the preset, else SB3's where the store holds one
    for this preset and seed, else the population one (:meth:`ModelStore.preferred_trainer`)."""
    store: str | None = None
    """Model store directory, read alone; ``None``: ``$BENCH_MODEL_STORE``, else the user store read
    through to the store shipped with the project (:mod:`controllers.td3.store_roots`)."""
    steps: int | None = None
    """Training steps of the stored policy; ``None``: the design's default (a preset's full
    length). An agent trained with ``--steps N`` is stored apart from the default-length one
    (``<trainer>-seed<S>-steps<N>``), and this selects it (1 to ``MAX_TRAIN_STEPS``)."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        if self.agent is not None:
            set_(self, "agent", validate.text(self.agent, "td3.agent"))
        if self.preset is not None:
            set_(self, "preset", validate.text(self.preset, "td3.preset"))
        set_(self, "seed", validate.seed(self.seed, "td3.seed"))
        set_(self, "trainer", validate.choice(self.trainer, "td3.trainer", ("auto", *TD3_TRAINERS)))
        if self.store is not None:
            set_(self, "store", validate.text(self.store, "td3.store"))
        if self.steps is not None:
            set_(self, "steps", validate.integer(self.steps, "td3.steps", low=1, high=MAX_TRAIN_STEPS))
