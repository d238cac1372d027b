"""stable-baselines3's TD3, extended so that the actor and the critics have their own learning rates.

SB3 builds both optimisers from one learning-rate schedule and resets every optimiser to that
schedule at each ``train()`` call. The paper trains the actor at 1e-4 and the critics at 1e-3, so
the policy carries both rates and the algorithm keeps each optimiser at its own.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import update_learning_rate
from stable_baselines3.td3.policies import TD3Policy


class SplitLRPolicy(TD3Policy):
    """:class:`~stable_baselines3.td3.policies.TD3Policy` with ``actor_lr`` and ``critic_lr``."""

    def __init__(self, *args: Any, actor_lr: float, critic_lr: float, **kwargs: Any) -> None:
        # Set before the parent constructor, which calls _build.
        self.actor_lr, self.critic_lr = float(actor_lr), float(critic_lr)
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        update_learning_rate(self.actor.optimizer, self.actor_lr)
        update_learning_rate(self.critic.optimizer, self.critic_lr)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(actor_lr=self.actor_lr, critic_lr=self.critic_lr)
        return data


class SplitLRTD3(TD3):
    """TD3 whose actor and critic optimisers keep the policy's two learning rates."""

    policy: SplitLRPolicy

    def _update_learning_rate(self, optimizers: list[th.optim.Optimizer] | th.optim.Optimizer) -> None:
        self.logger.record("train/actor_lr", self.policy.actor_lr)
        self.logger.record("train/critic_lr", self.policy.critic_lr)
        update_learning_rate(self.actor.optimizer, self.policy.actor_lr)
        update_learning_rate(self.critic.optimizer, self.policy.critic_lr)
