"""The TD3 agent with an incremental action: it moves its command, it does not set it.

An agent of :attr:`~controllers.td3.agent.AgentConfig.observation` ``"increment"`` observes, after
the paper's ``[phi(x), phi(x_tg), m, m_tg, K]`` (:class:`~controllers.td3.observation.ErrorObserver`),
its own previous command ``u_{k-1}`` (normalised to ``[-1, 1]``, n_u), and its action ``a_k`` in
``[-1, 1]`` is the change of that command over one sample::

    u_{-1} = 0 at every episode's start,    u_k = clip(u_{k-1} + STEP a_k, -1, 1)

(``u`` normalised; :func:`~controllers.td3.observation.scale_action` maps it onto the bounds). This
is the velocity form of a PI controller, and the delta-input formulation of MPC that Weber, Schenke
and Wallscheid's integral action state augmentation (2022) takes its idea from: the integrator sits
at the plant's input. A loop that settles holds its command, so the policy's output is zero there;
where the policy's zero lies at ``e = 0`` for every command, the loop settles without offset under
any constant load, since the load changes only the command it holds. With the error's integral
observed instead (``"integral"``), the policy must learn the integral gain itself; trained under
``load-random`` it learnt one too small to recover within the evaluation horizon (the closed loop's
slow pole near 0.15/s on ``first_order``: docs/results/robustness.md).

Anti-windup is built in: the command is clipped to the bounds, so it stops where the plant's input
saturates and moves back at once when the policy asks for it.

References
----------
D. Weber, M. Schenke and O. Wallscheid, "Steady-state error compensation in reference tracking and
disturbance rejection problems for reinforcement learning-based control", arXiv:2201.13331, 2022.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers.td3.observation import BatchAugmentedObserver
from plants import Plant

STEP = 0.2
"""The largest change of the normalised command per sample (``a = +-1``): a tenth of the input's
range, so a command crosses its range in 10 samples. Part of what ``"increment"`` means: an agent
trained with another step is another design, under another name."""


class BatchIncrementObserver(BatchAugmentedObserver):
    """:class:`~controllers.td3.observation.BatchErrorObserver`'s observation followed by the previous
    normalised command ``u`` (B, n_u), whose change the action is (:meth:`command`).
    """

    def __init__(self, plant: Plant, K: Sequence[float] | np.ndarray) -> None:
        super().__init__(plant, K, plant.n_u)

    @property
    def u(self) -> np.ndarray:
        """The command of the latest :meth:`command` (zero after :meth:`reset`), normalised, (B, n_u):
        the observation's last part."""
        return self.extra

    @u.setter
    def u(self, value: np.ndarray) -> None:
        self.extra = value

    def command(self, action: np.ndarray) -> np.ndarray:
        """The normalised commands (B, n_u): the previous ones moved by ``STEP`` times the actions
        (B, n_u), clipped to ``[-1, 1]``; they are observed from the next sample on."""
        step = np.asarray(action, dtype=float).reshape(self.u.shape)
        self.u = np.clip(self.u + STEP * step, -1.0, 1.0)
        return self.u.copy()
