"""Conditional integration, the anti-windup rule of every integrating controller here.

An integrator is held on a step where a command lies on the far side of its bound and the step's
increment would move that command further out; on every other step it integrates. ``pid``
(:mod:`controllers.pid`) and ``lqi`` (:mod:`controllers.lqi`) apply this one test; each says what
its command's excess and the increment's share of the command are. The TD3 agent's integral
observation (:mod:`controllers.td3.integral`) cannot know that share (its policy is learned) and
clamps instead: it holds whenever its command is on a bound.

References
----------
K. J. Åström and T. Hägglund, *Advanced PID Control*, ISA, 2006, sec. 3.5 (integrator windup:
conditional integration).
"""

from __future__ import annotations

import numpy as np


def holds(excess: np.ndarray, push: np.ndarray) -> np.ndarray:
    """Whether conditional integration holds the integrators on this step.

    Parameters
    ----------
    excess : ndarray, shape (..., n_u)
        How far each command lies beyond its bound, signed: > 0 above the upper bound, < 0 below the
        lower one, 0 inside (``u - plant.saturate(u)``; or the side of a bound the command sits on,
        for a command that cannot pass it).
    push : ndarray, shape (..., n_u)
        The increment's share of each command: how integrating this step would move it.

    Returns
    -------
    ndarray of bool, shape (...)
        True where some input is saturated and integrating would drive it further out
        (``excess * push > 0``): the integrators hold; False where they integrate.
    """
    return np.any(np.multiply(excess, push) > 0, axis=-1)
