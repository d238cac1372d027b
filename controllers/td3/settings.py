"""Typed training settings of the TD3 agent, with the paper's hyperparameters as defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from plants import ConfigError


@dataclass(frozen=True)
class TD3Hyperparameters:
    """TD3 as the paper trains it (Section IV; the rest as in Fujimoto et al.'s implementation)."""

    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of both critics."""
    hidden: tuple[int, ...] = (16, 32, 16)
    """Hidden layer widths (ReLU) of the actor and of each critic."""
    batch_size: int = 128
    """Minibatch size of each gradient step."""
    buffer_size: int = 100_000
    """Replay buffer capacity in transitions."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.001
    """Soft (Polyak) target update rate."""
    exploration_noise: float = 0.1
    """Standard deviation of the Gaussian exploration noise, in normalised action units."""
    policy_delay: int = 2
    """Critic updates per actor (and target) update."""
    target_noise: float = 0.2
    """Standard deviation of the target policy smoothing noise."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise."""
    learning_starts: int = 1000
    """Environment steps with random actions before learning starts (one linear-plant episode; the
    paper does not state it)."""
    gradient_steps: int = 1
    """Gradient steps per environment step."""

    def __post_init__(self) -> None:
        positive = {
            "actor_lr": self.actor_lr,
            "critic_lr": self.critic_lr,
            "batch_size": self.batch_size,
            "buffer_size": self.buffer_size,
            "tau": self.tau,
            "policy_delay": self.policy_delay,
            "gradient_steps": self.gradient_steps,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"td3 {name} must be a finite number > 0, got {value!r}")
        if not (0 < self.gamma <= 1 and self.tau <= 1):
            raise ConfigError(f"td3 gamma and tau must lie in (0, 1], got {self.gamma}, {self.tau}")
        if not self.hidden or any(w < 1 for w in self.hidden):
            raise ConfigError(f"td3 hidden must list positive layer widths, got {self.hidden}")
        if min(self.exploration_noise, self.target_noise, self.target_noise_clip, self.learning_starts) < 0:
            raise ConfigError("td3 noise levels and learning_starts must be >= 0")


@dataclass(frozen=True)
class TrainSettings:
    """One training run of one agent."""

    preset: str
    """Preset name (reward weights, K, training conditions), e.g. ``table1-1``."""
    seed: int = 0
    """Seed of the network initialisation, exploration, replay sampling and initial states."""
    total_steps: int | None = None
    """Environment steps to train; ``None``: the preset's ``episodes * episode_steps``."""
    threads: int = 1
    """``torch.set_num_threads`` during training: fixed, since the count changes TD3's bits."""
    hyper: TD3Hyperparameters = field(default_factory=TD3Hyperparameters)
    """Algorithm hyperparameters."""

    def __post_init__(self) -> None:
        if self.total_steps is not None and self.total_steps < 1:
            raise ConfigError(f"--steps must be an integer >= 1, got {self.total_steps}")
        if self.threads < 1:
            raise ConfigError(f"threads must be an integer >= 1, got {self.threads}")
