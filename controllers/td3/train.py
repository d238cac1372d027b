"""Train the paper's TD3 agent with stable-baselines3 (the reference trainer).

Seeded training on the CPU with a fixed thread count is bit-reproducible: the seed drives SB3's
``set_random_seed`` (Python, numpy, torch), the environment's ``np_random`` and the action noise.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from tqdm import tqdm

from controllers.td3.env import EnvSettings, ResponseShapingEnv, RewardWeights
from controllers.td3.presets import Preset, get_preset
from controllers.td3.sb3 import SplitLRPolicy, SplitLRTD3
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.store import config_hash
from plants import Plant


def reward_weights(preset: Preset) -> RewardWeights:
    """The eq. (5) weights of a preset."""
    return RewardWeights(
        K=preset.K, lambda1=preset.lambda1, lambda2=preset.lambda2, w1=preset.w1, w2=preset.w2
    )


def env_settings(preset: Preset) -> EnvSettings:
    """A preset's episode length and initial-state rule (both trainers' environments)."""
    return EnvSettings(episode_steps=preset.episode_steps, random_init=preset.random_init)


def make_env(plant: Plant, preset: Preset) -> ResponseShapingEnv:
    """The training environment of a preset: its reward, episode length and initial states."""
    return ResponseShapingEnv(plant, reward_weights(preset), env_settings(preset))


def build_model(env: ResponseShapingEnv, hyper: TD3Hyperparameters, seed: int) -> SplitLRTD3:
    """An untrained agent with the paper's architecture and hyperparameters."""
    n_u = env.plant.n_u
    noise = NormalActionNoise(np.zeros(n_u), np.full(n_u, hyper.exploration_noise))
    return SplitLRTD3(
        SplitLRPolicy,
        env,
        learning_rate=hyper.critic_lr,  # unused: SplitLRTD3 keeps each optimiser at its own rate
        buffer_size=hyper.buffer_size,
        learning_starts=hyper.learning_starts,
        batch_size=hyper.batch_size,
        tau=hyper.tau,
        gamma=hyper.gamma,
        train_freq=1,
        gradient_steps=hyper.gradient_steps,
        action_noise=noise,
        policy_delay=hyper.policy_delay,
        target_policy_noise=hyper.target_noise,
        target_noise_clip=hyper.target_noise_clip,
        policy_kwargs={
            "net_arch": list(hyper.hidden),
            "actor_lr": hyper.actor_lr,
            "critic_lr": hyper.critic_lr,
        },
        seed=seed,
        device="cpu",
        verbose=0,
    )


class EpisodeLog(BaseCallback):
    """Records the return of every finished episode and drives an optional progress bar."""

    def __init__(self, total_steps: int, progress: bool) -> None:
        super().__init__()
        self.rows: list[dict[str, float]] = []
        self._return = 0.0
        self._bar = tqdm(
            total=total_steps, unit="step", disable=not progress, file=sys.stderr, desc="training"
        )
        self._start = time.perf_counter()

    def _on_step(self) -> bool:
        self._return += float(self.locals["rewards"][0])
        self._bar.update(1)
        if self.locals["dones"][0]:
            self.rows.append(
                {"episode": len(self.rows) + 1, "steps": self.num_timesteps, "return": self._return}
            )
            self._return = 0.0
            recent = [r["return"] for r in self.rows[-10:]]
            rate = self.num_timesteps / (time.perf_counter() - self._start)
            self._bar.set_postfix(
                episodes=len(self.rows), mean_return=f"{np.mean(recent):.4g}", steps_s=f"{rate:.0f}"
            )
        return True

    def _on_training_end(self) -> None:
        self._bar.close()


@dataclass(frozen=True)
class TrainedAgent:
    """The result of one training run."""

    model: SplitLRTD3
    curve: pd.DataFrame
    """One row per finished episode: ``episode, steps, return``."""
    config: dict[str, Any]
    """Everything that determined the run (plant, preset, hyperparameters, steps, seed, threads)."""
    config_hash: str
    seconds: float
    """Wall time of ``learn``."""
    steps: int

    @property
    def steps_per_second(self) -> float:
        """Training throughput (environment steps, each with ``gradient_steps`` updates)."""
        return self.steps / self.seconds


def training_config(plant: Plant, preset: Preset, settings: TrainSettings) -> dict[str, Any]:
    """The JSON-serialisable configuration whose hash identifies a trained agent."""
    # The published metrics describe the paper's result, not this training: they stay out of the hash.
    fields = [f.name for f in dataclasses.fields(preset) if f.name != "published"]
    return {
        "trainer": "sb3",
        "plant": plant.describe(),
        "preset": {name: getattr(preset, name) for name in fields},
        "settings": dataclasses.asdict(settings)
        | {"total_steps": settings.total_steps or preset.total_steps},
    }


def train(plant: Plant, settings: TrainSettings, *, progress: bool = False) -> TrainedAgent:
    """Train one agent for ``settings.preset`` on ``plant``.

    Parameters
    ----------
    plant : Plant
        The plant (the preset's, possibly with changed parameters).
    settings : TrainSettings
    progress : bool
        Show a progress bar (steps, episodes, mean return of the last 10 episodes, steps/s).
    """
    preset = get_preset(settings.preset, plant.name)
    total = settings.total_steps or preset.total_steps
    torch.set_num_threads(settings.threads)
    model = build_model(make_env(plant, preset), settings.hyper, settings.seed)
    log = EpisodeLog(total, progress)
    start = time.perf_counter()
    model.learn(total_timesteps=total, callback=log)
    seconds = time.perf_counter() - start
    config = training_config(plant, preset, settings)
    curve = pd.DataFrame(log.rows, columns=["episode", "steps", "return"])
    return TrainedAgent(model, curve, config, config_hash(config), seconds, total)
