"""The paper's reward, eq. (5): its weights (:class:`RewardWeights`), one agent's reward
(:func:`reward`) and a batch's (:class:`StackedRewardWeights`, :func:`batch_reward`), written once
(``_eq5``) so that the SB3 environment (:mod:`controllers.td3.env`) and the population trainer
(:mod:`controllers.td3.population`) pay identical rewards.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from common import validate
from plants import ConfigError


def check_weight(name: str, value: Any, *, positive: bool) -> float:
    """``value`` as a finite float >= 0 (> 0 if ``positive``); a :class:`ConfigError` naming the
    weight otherwise."""
    return validate.number(value, f"reward weight {name}", low=0, low_open=positive)


@dataclass(frozen=True)
class RewardWeights:
    """Parameters of eq. (5), ``r = -(w1 |m| + lambda1 |e|^2 + lambda2 |e'|^2 + w2 |u|^2)``, m = e' + K e."""

    K: float = 1.0
    """Desired error-decay rate of ``e' + K e = 0`` in 1/s; finite and > 0."""
    lambda1: float = 0.0
    """Weight of the squared tracking error ``|e|^2``; finite and >= 0."""
    lambda2: float = 0.0
    """Weight of the squared error rate ``|e'|^2``; finite and >= 0."""
    w1: float = 1.0
    """Weight of the error-dynamics residual ``|m|`` (eq. 4's performance index); finite and >= 0."""
    w2: float = 0.001
    """Weight of the control effort ``|u|^2`` (applied input, plant units); finite and >= 0."""

    def __post_init__(self) -> None:
        for name in ("K", "lambda1", "lambda2", "w1", "w2"):
            object.__setattr__(self, name, check_weight(name, getattr(self, name), positive=name == "K"))


def reward(weights: RewardWeights, e: np.ndarray, e_dot: np.ndarray, m: np.ndarray, u: np.ndarray) -> float:
    """Eq. (5): ``-(w1 |m| + lambda1 |e|^2 + lambda2 |e'|^2 + w2 |u|^2)`` with L2 norms.

    Parameters
    ----------
    weights : RewardWeights
    e, e_dot, m : ndarray, shape (n_y,)
        Tracking error, its rate (1/s) and ``e' + K e``.
    u : ndarray, shape (n_u,)
        Applied input in plant units.

    Returns
    -------
    float
        The reward (<= 0).
    """
    w = weights
    return float(_eq5(w.w1, w.lambda1, w.lambda2, w.w2, e, e_dot, m, u))


@dataclass(frozen=True)
class StackedRewardWeights:
    """The :class:`RewardWeights` of a batch of B agents, one array of shape (B,) per parameter."""

    K: np.ndarray
    """Desired error-decay rates (1/s)."""
    lambda1: np.ndarray
    """Weights of ``|e|^2``."""
    lambda2: np.ndarray
    """Weights of ``|e'|^2``."""
    w1: np.ndarray
    """Weights of ``|m|``."""
    w2: np.ndarray
    """Weights of ``|u|^2``."""

    @classmethod
    def stack(cls, weights: Sequence[RewardWeights]) -> StackedRewardWeights:
        """Stack validated weights, one per agent, in order."""
        if not weights or not all(isinstance(w, RewardWeights) for w in weights):
            raise ConfigError("need a non-empty sequence of RewardWeights to stack")
        names = ("K", "lambda1", "lambda2", "w1", "w2")
        return cls(**{n: np.array([getattr(w, n) for w in weights]) for n in names})


def batch_reward(
    weights: StackedRewardWeights, e: np.ndarray, e_dot: np.ndarray, m: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Eq. (5) for a batch of agents, each with its own weights: the batched form of :func:`reward`.

    Parameters
    ----------
    weights : StackedRewardWeights
        Weights of B agents, arrays of shape (B,).
    e, e_dot, m : ndarray, shape (B, n_y)
    u : ndarray, shape (B, n_u)
        Applied inputs in plant units.

    Returns
    -------
    ndarray, shape (B,)
        The rewards (<= 0); row ``b`` equals ``reward`` of agent ``b``'s weights on row ``b``.
    """
    w = weights
    return np.asarray(_eq5(w.w1, w.lambda1, w.lambda2, w.w2, e, e_dot, m, u))


def _eq5(w1: Any, lambda1: Any, lambda2: Any, w2: Any, e: Any, e_dot: Any, m: Any, u: Any) -> Any:
    # The one definition of eq. (5); weights broadcast against the leading (batch) axes of the vectors.
    def sq(v: Any) -> Any:
        v = np.asarray(v, dtype=float)
        return np.sum(v * v, axis=-1)

    return -(w1 * np.sqrt(sq(m)) + lambda1 * sq(e) + lambda2 * sq(e_dot) + w2 * sq(u))
