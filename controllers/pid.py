"""PID: the baseline every control engineer tries first, with gains from the linearisation and K.

The law, on the error ``e = r - y`` (wrapped to the shortest angle on an angle output) and the
output ``y`` of the measured state the harness passes::

    u = kp e + I - D,    I' = ki e (+ anti-windup),    tf D' + D = kd y'

- **Derivative on the measurement**, not on the error: a reference step then gives no derivative
  kick (an impulse in ``u``), and the closed loop's poles are those of the textbook PID.
- **First-order derivative filter** ``1 / (tf s + 1)`` with ``tf = 0.1 / K`` unless given: its pole
  lies a decade above the designed closed-loop rate ``K`` (about 6° of phase at ``K``), so it barely
  moves the designed loop, while the derivative's gain to measurement noise is bounded at
  ``kd / tf``. It is discretised by backward Euler, ``D_k = (tf D_{k-1} + kd (y_k - y_{k-1})) /
  (tf + dt)``, whose pole ``tf / (tf + dt)`` is stable for every ratio ``tf / dt`` (the filter is
  often faster than a sample: ``tf = 0.025`` s at ``K = 4``, ``dt = 0.05`` s). The first step, with
  no previous measurement, has ``D = 0``.
- **Integrator** by forward Euler on the sample time, ``I_{k+1} = I_k + dt ki e_k``, starting at 0
  (no bias): from rest at the zero-input equilibrium the discrete loop is exactly the designed one.
- **Anti-windup by conditional integration** (default): the integrator holds its value on a step
  where the command lies beyond a bound and integrating would push it further out; otherwise it
  integrates. It was chosen over back-calculation, ``I' = ki e + (sat(u) - u) / tt``, on measured
  figures: with Åström & Hägglund's rule of thumb for the tracking time (``tt = sqrt(Ti Td)``, ``Ti``
  for a PI; 0.5 s for the first-order PI, 1 s for the second-order PID here) back-calculation
  releases the integrator too slowly. In the windup tests at K = 4 the overshoot is 14.4 % without
  anti-windup, 5.2 % with back-calculation and 0.5 % with conditional integration (``first_order``
  from -1 to 0.6), and 44.2, 25.5 and 17.7 % (``second_order`` from rest to 0.8); over 20 episodes
  with sensor noise the median overshoot was 24.3 % against 6.7 %, so the switch at the bound that
  noise could toggle did not cost anything measurable. Back-calculation stays available
  (``pid.antiwindup=back-calculation``, ``pid.tt=0.1`` brings it to 0.0 and 16.3 % in the two tests;
  ``tt`` is floored at one sample, since the forward-Euler tracking update overshoots for
  ``dt / tt > 1``), and ``none`` is there for comparison: it winds up.

The controller predicts the actuator with ``plant.saturate`` (the one saturation function) only to
update its integrator; it returns the *unsaturated* command, which the harness saturates.

Default gains (:func:`derive_gains`) come from the continuous-time linearisation at the steady state
of the reference, as a transfer function (python-control ``ss2tf``), and the specification's K:

- ``imc`` (direct synthesis / IMC with lambda = 1/K, pole-zero cancellation), for a stable
  first-order linearisation ``b / (s + a)``: a PI with ``kp = K / b``, ``ki = K a / b``, so that the
  loop gain is ``K / s`` and the error of a reference step from equilibrium obeys exactly ``e' + K e
  = 0``. From an initial state the cancelled plant pole is excited (the cancellation holds in the
  transfer function, not in the state): at the paper's test condition (``x0 = 1`` to 0) the default
  PID at K = 1 rises in 0.5 s and overshoots 13.4 %, where the target decay rises in 2.25 s without
  overshoot. For a stable, damped (zeta >=
  0.3) second-order one without zeros ``beta / (s^2 + a1 s + a0)``: ``kd = K / beta``, ``kp = K a1 /
  beta``, ``ki = K a0 / beta``, whose characteristic polynomial is ``(s + K)(s^2 + a1 s + a0)``. With
  the derivative on the measurement the plant's own (damped) poles remain in the reference response
  (``y / r = K (a1 s + a0) / ((s + K)(s^2 + a1 s + a0))``) and in the response to an initial state,
  which is why the rule asks for damping. The price is visible on ``second_order`` (``1 / (s^2 + s +
  1)``): its pole pair ``-0.5 ± 0.87j`` sets a 2 % settling time of about 8 s whatever K (overshoot
  31-42 % from its initial state [1, 0] for K = 1 to 6), where ``pid.rule=place`` settles in 2.5 s
  at K = 4, with gains that grow as K^2 and K^3 (kp = 233, ki = 648 at K = 6, where the sampled loop
  limit-cycles on the bound).
- ``place`` otherwise (the pendulum hanging linearises to ``3 / (s^2 + 15)``, undamped; an unstable
  plant): the PID loop's three closed-loop poles at ``(-K, -1.5 K, -2 K)`` (a PI's two at ``(-K,
  -1.5 K)``, the pole-placement controller's rule, :func:`controllers.place.default_poles`), by
  matching ``s (s^2 + a1 s + a0) + beta (kd s^2 + kp s + ki)`` to ``(s + K)(s + 1.5 K)(s + 2 K)``.

Higher orders and zeros have no rule here: give ``kp``, ``ki`` and ``kd``. With all three given the
model is not read at all.

References
----------
K. J. Åström and T. Hägglund, *Advanced PID Control*, ISA, 2006, ch. 3 (the derivative filter,
set-point weighting and windup); D. E. Rivera, M. Morari and S. Skogestad, "Internal model control. 4.
PID controller design", *Ind. Eng. Chem. Process Des. Dev.* 25 (1986) 252-265.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

from controllers.antiwindup import holds
from controllers.base import STATUS_OK, DecayTarget
from controllers.linear import design_point
from controllers.place import FASTEST_POLE, SLOWEST, default_poles
from controllers.search import Categorical, LogUniform, SearchSpace
from controllers.settings import PID_ANTIWINDUP, PIDSettings
from plants import ConfigError, Plant

MIN_DAMPING = 0.3
"""Least damping ratio of a second-order linearisation that ``imc`` cancels: a cancelled pole pair
stays in the response to a reference step (derivative on the measurement) and to load disturbances,
so a lightly damped one would ring there."""
FILTER_RATIO = 0.1
"""The derivative filter's time constant in units of the designed closed-loop time constant ``1 / K``."""
_NEGLIGIBLE = 1e-12
"""Relative size below which a transfer-function coefficient is round-off (``ss2tf``'s zeros)."""


@dataclass(frozen=True)
class Gains:
    """PID gains and the rule that produced them."""

    kp: float
    """Proportional gain."""
    ki: float
    """Integral gain, 1/s."""
    kd: float
    """Derivative gain, s."""
    rule: str
    """``imc``, ``place`` or ``given`` (all three gains from the settings)."""
    poles: tuple[float, ...] | None = None
    """The closed-loop poles ``place`` put the loop on (1/s); ``None`` for the others."""


def _require_siso(plant: Plant) -> None:
    if plant.n_u != 1 or plant.n_y != 1:
        raise ConfigError(
            f"pid is single-input single-output; {plant.name!r} has {plant.n_u} inputs and "
            f"{plant.n_y} outputs: use place, lqr or mpc"
        )


def transfer_function(plant: Plant) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of the continuous linearisation at the reference, ``den`` monic.

    Coefficients in descending powers of ``s``; leading round-off zeros of ``num`` are dropped.

    Raises
    ------
    ConfigError
        If the plant is not single-input single-output, or has no steady state at its reference
        or is not controllable there (:func:`controllers.linear.design_point`).
    """
    _require_siso(plant)
    lin = design_point(plant, discrete=False)
    tf = control.ss2tf(lin.A, lin.B, lin.C, lin.D)
    num = np.atleast_1d(np.asarray(tf.num[0][0], dtype=float))
    den = np.atleast_1d(np.asarray(tf.den[0][0], dtype=float))
    num, den = num / den[0], den / den[0]
    scale = max(np.abs(num).max(), np.abs(den).max())
    num = np.where(np.abs(num) > _NEGLIGIBLE * scale, num, 0.0)
    den = np.where(np.abs(den) > _NEGLIGIBLE * scale, den, 0.0)
    nonzero = np.flatnonzero(num)
    return (num[nonzero[0] :] if nonzero.size else np.zeros(1)), den


def _poly(c: np.ndarray) -> str:
    """``[1, 0, 15]`` -> ``"s^2 + 15"`` (coefficients in descending powers of ``s``)."""
    terms = []
    for power, v in zip(range(len(c) - 1, -1, -1), c, strict=True):
        if v == 0:
            continue
        s = "" if power == 0 else "s" if power == 1 else f"s^{power}"
        coefficient = f"{v:.6g}" if (v != 1 or not s) else ""
        terms.append(f"{coefficient} {s}".strip())
    return " + ".join(terms).replace("+ -", "- ") or "0"


def _describe(num: np.ndarray, den: np.ndarray) -> str:
    """The transfer function as text, e.g. ``"3 / (s^2 + 15)"``."""
    top = _poly(num)
    return f"{top if len(num) == 1 else f'({top})'} / ({_poly(den)})"


def _imc_applies(den: np.ndarray) -> str:
    """Why ``imc`` cannot cancel the poles of ``den`` (empty when it can)."""
    if len(den) == 2:
        return "" if den[1] > 0 else f"the pole {-den[1]:.6g} is not stable"
    a1, a0 = den[1], den[2]
    if a1 <= 0 or a0 <= 0:
        return "its poles are not stable"
    zeta = a1 / (2 * math.sqrt(a0))
    return "" if zeta >= MIN_DAMPING else f"its damping ratio {zeta:.3g} is below {MIN_DAMPING}"


def derive_gains(num: np.ndarray, den: np.ndarray, K: float, rule: str = "auto") -> Gains:
    """PID gains for the linearisation ``num / den`` and the specification's rate ``K`` (1/s).

    Parameters
    ----------
    num, den : ndarray
        Transfer function in descending powers of ``s``, ``den`` monic (:func:`transfer_function`).
    K : float
        Designed error-decay rate, 1/s.
    rule : str
        ``imc``, ``place`` or ``auto`` (``imc`` where it applies, else ``place``); see the module.

    Raises
    ------
    ConfigError
        For a linearisation with zeros or of order other than 1 and 2, or ``imc`` on poles it may
        not cancel; the message says what to give instead.
    """
    order = len(den) - 1
    if len(num) != 1 or order not in (1, 2):
        raise ConfigError(
            f"pid derives its gains for first- and second-order linearisations without zeros; this "
            f"plant's is {_describe(num, den)}: give pid.kp, pid.ki and pid.kd"
        )
    why_not = _imc_applies(den)
    if rule == "imc" and why_not:
        raise ConfigError(
            f"pid.rule=imc cancels the plant's poles, but for {_describe(num, den)} {why_not}: "
            "use pid.rule=place (or auto)"
        )
    gain = float(num[0])
    if rule == "imc" or (rule == "auto" and not why_not):
        if order == 1:
            return Gains(K / gain, float(K * den[1] / gain), 0.0, "imc")
        return Gains(float(K * den[1] / gain), float(K * den[2] / gain), K / gain, "imc")
    poles = default_poles(order + 1, K)
    target = np.real(np.poly(poles))  # monic, degree order + 1
    if order == 1:  # s (s + a) + b (kp s + ki)
        return Gains(float((target[1] - den[1]) / gain), float(target[2] / gain), 0.0, "place", poles)
    # s (s^2 + a1 s + a0) + beta (kd s^2 + kp s + ki)
    kd, kp, ki = (target[1] - den[1]) / gain, (target[2] - den[2]) / gain, target[3] / gain
    return Gains(float(kp), float(ki), float(kd), "place", poles)


def tracking_time(gains: Gains, K: float) -> float | None:
    """Back-calculation's tracking time constant (s): ``sqrt(Ti Td)``, ``Ti`` for a PI.

    ``sqrt(Ti Td) = sqrt(kd / ki)`` is defined also where ``kp <= 0`` (the pendulum's ``place``
    gains for small K). Without integral action there is nothing to track (``None``); a pure
    integral controller has no time constant in its gains and gets the designed one, ``1 / K``.
    """
    kp, ki, kd = gains.kp, gains.ki, gains.kd
    if ki == 0:
        return None
    if kd != 0 and kd / ki > 0:
        return math.sqrt(kd / ki)
    if kp / ki > 0:
        return float(kp / ki)
    return 1.0 / K


class PID:
    """The discrete PID of the module docstring, for a single-input single-output plant."""

    def __init__(
        self,
        plant: Plant,
        gains: Gains,
        tf: float,
        tt: float | None,
        antiwindup: str,
        design: Mapping[str, Any],
    ) -> None:
        self.name = "pid"
        self.status = STATUS_OK
        self.design = dict(design)
        self.plant = plant
        self.gains = gains
        dt = plant.dt
        self._dt = dt
        self._filter, self._dgain = tf / (tf + dt), gains.kd / (tf + dt)
        self._antiwindup = antiwindup if gains.ki != 0 else "none"
        self._track = 0.0 if tt is None else dt / tt
        self.reset()

    def reset(self) -> None:
        """Clear the integrator, the derivative filter and the previous measurement."""
        self._integral = 0.0
        self._derivative = 0.0
        self._y_prev: np.ndarray | None = None

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded (unsaturated) input, shape (1,), for the measured state ``x`` (n_x,)."""
        plant, g = self.plant, self.gains
        y = plant.output(x)
        e = float(plant.error(r, y)[0])
        if self._y_prev is not None:  # the first step has no previous measurement: D stays 0
            dy = float(plant.error(y, self._y_prev)[0])  # y_k - y_{k-1}, wrapped on an angle
            self._derivative = self._filter * self._derivative + self._dgain * dy
        self._y_prev = y
        u = np.array([g.kp * e + self._integral - self._derivative])
        self._integral += self._integral_step(e, u)
        return u

    def _integral_step(self, e: float, u: np.ndarray) -> float:
        """The forward-Euler increment of the integrator for this step, with anti-windup."""
        increment = self._dt * self.gains.ki * e
        if self._antiwindup == "none":
            return increment
        excess = u - self.plant.saturate(u)  # > 0 above the upper bound
        if self._antiwindup == "back-calculation":
            return increment - self._track * float(excess[0])
        return 0.0 if holds(excess, np.array([increment])) else increment  # never deeper into saturation


def make(plant: Plant, settings: PIDSettings, spec: DecayTarget) -> PID:
    """Build the PID for ``plant``: the gains left ``None`` from ``settings.rule`` and ``spec.K``.

    Raises
    ------
    ConfigError
        For a plant that is not single-input single-output, or whose gains cannot be derived
        (see :func:`derive_gains`) while some are not given.
    """
    given = {k: getattr(settings, k) for k in ("kp", "ki", "kd") if getattr(settings, k) is not None}
    if len(given) == 3:
        _require_siso(plant)
        gains = Gains(given["kp"], given["ki"], given["kd"], "given")
        tf_model: dict[str, Any] | None = None
    else:
        num, den = transfer_function(plant)
        try:
            rule_gains = derive_gains(num, den, spec.K, settings.rule)
        except ConfigError as exc:
            raise ConfigError(f"{plant.name!r}: {exc}") from None
        derived = {"kp": rule_gains.kp, "ki": rule_gains.ki, "kd": rule_gains.kd} | given
        gains = Gains(derived["kp"], derived["ki"], derived["kd"], rule_gains.rule, rule_gains.poles)
        tf_model = {"num": num.tolist(), "den": den.tolist(), "text": _describe(num, den)}
    tf = FILTER_RATIO / spec.K if settings.tf is None else settings.tf
    tt = None
    if settings.antiwindup == "back-calculation":
        rule_tt = tracking_time(gains, spec.K) if settings.tt is None else settings.tt
        tt = None if rule_tt is None else max(rule_tt, plant.dt)
    design = {
        "rule": gains.rule,
        "given": sorted(given),
        "kp": gains.kp,
        "ki": gains.ki,
        "kd": gains.kd,
        "tf": tf,
        "antiwindup": settings.antiwindup,
        "tt": tt,
        "poles": None if gains.poles is None else list(gains.poles),
        "plant_tf": tf_model,
    }
    return PID(plant, gains, tf, tt, settings.antiwindup, design)


def gain_scale(plant: Plant) -> float:
    """The gain that spends half the input range on the initial error: ``(u_high - u_low) / 2``
    over ``|r - y(x0)|`` (input units per output unit; 1 per unit where the plant starts on its
    reference). It scales the searched gains without reading the plant's model."""
    _require_siso(plant)
    span = (plant.u_high[0] - plant.u_low[0]) / 2
    error = abs(float(plant.error(np.asarray(plant.y_ref), plant.output(np.asarray(plant.x0)))[0]))
    return span / error if error > 0 else span


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """``kp``, ``ki``, ``kd`` and the derivative filter ``tf`` (log-uniform) and the anti-windup
    scheme; the gains are all given, so the tuning rule is not used (nor is the model read).

    With the gain scale ``g`` (:func:`gain_scale`) and the closed-loop rates ``w`` that the sampling
    time allows (:data:`controllers.place.SLOWEST` to :data:`~controllers.place.FASTEST_POLE` over
    ``dt``, as for pole placement), a loop of rate ``w`` has ``kp`` of order ``g``, ``ki`` of order
    ``g w`` and ``kd`` of order ``g / w``; the bands reach two decades beyond ``g`` for ``kp`` and one
    decade beyond the rates for ``ki`` and ``kd``, whose bottom decade is *off* (0: a PD, a PI or a
    P). ``tf`` spans :data:`FILTER_RATIO` over the rates, which holds the default ``0.1 / K`` for
    every K in the band. The default point is the default design at ``spec``'s K where it lies
    inside the bands.

    Raises
    ------
    ConfigError
        If the plant is not single-input single-output.
    """
    g = gain_scale(plant)
    slow, fast = SLOWEST / plant.dt, FASTEST_POLE / plant.dt
    ki_low, kd_low = g * slow / 10, g / (10 * fast)
    parameters: dict[str, Any] = {
        "kp": LogUniform(g / 100, 100 * g),
        "ki": LogUniform(ki_low, 10 * g * fast, off_below=10 * ki_low),
        "kd": LogUniform(kd_low, 10 * g / slow, off_below=10 * kd_low),
        "tf": LogUniform(FILTER_RATIO / fast, FILTER_RATIO / slow),
        "antiwindup": Categorical(PID_ANTIWINDUP),
    }

    def compose(values: Mapping[str, Any]) -> dict[str, Any]:
        return {name: values[name] for name in ("kp", "ki", "kd", "tf", "antiwindup")}

    return SearchSpace(parameters, compose, _default_point(plant, spec, parameters))


def _default_point(plant: Plant, spec: DecayTarget, parameters: Mapping[str, Any]) -> dict[str, Any] | None:
    """The point of the default design (:func:`make` with default settings), or ``None`` where it
    has none: no rule derives its gains, or a value lies outside the bands."""
    try:
        design = make(plant, PIDSettings(), spec).design
    except ConfigError:
        return None
    point: dict[str, Any] = {"antiwindup": design["antiwindup"]}
    for name in ("kp", "ki", "kd", "tf"):
        point[name] = parameters[name].drawn(float(design[name]))
    return None if any(v is None for v in point.values()) else point
