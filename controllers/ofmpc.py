"""Offset-free MPC: the MPC of :mod:`controllers.mpc` on a model with a constant input disturbance.

A load that the plain MPC's model lacks (the harness's ``[load]``: added to the saturated input) or
a plant that differs from its model leaves that MPC with a steady-state offset: it plans toward the
steady state of the nominal model, which is not the plant's. Offset-free MPC (Pannocchia and
Rawlings 2003; Muske and Badgwell 2002) adds the missing piece as a disturbance state ``d``, estimates
it, and moves the target to where the disturbed model settles on the reference. Each sample:

1. **Estimate** ``(x_hat, d_hat)`` from the measured output ``y = g(x_meas)`` only, with the model
   augmented by ``d`` where the load enters, ``x_{k+1} = x_next(x_k, sat(u_k) + d)`` (``Bd = B``,
   :mod:`controllers.estimation`): the steady-state Kalman filter of python-control's ``dlqe`` on an
   affine plant, an EKF on the same CasADi dynamics otherwise (the pendulum).
2. **Target** ``(x_s, u_s)`` with ``x_next(x_s, u_s + d_hat) = x_s`` and ``g(x_s) = r``. Because
   ``d`` enters exactly as the input does, this is the undisturbed steady state with the input moved
   by the estimate, ``x_s = x_ss(r)``, ``u_s = u_ss(r) - d_hat`` (:func:`target`): on a linear plant
   the solution of ``[[A - I, B], [C, 0]] (x_s, u_s) = (-B d_hat, r)``, on the pendulum
   ``u_s = -(m g l / 2) sin(theta_r) - d_hat`` (``-d_hat`` hanging, at ``theta_r = pi``), for any
   plant the one root that :func:`plants.equilibrium` finds once per reference.
3. **Plan** with the MPC's cost on deviations from that target,
   ``sum (x_k - x_s)' Q (x_k - x_s) + (u_k - u_s)' R (u_k - u_s) + (x_N - x_s)' P (x_N - x_s)``,
   predicting with ``d_hat`` held constant, under the same input bounds; apply the first input.

At a steady state of the closed loop the disturbance estimate stands still, so the innovation that
drives it is zero (its gain on the disturbance is invertible, with as many disturbances as
outputs): ``g(x) = g(x_hat)``; and the MPC rests at its target, ``g(x_hat) = g(x_s) = r``, however
wrong the model or large the load, as long as the target input lies within the bounds: no offset.

Why this formulation:

- *An input disturbance* (``Bd = B``) because that is what the loads of the scenarios are, so the
  augmented model is exact under a load and the estimate converges to the true load; it also absorbs
  a model error as an equivalent input (what the ``mismatch`` scenario needs), and with as many
  inputs as outputs it is detectable wherever the plant has no zero at ``z = 1``.
- *The deviation from the target input* ``u_k - u_s`` in the cost, not a penalty on the input move
  ``u_k - u_{k-1}``: with ``d_hat = 0`` the problem is exactly the plain MPC's (the same ``Q``,
  ``R``, terminal cost ``P`` and bounds), so the two differ only by the disturbance model, and
  without a disturbance they give the same trajectory (``tests/test_mpc_offset_free.py``). A move
  penalty would change the law with or without a load and add ``u_{k-1}`` to the state.
- *Its own controller* ``ofmpc`` rather than ``mpc.offset_free=true``: every one of its settings is
  in use (no estimator weights that a flag switches off), its search space has no inactive
  dimensions, a table row says which MPC it is, and ``mpc``'s settings, baselines and the identity
  of its tune studies stay as they were.

What it measures, against the plain MPC: the plain MPC reads the full state the harness gives
(with its measurement noise); the offset-free one reads the full state once, at the first sample
(as its estimator's start, ``d_hat = 0``), and then only the output ``g`` of what it is given. It
therefore knows no more than the plain MPC, never more; what it gains comes from its model of the
disturbance and the filter. To predict, the estimator saturates its own command with
:func:`plants.saturate` (the actuator it models; the command it returns is not clipped).

References
----------
G. Pannocchia and J. B. Rawlings, "Disturbance models for offset-free model-predictive control",
AIChE Journal 49(2), 2003, pp. 426-437. K. R. Muske and T. A. Badgwell, "Disturbance modeling for
offset-free linear model predictive control", Journal of Process Control 12(5), 2002, pp. 617-632.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from controllers.base import STATUS_OK, DecayTarget, Feedforward
from controllers.estimation import (
    KalmanFilter,
    NoiseModel,
    augmented,
    require_detectable,
    steady_state_gain,
)
from controllers.linear import design_point
from controllers.mpc import MPC, build, is_affine
from controllers.mpc import search_space as mpc_search_space
from controllers.search import LogUniform, SearchSpace
from controllers.settings import NOISE_D, NOISE_X, NOISE_Y, OffsetFreeMPCSettings
from plants import ConfigError, Plant

STATE_NOISE = (1e-9, 1e-2)
"""Band of each searched state process-noise variance ``noise_x<i>`` (log-uniform), relative to the
fixed ``noise_y``: from a model trusted far beyond the sensor to one trusted 100 times less."""
DISTURBANCE_NOISE = (1e-6, 1e-1)
"""Band of each searched disturbance variance ``noise_d<j>`` (log-uniform): from a disturbance
estimate that takes seconds to follow a load to one that follows it within a few samples and passes
the sensor noise on."""


def target(ff: Feedforward, r: np.ndarray, d_hat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The steady state ``(x_s (n_x,), u_s (n_u,))`` at which the model with the input disturbance
    ``d_hat`` (n_u,) puts its output on ``r`` (n_y,): ``x_next(x_s, u_s + d_hat) = x_s``,
    ``g(x_s) = r``, i.e. ``x_s = x_ss(r)`` and ``u_s = u_ss(r) - d_hat``."""
    x_ss, u_ss = ff.steady_state(r)
    return x_ss, u_ss - d_hat


class OffsetFreeMPC:
    """Estimator, target and the plain MPC's problem with the estimate as a parameter.

    Attributes
    ----------
    mpc : MPC
        The MPC whose prediction model takes the disturbance (:func:`controllers.mpc.build`); its
        :attr:`~controllers.mpc.MPC.plan` is the latest plan.
    estimator : KalmanFilter
        The estimate of the state and disturbance (``state``, ``disturbance``).
    """

    name = "ofmpc"

    def __init__(self, plant: Plant, mpc: MPC, estimator: KalmanFilter, design: dict[str, Any]) -> None:
        self.plant, self.mpc, self.estimator = plant, mpc, estimator
        self.design = {**mpc.design, **design}
        self.status = STATUS_OK
        self._ff = Feedforward(plant)
        self._u: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate, the warm start and the previous plan."""
        self.mpc.reset()
        self._u, self.status = None, STATUS_OK

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input, shape (n_u,), for the measured state ``x`` (n_x,) (only its output is read
        after the first sample) and reference ``r`` (n_y,) at ``t`` (s)."""
        x = np.asarray(x, dtype=float)
        if x.shape != (self.plant.n_x,):
            raise ValueError(f"x must have shape ({self.plant.n_x},), got {x.shape}")
        why = ""
        if self._u is None:
            self.estimator.start(x)
        else:
            y = self.plant.output(x)
            finite = bool(np.all(np.isfinite(y)))
            if not finite:
                why = "measurement not finite; planned from the predicted estimate"
            # The actuator the estimator models: the harness applies the same saturation.
            self.estimator.update(self.plant.saturate(self._u), y if finite else None)
        d_hat = self.estimator.disturbance
        x_s, u_s = target(self._ff, r, d_hat)
        u = self.mpc.command(self.estimator.state, x_s, u_s, d_hat)
        self.status = self.mpc.status if not why else f"fallback: {why} ({self.mpc.status})"
        self._u = u
        return u


def noise_model(plant: Plant, settings: OffsetFreeMPCSettings) -> NoiseModel:
    """The estimator's variances: the settings', or the defaults :data:`NOISE_X`, :data:`NOISE_D`,
    :data:`NOISE_Y` per state, input and output.

    Raises
    ------
    ConfigError
        If a vector has the wrong number of entries.
    """
    sizes = {"noise_x": plant.n_x, "noise_d": plant.n_u, "noise_y": plant.n_y}
    defaults = {"noise_x": NOISE_X, "noise_d": NOISE_D, "noise_y": NOISE_Y}
    values = {}
    for field, n in sizes.items():
        given = getattr(settings, field)
        values[field] = np.full(n, defaults[field]) if given is None else np.asarray(given, dtype=float)
        if values[field].shape != (n,):
            raise ConfigError(
                f"ofmpc.{field} needs {n} entr{'y' if n == 1 else 'ies'} for {plant.name!r}, "
                f"got {values[field].size}"
            )
    return NoiseModel(values["noise_x"], values["noise_d"], values["noise_y"])


def make(plant: Plant, settings: OffsetFreeMPCSettings, spec: DecayTarget) -> OffsetFreeMPC:
    """Offset-free MPC for ``plant``: the MPC of ``settings`` with the input disturbance in its model,
    and the estimator ``settings.estimator``.

    The stationary filter is designed on the augmented linearisation at the default reference's
    steady state (where the MPC's terminal cost is designed too); the EKF starts from its covariance.

    Raises
    ------
    ConfigError
        As :func:`controllers.mpc.make`; for variances of the wrong size, a stationary Kalman filter
        asked for on a nonlinear plant, or a disturbance the output cannot tell from the state
        (:func:`~controllers.estimation.require_detectable`).
    """
    noise = noise_model(plant, settings)
    affine = is_affine(plant.symbolic())
    estimator = settings.estimator if settings.estimator != "auto" else ("kalman" if affine else "ekf")
    if estimator == "kalman" and not affine:
        raise ConfigError(
            f"ofmpc.estimator=kalman is the stationary filter of a linear model, but {plant.name!r} has "
            "nonlinear dynamics; use ekf (or auto)"
        )
    lin = design_point(plant, discrete=True)
    require_detectable(plant, lin)
    A_z, C_z = augmented(lin)
    gain, P = steady_state_gain(A_z, C_z, noise, f"the stationary Kalman filter (dlqe) of {plant.name!r}")
    mpc = build(plant, settings, disturbance=True)
    filt = KalmanFilter(plant, noise, P, gain if estimator == "kalman" else None)
    poles = np.linalg.eigvals(A_z - A_z @ gain @ C_z)
    design = {
        "disturbance_model": "constant input disturbance, added to the saturated input (Bd = B)",
        "estimator": "stationary Kalman filter (dlqe)" if estimator == "kalman" else "extended Kalman filter",
        "measured": "the output (the full state at the first sample only)",
        "noise_x": noise.state.tolist(),
        "noise_d": noise.disturbance.tolist(),
        "noise_y": noise.output.tolist(),
        # The EKF's gain starts at the stationary one (its covariance starts at P).
        "stationary_gain": gain.tolist(),
        "stationary_poles": [
            float(p.real) if abs(p.imag) < 1e-12 else f"{p.real:.6g}{p.imag:+.6g}j" for p in poles
        ],
    }
    return OffsetFreeMPC(plant, mpc, filt, design)


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """The MPC's space (:func:`controllers.mpc.search_space`: ``Q``, ``R``, horizon, terminal cost)
    and the estimator's variances ``noise_x<i>`` (:data:`STATE_NOISE`) and ``noise_d<j>``
    (:data:`DISTURBANCE_NOISE`), log-uniform. ``noise_y`` is not searched: only the ratios of the
    variances set the filter. The defaults are its default point where they lie in the bands."""
    base = mpc_search_space(plant, spec)
    parameters: dict[str, Any] = dict(base.parameters)
    parameters |= {f"noise_x{i + 1}": LogUniform(*STATE_NOISE) for i in range(plant.n_x)}
    parameters |= {f"noise_d{j + 1}": LogUniform(*DISTURBANCE_NOISE) for j in range(plant.n_u)}

    def compose(values: Mapping[str, Any]) -> dict[str, Any]:
        return dict(base.compose({name: values[name] for name in base.parameters})) | {
            "noise_x": tuple(float(values[f"noise_x{i + 1}"]) for i in range(plant.n_x)),
            "noise_d": tuple(float(values[f"noise_d{j + 1}"]) for j in range(plant.n_u)),
        }

    default = None
    if base.default is not None:
        default = dict(base.default)
        default |= {f"noise_x{i + 1}": NOISE_X for i in range(plant.n_x)}
        default |= {f"noise_d{j + 1}": NOISE_D for j in range(plant.n_u)}
        if not all(parameters[name].contains(value) for name, value in default.items()):
            default = None
    return SearchSpace(parameters, compose, default)
