"""Estimating the state and a constant input disturbance from the measured output.

The model is the plant's own discrete update, augmented with a disturbance ``d`` (n_u) that enters
where the harness's load does, added to the saturated input (:mod:`bench.core.harness`), and stays
constant:

    x_{k+1} = x_next(x_k, sat(u_k) + d_k) + w_x,    d_{k+1} = d_k + w_d,    y_k = g(x_k) + v

(Pannocchia and Rawlings' disturbance model with ``Bd = B``, ``Cd = 0``; ``w_x``, ``w_d``, ``v``
white with diagonal variances :class:`NoiseModel`). Two filters estimate ``z = (x, d)``, each in the
current (filtered) form, so that the estimate at sample ``k`` has seen ``y_k``:

- the stationary Kalman filter of the augmented linearisation, its gain from python-control's
  ``dlqe`` (:func:`steady_state_gain`; for plants whose update is affine, where the linearisation
  is the model);
- the extended Kalman filter on the same dynamics, linearised by CasADi at each estimate (any
  plant; on an affine plant its gain converges to the stationary one).

Both are :class:`KalmanFilter`: one CasADi function per sample (prediction with the update
``x_next`` itself, not its linearisation; the innovation ``y - g(x)`` wrapped on angle outputs;
the correction), called with the previous estimate as it came out of the last call.

References
----------
G. Pannocchia and J. B. Rawlings, "Disturbance models for offset-free model-predictive control",
AIChE Journal 49(2), 2003, pp. 426-437.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import control
import numpy as np

from controllers.linear import DESIGN_ERRORS
from plants import ConfigError, Linearisation, Plant, SymbolicModel


@dataclass(frozen=True)
class NoiseModel:
    """Diagonal noise variances of the augmented model, per sample."""

    state: np.ndarray
    """Process noise on the states, shape (n_x,), >= 0."""
    disturbance: np.ndarray
    """Random walk of the disturbance, shape (n_u,), > 0."""
    output: np.ndarray
    """Measurement noise, shape (n_y,), > 0."""

    @property
    def process(self) -> np.ndarray:
        """Process-noise covariance of ``z = (x, d)``, shape (n_x + n_u, n_x + n_u)."""
        return np.diag(np.concatenate([self.state, self.disturbance]))

    @property
    def measurement(self) -> np.ndarray:
        """Measurement-noise covariance, shape (n_y, n_y)."""
        return np.diag(self.output)


def augmented(lin: Linearisation) -> tuple[np.ndarray, np.ndarray]:
    """``A_z = [[A, B], [0, I]]`` (n_x + n_u square) and ``C_z = [C, 0]`` (n_y, n_x + n_u) of a
    discrete linearisation: the disturbance enters as the input does and stays constant."""
    n_x, n_u = lin.B.shape
    A_z = np.block([[lin.A, lin.B], [np.zeros((n_u, n_x)), np.eye(n_u)]])
    return A_z, np.hstack([lin.C, np.zeros((lin.C.shape[0], n_u))])


def require_detectable(plant: Plant, lin: Linearisation) -> None:
    """Refuse a plant whose state and input disturbance cannot both be estimated from its output.

    The augmented pair is detectable if and only if ``(A, C)`` is and
    ``rank [[A - I, B], [C, 0]] = n_x + n_u`` (Pannocchia and Rawlings 2003, Lemma 1): a constant
    input disturbance must move the output's steady state, so at most ``n_y`` of them, and no
    transmission zero at ``z = 1``.

    Raises
    ------
    ConfigError
        Saying which condition fails, at which operating point.
    """
    n_x, n_u = lin.B.shape
    steady = np.block([[lin.A - np.eye(n_x), lin.B], [lin.C, np.zeros((lin.C.shape[0], n_u))]])
    rank = int(np.linalg.matrix_rank(steady))
    where = f"at x = {lin.x_op.tolist()}, u = {lin.u_op.tolist()}"
    if rank < n_x + n_u:
        raise ConfigError(
            f"a constant disturbance on the input(s) {', '.join(plant.input_names)} of {plant.name!r} "
            f"cannot be told apart from the state by the output(s) {', '.join(plant.output_names)} "
            f"{where}: rank [[A - I, B], [C, 0]] = {rank}, not {n_x + n_u} (it needs no more inputs "
            "than outputs, and an input that moves the output's steady state)"
        )
    modes = np.linalg.eigvals(lin.A)
    for mode in modes[np.abs(modes) >= 1]:
        probe = np.vstack([lin.A - mode * np.eye(n_x), lin.C])
        if np.linalg.matrix_rank(probe) < n_x:
            raise ConfigError(
                f"the output(s) of {plant.name!r} do not see the mode z = {mode:.6g} {where}, which is "
                "not stable: no estimator of the state converges"
            )


def steady_state_gain(
    A: np.ndarray, C: np.ndarray, noise: NoiseModel, what: str
) -> tuple[np.ndarray, np.ndarray]:
    """The stationary Kalman filter of ``z+ = A z + w``, ``y = C z + v`` (python-control ``dlqe``).

    Returns
    -------
    M : ndarray, shape (n_z, n_y)
        Gain of the filtered form ``z_k|k = z_k|k-1 + M (y_k - C z_k|k-1)``:
        ``M = P C' (C P C' + R)^-1``; ``dlqe``'s predictor gain is ``A M``.
    P : ndarray, shape (n_z, n_z)
        The stationary covariance of the prediction ``z_k|k-1``.

    Raises
    ------
    ConfigError
        If the Riccati equation has no stabilising solution (``what`` names the design).
    """
    Rn = noise.measurement
    try:
        with np.errstate(all="ignore"):
            _, P, _ = control.dlqe(A, np.eye(A.shape[0]), C, noise.process, Rn)
    except DESIGN_ERRORS as exc:
        raise ConfigError(f"{what} failed: check the noise variances ({exc})") from None
    P = np.asarray(P)
    M = np.linalg.solve(C @ P @ C.T + Rn, C @ P).T
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(M))):
        raise ConfigError(f"{what} produced a non-finite gain: check the noise variances")
    return M, P


def _wrapped(e: Any, angles: tuple[bool, ...]) -> Any:
    """``e`` (CasADi column) with the angle entries wrapped to ``[-pi, pi)``, as :func:`plants.wrap_angle`."""
    two_pi = 2 * math.pi
    return ca.vertcat(
        *(e[i] - two_pi * ca.floor((e[i] + math.pi) / two_pi) if a else e[i] for i, a in enumerate(angles))
    )


def _extended(model: SymbolicModel, z: Any, P: Any, z_pred: Any, noise: NoiseModel) -> tuple[Any, Any, Any]:
    """The EKF's predicted covariance, gain and corrected covariance as CasADi expressions of the
    estimate ``z`` (its prediction ``z_pred``) and covariance ``P`` (Joseph form)."""
    n_x, n_z = model.x.numel(), z.numel()
    F = ca.jacobian(z_pred, z)  # [[F_x, F_u], [0, I]]: d enters as the input does
    P_pred = F @ P @ F.T + ca.DM(noise.process)
    output_jacobian = ca.Function("dg_dx", [model.x], [ca.jacobian(model.y, model.x)])
    Hx = output_jacobian(z_pred[:n_x])
    H = ca.horzcat(Hx, ca.DM.zeros(Hx.shape[0], n_z - n_x))
    R = ca.DM(noise.measurement)
    K = ca.solve(H @ P_pred @ H.T + R, H @ P_pred).T
    keep = ca.DM.eye(n_z) - K @ H
    return P_pred, K, keep @ P_pred @ keep.T + K @ R @ K.T


class KalmanFilter:
    """The estimate ``z = (x, d)`` of the augmented model and its covariance, one CasADi call a sample.

    With a fixed ``gain`` (``M`` of :func:`steady_state_gain`) it is the stationary Kalman filter;
    without one, the extended Kalman filter, whose gain comes each sample from the covariance
    propagated through the Jacobians of the plant's CasADi dynamics at the estimate (Joseph form,
    which keeps the covariance symmetric and positive). Either way the prediction is the nonlinear
    update ``x_next(x, u + d)`` itself and the innovation ``y - g(x)`` is wrapped on angle outputs.

    Parameters
    ----------
    plant : Plant
        The model.
    noise : NoiseModel
        The variances of the augmented model.
    P0 : ndarray, shape (n_x + n_u, n_x + n_u)
        The covariance at the start (the stationary prediction covariance at the design point: what
        a steady-state filter assumes).
    gain : ndarray, shape (n_x + n_u, n_y), optional
        A fixed gain; ``None``: the EKF.
    """

    def __init__(
        self, plant: Plant, noise: NoiseModel, P0: np.ndarray, gain: np.ndarray | None = None
    ) -> None:
        self.n_x, self.n_u = plant.n_x, plant.n_u
        self.extended = gain is None
        model = plant.symbolic()
        n_z = self.n_x + self.n_u
        z, P = ca.SX.sym("z", n_z), ca.SX.sym("P", n_z, n_z)
        u, y = ca.SX.sym("u", self.n_u), ca.SX.sym("y", plant.n_y)
        x, d = z[: self.n_x], z[self.n_x :]
        advance = ca.Function("x_next", [model.x, model.u], [model.x_next])
        output = ca.Function("g", [model.x], [model.y])
        z_pred = ca.vertcat(advance(x, u + d), d)
        innovation = _wrapped(y - output(z_pred[: self.n_x]), plant.angle_outputs)
        K: Any
        if gain is None:
            P_pred, K, P_new = _extended(model, z, P, z_pred, noise)
        else:
            P_pred, K, P_new = P, ca.DM(gain), P
        self._predict = ca.Function("kf_predict", [z, P, u], [z_pred, P_pred])
        self._step = ca.Function("kf_step", [z, P, u, y], [z_pred + K @ innovation, P_new])
        self._P0 = ca.DM(np.asarray(P0, dtype=float))
        self._z, self._P = ca.DM.zeros(n_z), self._P0

    @property
    def state(self) -> np.ndarray:
        """The estimated state ``x_hat``, shape (n_x,)."""
        return np.array(self._z.nonzeros()[: self.n_x])

    @property
    def disturbance(self) -> np.ndarray:
        """The estimated input disturbance ``d_hat``, shape (n_u,)."""
        return np.array(self._z.nonzeros()[self.n_x :])

    @property
    def covariance(self) -> np.ndarray:
        """The covariance of the estimate, shape (n_x + n_u, n_x + n_u) (fixed for the stationary
        filter: its start value)."""
        return np.array(self._P)

    def start(self, x: np.ndarray) -> None:
        """Start at the state ``x`` (n_x,), with no disturbance and the covariance ``P0``."""
        self._z = ca.DM([*np.asarray(x, dtype=float).tolist(), *([0.0] * self.n_u)])
        self._P = self._P0

    def update(self, u: np.ndarray, y: np.ndarray | None) -> None:
        """Advance by one sample with the applied input ``u`` (n_u,), then correct with the measured
        output ``y`` (n_y,) of the new sample (``None``: predict only)."""
        if y is None:
            self._z, self._P = self._predict(self._z, self._P, u.tolist())
        else:
            self._z, self._P = self._step(self._z, self._P, u.tolist(), y.tolist())
