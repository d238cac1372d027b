"""Train the paper's TD3 agent with stable-baselines3 (the reference trainer).

Seeded training on the CPU with a fixed thread count is bit-reproducible: the seed drives SB3's
``set_random_seed`` (Python, numpy, torch), the environment's ``np_random`` and the action noise.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise
from tqdm import tqdm

from controllers.td3.agent import AgentConfig, from_preset
from controllers.td3.env import ResponseShapingEnv
from controllers.td3.presets import get_preset
from controllers.td3.sb3 import SplitLRPolicy, SplitLRTD3
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from plants import ConfigError, Plant
from scenarios.loads import recorded_columns


def make_env(config: AgentConfig, plant: Plant | None = None) -> ResponseShapingEnv:
    """The training environment of a configuration: its reward, episode rule and start, on ``plant``
    (built from the configuration if omitted), and its training scenario's episodes if it has one."""
    system = config.build_plant() if plant is None else plant
    draws = config.training_draws(system)
    return ResponseShapingEnv(
        system, config.reward, config.episode, draws=draws, observation=config.observation
    )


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


TRUTH_PREFIX = "truth."
"""Columns ``truth.<parameter>`` of the training curve of an agent trained under a scenario: the
parameters of each episode's drawn truth."""


def curve_columns(config: AgentConfig) -> list[str]:
    """The columns of the training curve: ``episode, steps, return``; for an agent trained under a
    scenario also ``truth.<parameter>`` per parameter of the plant and, where the scenario has a
    step, impulse, ramp or sequence load, the load each episode drew, named as in ``episodes.csv``
    (``load_time``, ``load_<input>``: :func:`scenarios.loads.recorded_columns`)."""
    columns = ["episode", "steps", "return"]
    scenario = config.training_scenario()
    if scenario is not None:
        columns += [f"{TRUTH_PREFIX}{name}" for name in config.plant["params"]]
        columns += recorded_columns(scenario.load, config.build_plant().input_names)
    return columns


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
            info = self.locals["infos"][0]
            self.rows.append(
                {"episode": len(self.rows) + 1, "steps": self.num_timesteps, "return": self._return}
                | {f"{TRUTH_PREFIX}{name}": value for name, value in info.get("truth", {}).items()}
                | info.get("load", {})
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
    """One row per finished episode: ``episode, steps, return`` (and the drawn truth's parameters,
    :func:`curve_columns`)."""
    config: AgentConfig
    """Everything that determined the run."""
    config_hash: str
    """``config.hash()``: the agent's identity."""
    seconds: float
    """Wall time of ``learn``."""
    steps: int

    @property
    def steps_per_second(self) -> float:
        """Training throughput (environment steps, each with ``gradient_steps`` updates)."""
        return self.steps / self.seconds


def preset_config(plant: Plant, settings: TrainSettings, trainer: str = "sb3") -> AgentConfig:
    """The configuration of ``settings`` (a preset, seed, length, threads, hyperparameters) on ``plant``."""
    return from_preset(
        plant,
        get_preset(settings.preset, plant.name),
        seed=settings.seed,
        trainer=trainer,
        total_steps=settings.total_steps,
        threads=settings.threads,
        hyper=settings.hyper,
    )


def train(plant: Plant, settings: TrainSettings, *, progress: bool = False) -> TrainedAgent:
    """Train one agent of ``settings.preset`` on ``plant`` (:func:`train_agent` of :func:`preset_config`)."""
    return train_agent(preset_config(plant, settings), progress=progress)


def train_agent(config: AgentConfig, *, progress: bool = False) -> TrainedAgent:
    """Train the agent of ``config`` with stable-baselines3.

    Parameters
    ----------
    config : AgentConfig
        Its ``trainer`` must be ``sb3``.
    progress : bool
        Show a progress bar (steps, episodes, mean return of the last 10 episodes, steps/s).
    """
    if config.trainer != "sb3":
        raise ConfigError(f"train_agent trains with sb3; this configuration is for {config.trainer}")
    torch.set_num_threads(config.threads)
    model = build_model(make_env(config), config.hyper, config.seed)
    log = EpisodeLog(config.total_steps, progress)
    start = time.perf_counter()
    model.learn(total_timesteps=config.total_steps, callback=log)
    seconds = time.perf_counter() - start
    curve = pd.DataFrame(log.rows, columns=curve_columns(config))
    return TrainedAgent(model, curve, config, config.hash(), seconds, config.total_steps)
