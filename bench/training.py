"""``bench train``: train one TD3 agent for a preset and put it in the model store with provenance."""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bench import provenance
from bench.config import apply_plant_overrides, parse_plant_override, parse_value, split_assignment
from controllers.td3.presets import get_preset
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.store import ModelKey, ModelStore
from plants import ConfigError, Plant, make_plant

if TYPE_CHECKING:
    from controllers.td3.train import TrainedAgent


@dataclass(frozen=True)
class TrainRequest:
    """A resolved ``bench train`` invocation."""

    plant: Plant
    settings: TrainSettings
    store: ModelStore


def resolve_training(
    plant: str,
    preset: str,
    *,
    seed: int = 0,
    steps: int | None = None,
    threads: int = 1,
    store: Path | None = None,
    overrides: Sequence[str] = (),
) -> TrainRequest:
    """Validate a training request: ``--set`` takes ``plant.<field or parameter>`` and any
    :class:`~controllers.td3.settings.TD3Hyperparameters` field (``actor_lr=3e-4``)."""
    base = make_plant(plant)
    get_preset(preset, plant)
    plant_changes: dict[str, object] = {}
    hyper = TD3Hyperparameters()
    hints = typing.get_type_hints(TD3Hyperparameters)
    for assignment in overrides:
        key, value = split_assignment(assignment)
        head, _, tail = key.partition(".")
        if head == "plant" and tail:
            plant_changes[tail] = parse_plant_override(tail, value, key)
        elif key in hints:
            hyper = dataclasses.replace(hyper, **{key: parse_value(value, hints[key], key)})
        else:
            valid = ", ".join(["plant.<field or parameter>", *hints])
            raise ConfigError(f"unknown training setting {key!r}; valid: {valid}")
    resolved = apply_plant_overrides(base, plant_changes)
    settings = TrainSettings(preset=preset, seed=seed, total_steps=steps, threads=threads, hyper=hyper)
    return TrainRequest(resolved, settings, ModelStore(store) if store else ModelStore())


def store_agent(
    store: ModelStore, key: ModelKey, agent: TrainedAgent, *, threads: int, command: str
) -> tuple[Path, dict[str, object]]:
    """Store a trained agent with its metadata (configuration hash, seed, threads, versions, training
    time and throughput) and training curve; returns where and the metadata."""
    metadata: dict[str, object] = {
        "config_hash": agent.config_hash,
        "config": agent.config,
        "threads": threads,
        "steps": agent.steps,
        "episodes": len(agent.curve),
        "training_seconds": agent.seconds,
        "steps_per_second": agent.steps_per_second,
        "final_return_mean10": float(agent.curve["return"].tail(10).mean()) if len(agent.curve) else None,
        "provenance": provenance.collect(seed=key.seed, threads=threads, command=command),
    }
    group = getattr(agent, "group", None)
    if group:
        # The population trainer's random streams are seeded by its whole group, so the group is part
        # of what made the agent; it is kept beside the hash, which depends on the agent's settings only.
        metadata["group"] = [list(member) for member in group]
    return store.save(key, agent.model, metadata, agent.curve), metadata


def train_and_store(request: TrainRequest, *, command: str, progress: bool) -> tuple[Path, dict[str, object]]:
    """Train with the reference (SB3) trainer, then store the agent (see :func:`store_agent`)."""
    from controllers.td3.train import train

    agent = train(request.plant, request.settings, progress=progress)
    s = request.settings
    key = ModelKey(request.plant.name, s.preset, s.seed)
    return store_agent(request.store, key, agent, threads=s.threads, command=command)
