"""LQR with integral action (LQI): the state augmented with the integral of the output error.

The law, with ``(x_ss, u_ss)`` the steady state of the reference ``r`` (:class:`~controllers.base.
Feedforward`, as ``lqr``) and ``z`` the integral of the error ``e = r - y`` (wrapped on an angle)::

    u_k = u_ss - K_x (x_k - x_ss) - K_z z_k,    z_{k+1} = z_k + dt e_k   (+ anti-windup)

``[K_x, K_z]`` is the LQR gain of the augmented linearisation at the steady state of the plant's
default reference (:func:`controllers.linear.design_point`, as ``lqr``). With ``z' = r - y`` the
integrator grows while the output lies below the reference, so on a plant of positive steady-state
gain ``K_z`` comes out negative and ``-K_z z`` raises the input. ``z`` starts at 0 each episode:
from the steady state of a reference the loop stays there, the feed-forward ``u_ss`` does the work
it does for ``lqr``, and the integrator takes up what the model does not explain (a load, a model
error): a constant load leaves no offset. The price is overshoot: the error integrated during a
transient is given back after it. At the default weights a reference step from rest overshoots
5.2 % (``first_order``) and 26 % (``second_order``) where ``lqr`` does not, and the paper's test
conditions 0.73, 9.0 and 45 % (pendulum) against ``lqr``'s 0, 0.44 and 41 %.

**Discrete design (default).** ``dlqr`` on the plant's own discrete update (forward Euler for the
linear plants, the pendulum's semi-implicit step: ``design_point(..., discrete=True)``) augmented
with the integrator exactly as it is updated, by forward Euler on the sample::

    [x; z]_{k+1} = [[A_d, 0], [-dt C, I]] [x; z]_k + [[B_d], [-dt D]] u_k

so the eigenvalues of ``A_a - B_a K`` are the poles of the sampled loop that is simulated, and the
design is stable on it by construction. The continuous alternative (``lqi.discrete=false``: ``lqr``
on ``[[A, 0], [-C, 0]]``, ``[[B], [-D]]``, the integrator still updated by forward Euler) is the
designed loop only as ``dt -> 0``: on forward Euler a continuous pole ``s`` samples to ``1 + s dt``
(:data:`controllers.place.FASTEST_POLE`). At the default weights its ``first_order`` state pole,
designed at -30 /s, samples to ``z = -0.50`` (an alternating mode; overshoot 2.4 % against the
discrete design's 0.73 %), and the pendulum's designed pair ``-5.6 ± 1.3j`` becomes two real poles
(-14 and -3.4 /s); with ``Q = (1000, 10)``, ``R = 0.1`` the continuous state pole (-300 /s) samples
to ``z = -14``, unstable (the loop chatters between the bounds), where ``dlqr``'s is ``z = 0.004``.
That is why ``lqr`` defaults to ``dlqr`` too. python-control's own ``lqr``/``dlqr(...,
integral_action=C)`` augments the same way but integrates ``C x`` per sample, without ``dt``: the
augmentation is built here so that the integrator designed is the one applied, in output units
times seconds, and its weight means the same at every ``dt``.

**Anti-windup by conditional integration** (default, as the PID's: :mod:`controllers.pid`). The
controller predicts the actuator with ``plant.saturate`` (the one saturation function) and holds
``z`` on a step where a command lies beyond its bound and integrating would move it further out
(the increment's share of the command, ``-K_z dt e``, has the sign of the excess on a saturated
input); otherwise it integrates. It returns the *unsaturated* command: the harness saturates. In the
PID's windup tests (``first_order`` from -1 to 0.6, ``second_order`` from rest to 0.8, default
weights) it overshoots 0.22 % and 4.6 %, against 19 % and 47 % without anti-windup (``none``); over
20 ``sensor-noise`` episodes the median overshoot is 4.6 % against 13.5 % (``first_order``) and
9.3 % against 50 % (``second_order``).
``back-calculation`` makes the integral's share of the command ``v = -K_z z`` track the saturated
input, ``v_{k+1} = v_k - K_z dt e_k - (dt / tt) (u_k - sat(u_k))``, i.e. ``z_{k+1} = z_k + dt e_k +
(dt / tt) K_z^{-1} (u_k - sat(u_k))`` (``K_z`` is square: the plants have as many inputs as
outputs). Here the state feedback, not the integrator, drives the command beyond its bound, and
back-calculation unwinds the integrator against that excess too, so it drags the rise: in the same
tests ``tt = 0.05`` s (one sample) overshoots 0 % and 0 % but rises in 2.15 and 2.75 s instead of
0.45 and 1.75 s, ``tt = 0.2`` s in 1.4 and 2.65 s, and ``tt = 1`` s rises as fast and overshoots
3.3 and 7.8 %. No rule of thumb fits a state feedback's integrator (the PID's ``sqrt(Ti Td)`` reads
PID gains), so ``lqi.tt`` must be given with it. ``none`` winds up, for comparison.

The pendulum is linearised at its reference, as ``lqr`` is: by default hanging at ``theta = pi``
(its stable equilibrium), from upright (``theta = 0``, at the discontinuity of the wrapped error);
the law lets it down to hanging as ``lqr``'s does (rise 0.8 s, overshoot 45 % against 41 %, within
0.006 % of pi after 10 s). It does not swing up. With the upright reference (``plant.y_ref=0``, then
linearised upright) from hanging at rest, the torque bound (``|u| <= 2``: 6 rad/s^2 against ``15
sin(theta)``) saturates every command of both laws; the integrator holds throughout, so ``lqi``
applies exactly ``lqr``'s inputs and the pendulum swings below the top (a 20 s episode ends at 2.9
rad) as with ``lqr``. From 0.3 rad off upright both catch it.

References
----------
K. J. Åström and R. M. Murray, *Feedback Systems*, 2nd ed., Princeton, 2021, sec. 7.4 (integral
action) and 7.5 (LQR); K. J. Åström and B. Wittenmark, *Computer-Controlled Systems*, 3rd ed., 1997,
ch. 11 (sampled LQ control).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import control
import numpy as np

from controllers.antiwindup import holds
from controllers.base import STATUS_OK, DecayTarget, Feedforward
from controllers.linear import design_point, lqr_design
from controllers.lqr import STATE_WEIGHTS, pole_summary, weight_parameters
from controllers.lqr import weights as lqr_weights
from controllers.search import LogUniform, SearchSpace
from controllers.settings import LQISettings
from plants import ConfigError, Linearisation, Plant

INTEGRATOR_WEIGHT = 10.0
"""Default weight of each output's integrator in ``Q``, the default weight of a measured state. With
``lqr``'s default state weights it puts the integrator's closed-loop pole near -1 /s on the three
shipped plants (-1.00, -1.04, -0.91), so the ``load-step`` scenario's load (30 % of the input bound
from 5 s) is taken up within the 10 s episodes of ``first_order`` and the pendulum: the error at the
end is 4.5e-4 and 1.3e-3 rad, where a weight of 1 (pole -0.3 /s) leaves 1.2e-2 and 3.0e-2 rad. A
heavier weight adds overshoot (a ``first_order`` reference step: 1.9, 5.2, 8.3 % for 1, 10, 30)."""
INTEGRATOR_WEIGHTS = STATE_WEIGHTS
"""Band of each searched integrator weight (log-uniform): ``lqr``'s state band. The integrator holds
an output error times seconds, and the shipped episodes last 10 to 20 s with errors of order one, so
Bryson's rule puts its weight near the states' (0.01 to 1); the band holds those and the default with
the same decades to spare."""


def weights(
    plant: Plant, Q: tuple[float, ...] | None, R: tuple[float, ...] | None
) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal weight matrices ``Q`` (n_x + n_y, n_x + n_y) and ``R`` (n_u, n_u).

    Defaults: ``lqr``'s on the states and inputs (:func:`controllers.lqr.weights`) and
    :data:`INTEGRATOR_WEIGHT` on each integrator.

    Raises
    ------
    ConfigError
        For weights of the wrong size or an integrator weight of 0.
    """
    n = plant.n_x + plant.n_y
    q_state, r_default = lqr_weights(plant, None, None)
    integrators = np.full(plant.n_y, INTEGRATOR_WEIGHT)
    q = np.concatenate([np.diag(q_state), integrators]) if Q is None else np.asarray(Q, dtype=float)
    r = np.diag(r_default) if R is None else np.asarray(R, dtype=float)
    if q.shape != (n,) or r.shape != (plant.n_u,):
        raise ConfigError(
            f"lqi.Q needs {n} diagonal entries ({plant.n_x} states, then {plant.n_y} integrator(s)) and "
            f"lqi.R {plant.n_u} for {plant.name!r}, got {q.size} and {r.size}"
        )
    if np.any(q[plant.n_x :] <= 0):
        raise ConfigError(
            f"lqi.Q's integrator weight(s) (the last {plant.n_y}) must be > 0, got "
            f"{q[plant.n_x :].tolist()}: an unweighted integrator is not stabilised by LQR"
        )
    return np.diag(q), np.diag(r)


def augmented(plant: Plant, lin: Linearisation) -> Linearisation:
    """The linearisation ``lin`` with the integrators of the output error appended to its state.

    Continuous (``lin.dt`` is ``None``): ``z' = r - y``. Discrete: ``z_{k+1} = z_k + dt (r - y_k)``,
    the forward-Euler update the controller applies. In deviations from the operating point the
    reference drops out, so ``A_a = [[A, 0], [-C, 0]]`` or ``[[A, 0], [-dt C, I]]``, ``B_a = [[B],
    [-D]]`` or ``[[B], [-dt D]]``, shapes (n_x + n_y, n_x + n_y) and (n_x + n_y, n_u).

    Raises
    ------
    ConfigError
        If the augmented system is not controllable: the linearisation has a transmission zero at
        ``s = 0`` (``z = 1`` sampled), so no input holds the output's integral.
    """
    n_x, n_y = plant.n_x, plant.n_y
    h, hold = (1.0, np.zeros((n_y, n_y))) if lin.dt is None else (lin.dt, np.eye(n_y))
    A = np.block([[lin.A, np.zeros((n_x, n_y))], [-h * lin.C, hold]])
    B = np.vstack([lin.B, -h * lin.D])
    C = np.hstack([lin.C, np.zeros((n_y, n_y))])
    x_op = np.concatenate([lin.x_op, np.zeros(n_y)])
    aug = Linearisation(A, B, C, lin.D, x_op, lin.u_op, lin.dt)
    with np.errstate(all="ignore"):
        rank = int(np.linalg.matrix_rank(np.asarray(control.ctrb(A, B), dtype=float)))
    if rank < n_x + n_y:
        raise ConfigError(
            f"lqi integrates the output error of {plant.name!r}, but the plant augmented with its "
            f"integrator is not controllable (controllability matrix rank {rank} of {n_x + n_y}): its "
            "linearisation at the reference has a zero at s = 0, so no constant input holds the output "
            "off its steady state; use lqr"
        )
    return aug


class LQI:
    """The discrete law of the module docstring, with gain ``[K_x, K_z]`` (n_u, n_x + n_y)."""

    def __init__(
        self,
        plant: Plant,
        gain: np.ndarray,
        antiwindup: str,
        tt: float | None,
        design: Mapping[str, Any],
    ) -> None:
        self.name = "lqi"
        self.status = STATUS_OK
        self.plant = plant
        self.gain = np.atleast_2d(np.asarray(gain, dtype=float))
        self.design = {**design, "gain": self.gain.tolist()}
        self._kx, self._kz = self.gain[:, : plant.n_x], self.gain[:, plant.n_x :]
        self._antiwindup = antiwindup
        self._dt = plant.dt
        # back-calculation maps an input excess to the integrator: dz = (dt / tt) K_z^-1 excess
        self._track = None if tt is None else (plant.dt / tt) * np.linalg.inv(self._kz)
        self._ff = Feedforward(plant)
        self.reset()

    def reset(self) -> None:
        """Clear the integrators."""
        self._z = np.zeros(self.plant.n_y)

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded (unsaturated) input, shape (n_u,), for the measured state ``x`` (n_x,)."""
        x_ss, u_ss = self._ff.steady_state(r)
        e = self.plant.error(r, self.plant.output(x))
        u = u_ss - self._kx @ self._ff.state_error(x, x_ss) - self._kz @ self._z
        self._z = self._z + self._integral_step(e, u)
        return u

    def _integral_step(self, e: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The forward-Euler increment of the integrators for this step, with anti-windup."""
        increment = self._dt * e
        if self._antiwindup == "none":
            return increment
        excess = u - self.plant.saturate(u)  # > 0 above the upper bound
        if self._track is not None:  # back-calculation
            return increment + self._track @ excess
        return np.zeros_like(increment) if holds(excess, -self._kz @ increment) else increment


def make(plant: Plant, settings: LQISettings, spec: DecayTarget) -> LQI:
    """LQI on the augmented linearisation at the reference (the pendulum: hanging at ``theta = pi``).

    The specification's K is not used: the weights trade error, its integral and effort instead.

    Raises
    ------
    ConfigError
        For weights of the wrong size or a zero integrator weight, a plant that is not controllable
        at the reference or whose output integral is not (:func:`augmented`), or a design that fails
        numerically (:func:`controllers.linear.lqr_design`).
    """
    Q, R = weights(plant, settings.Q, settings.R)
    lin = augmented(plant, design_point(plant, discrete=settings.discrete))
    gain, _, poles = lqr_design(plant, lin, Q, R, "LQI design")
    tt = None if settings.tt is None else max(settings.tt, plant.dt)
    method = (
        "dlqr on the discrete update with the sampled integrator"
        if settings.discrete
        else "lqr on the continuous linearisation with z' = r - y"
    )
    summary = {
        "method": method,
        "Q": np.diag(Q).tolist(),
        "R": np.diag(R).tolist(),
        "antiwindup": settings.antiwindup,
        "tt": tt,
        "closed_loop_poles": pole_summary(poles, plant.dt if settings.discrete else None),
    }
    return LQI(plant, gain, settings.antiwindup, tt, summary)


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """Diagonal ``Q`` of the states (``lqr``'s bands, :func:`controllers.lqr.weight_parameters`) and
    of the integrators (:data:`INTEGRATOR_WEIGHTS`), and ``R``, log-uniform; the default weights are
    its default point. ``spec`` is not used: neither is it by the design."""
    lqr_space = weight_parameters(plant)
    n_q = plant.n_x + plant.n_y
    q = {f"Q{i + 1}": lqr_space[f"Q{i + 1}"] for i in range(plant.n_x)}
    q |= {f"Q{i + 1}": LogUniform(*INTEGRATOR_WEIGHTS) for i in range(plant.n_x, n_q)}
    parameters = q | {name: dist for name, dist in lqr_space.items() if name.startswith("R")}

    def compose(values: Mapping[str, Any]) -> dict[str, tuple[float, ...]]:
        return {
            "Q": tuple(float(values[f"Q{i + 1}"]) for i in range(n_q)),
            "R": tuple(float(values[f"R{j + 1}"]) for j in range(plant.n_u)),
        }

    Q, R = weights(plant, None, None)
    default = {f"Q{i + 1}": float(v) for i, v in enumerate(np.diag(Q))}
    default |= {f"R{j + 1}": float(v) for j, v in enumerate(np.diag(R))}
    inside = all(parameters[name].contains(value) for name, value in default.items())
    return SearchSpace(parameters, compose, default if inside else None)
