"""Typed training settings of the TD3 agent, with the paper's hyperparameters as defaults."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import validate
from common.errors import ConfigError
from common.limits import (
    MAX_BATCH,
    MAX_BUFFER,
    MAX_GRADIENT_STEPS,
    MAX_LAYERS,
    MAX_THREADS,
    MAX_TRAIN_STEPS,
    MAX_WIDTH,
)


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
        set_ = object.__setattr__
        for name in ("actor_lr", "critic_lr"):
            set_(self, name, validate.number(getattr(self, name), name, low=0, low_open=True))
        set_(self, "gamma", validate.number(self.gamma, "gamma", low=0, high=1, low_open=True))
        set_(self, "tau", validate.number(self.tau, "tau", low=0, high=1, low_open=True))
        for name in ("exploration_noise", "target_noise", "target_noise_clip"):
            set_(self, name, validate.number(getattr(self, name), name, low=0))
        integers = {
            "batch_size": (1, MAX_BATCH),
            "buffer_size": (1, MAX_BUFFER),
            "policy_delay": (1, MAX_TRAIN_STEPS),
            "learning_starts": (0, MAX_TRAIN_STEPS),
            "gradient_steps": (1, MAX_GRADIENT_STEPS),
        }
        for name, (low, high) in integers.items():
            set_(self, name, validate.integer(getattr(self, name), name, low=low, high=high))
        hidden = validate.integer_list(self.hidden, "hidden", low=1, high=MAX_WIDTH, distinct=False)
        if len(hidden) > MAX_LAYERS:
            raise ConfigError(f"hidden takes at most {MAX_LAYERS} layer widths, got {len(hidden)}")
        set_(self, "hidden", hidden)


def require_learning(
    total_steps: int, hyper: TD3Hyperparameters, key: str = "--steps", *, settable: bool = True
) -> None:
    """Refuse a training too short to learn anything.

    SB3 (and the population trainer, step for step) makes its first gradient step only after
    ``learning_starts`` environment steps, so a shorter training would store the untrained random
    initialisation as a policy. ``settable``: whether the command takes ``--set learning_starts=N``
    (``bench train`` does; a sweep trains with the default hyperparameters).

    Raises
    ------
    ConfigError
        If ``total_steps <= hyper.learning_starts``; the message gives the minimum and how to lower
        ``learning_starts``.
    """
    starts = hyper.learning_starts
    if total_steps <= starts:
        lower = (
            f", or lower learning_starts with --set learning_starts=N (N < {total_steps})"
            if settable
            else " (this command trains with the default hyperparameters; bench train takes "
            "--set learning_starts=N)"
        )
        raise ConfigError(
            f"a training of {total_steps} steps learns nothing: its first {starts} (learning_starts) are "
            f"random actions without a gradient step, so the stored agent would be untrained; give {key} "
            f"{starts + 1} or more{lower}"
        )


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
        set_ = object.__setattr__
        set_(self, "preset", validate.text(self.preset, "preset"))
        set_(self, "seed", validate.seed(self.seed, "seed"))
        if self.total_steps is not None:
            steps = validate.integer(self.total_steps, "--steps", low=1, high=MAX_TRAIN_STEPS)
            require_learning(steps, self.hyper)
            set_(self, "total_steps", steps)
        set_(self, "threads", validate.integer(self.threads, "threads", low=1, high=MAX_THREADS))
        if not isinstance(self.hyper, TD3Hyperparameters):
            raise ConfigError(f"hyper must be TD3Hyperparameters, got {type(self.hyper).__name__}")
