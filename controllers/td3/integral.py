"""The TD3 agent's observation with integral action: the paper's, followed by the error's integral.

An agent of :attr:`~controllers.td3.agent.AgentConfig.observation` ``"integral"`` observes, after the
paper's ``[phi(x), phi(x_tg), m, m_tg, K]`` (:class:`~controllers.td3.observation.ErrorObserver`),
the integral ``z`` (n_y) of the error it sees, in output units times seconds, as the integral action
state augmentation of Weber, Schenke and Wallscheid (2022) does for actor-critic controllers: the
paper's ``m = e' + K e`` carries no information about a constant load, so no training teaches the
agent to take one up; ``z`` does. The integrator is updated as ``lqi``'s (:mod:`controllers.lqi`),
by forward Euler on the sample, from the error the command was computed from::

    z_0 = 0 at every episode's start,    z_{k+1} = z_k + dt e_k   (held while the command is on a bound)

so the observation of sample ``k`` holds ``z_k`` and the action taken on it decides, with ``e_k``,
whether ``z`` integrates. The environment, the population trainer and the benchmark's controller
build this one observation (:class:`BatchIntegralObserver`; for one agent
:class:`~controllers.td3.observation.ErrorObserver` with it as its ``batch``).

**Anti-windup: clamping**, the simplest form of conditional integration (Åström and Hägglund,
sec. 3.5): ``z`` holds on every step where the agent's command is saturated, whichever way
integrating would move it. ``pid`` and ``lqi`` hold only where integrating drives the command further
out (:func:`controllers.antiwindup.holds`), because they know that direction from their gains
(``ki``, ``-K_z``). A learned policy's dependence on ``z`` is learned, not designed, and any fixed
guess of its sign fails somewhere: the steady-state input's sensitivity to the reference (``du_ss /
dr``) has the open loop's sign, the wrong one at an open-loop unstable reference (the pendulum
upright, ``theta = 0``: the start of its paper task, and a reference a scenario may draw), where that
rule would let ``z`` wind up while the command sits on its bound. Holding on
either bound needs no sign; what it costs is that ``z`` does not unwind while the command sits on a
bound, which a command on its bound cannot act on anyway.

- *Saturated*: the agent's command is bounded by construction (its actor ends in ``tanh``, its
  exploration noise is clipped to the action box, :func:`~controllers.td3.observation.scale_action`
  maps ``[-1, 1]`` onto the bounds), so it never lies beyond a bound, where ``lqi``'s
  ``u - plant.saturate(u)`` would see it; it saturates *on* the bound. The agent tests its own
  normalised action, as ``lqi`` tests its own command rather than reading back what the harness
  applied: it is saturated where it lies within :data:`AT_BOUND` of ``+-1``. The harness (the only
  place saturation is applied) passes a controller the measured state and the reference, not the
  applied input, and the environment has no more: the clip happens inside the trainer.

References
----------
D. Weber, M. Schenke and O. Wallscheid, "Steady-state error compensation in reference tracking and
disturbance rejection problems for reinforcement learning-based control", arXiv:2201.13331, 2022.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from common import validate
from controllers.settings import TD3_OBSERVATIONS
from controllers.td3.increment import BatchIncrementObserver
from controllers.td3.observation import BatchAugmentedObserver, BatchErrorObserver
from plants import Plant

AT_BOUND = 1e-6
"""A normalised action within this of ``+1`` (``-1``) sits on its upper (lower) bound. The clip of
the exploration noise gives exactly ``+-1``; the actor's float32 ``tanh`` approaches 1 through
``1 - 6e-8`` before it reaches it, and within ``1e-6`` of it (pre-activation above 7.2) its slope is
below ``2e-6``: a command the network cannot move further, while the pre-activation, and with it
an integrating ``z``, would wind up."""


def on_bound(action: np.ndarray) -> np.ndarray:
    """Where a normalised action (..., n_u) sits on either bound (within :data:`AT_BOUND` of ``+-1``):
    clamping needs no side."""
    return np.abs(np.asarray(action, dtype=float)) >= 1.0 - AT_BOUND


class BatchIntegralObserver(BatchAugmentedObserver):
    """:class:`~controllers.td3.observation.BatchErrorObserver`'s observation followed by ``z`` (B, n_y).

    The batch axis leads, as there; row ``b`` is the observation of agent ``b`` alone (an
    :class:`~controllers.td3.observation.ErrorObserver` with this ``batch``). Call
    :meth:`integrate` with the actions taken on the latest observation before observing the next
    state.

    Parameters
    ----------
    plant, K
        As :class:`~controllers.td3.observation.BatchErrorObserver`.
    """

    def __init__(self, plant: Plant, K: Sequence[float] | np.ndarray) -> None:
        super().__init__(plant, K, plant.n_y)

    @property
    def z(self) -> np.ndarray:
        """The error integrals of the latest observation, (B, n_y), in output units times seconds:
        the observation's last part."""
        return self.extra

    @z.setter
    def z(self, value: np.ndarray) -> None:
        self.extra = value

    def integrate(self, action: np.ndarray) -> None:
        """Integrate the latest observation's error over one sample, for the normalised actions
        (B, n_u) taken on it; rows with an input on its bound hold (clamping, module docstring)."""
        hold = np.any(on_bound(action), axis=-1)
        self.z = self.z + np.where(hold[:, None], 0.0, self.plant.dt * self.e)


def observer_class(observation: str) -> type[BatchErrorObserver]:
    """The batch observer of an agent's :attr:`~controllers.td3.agent.AgentConfig.observation`.

    Raises
    ------
    ConfigError
        For a name not in :data:`controllers.settings.TD3_OBSERVATIONS`.
    """
    chosen = validate.choice(observation, "observation", TD3_OBSERVATIONS)
    classes = {"integral": BatchIntegralObserver, "increment": BatchIncrementObserver}
    return classes.get(chosen, BatchErrorObserver)


def observation_of(agent: Mapping[str, Any]) -> str:
    """The observation of a stored configuration (:meth:`~controllers.td3.agent.AgentConfig.to_dict`,
    the ``agent`` of ``metadata.json``): ``paper`` where it names none."""
    return str(agent.get("observation", "paper"))
