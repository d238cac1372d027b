"""``bench train``: train one TD3 agent for a preset and put it in the model store with provenance."""

from __future__ import annotations

import dataclasses
import statistics
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from bench import provenance
from bench.config import apply_plant_overrides, parse_plant_override, parse_value, split_assignment
from common import validate
from common.limits import MAX_POPULATION, MAX_ROUNDS, MAX_THREADS, MAX_TRAIN_STEPS
from controllers.td3.presets import get_preset
from controllers.td3.settings import TD3Hyperparameters, TrainSettings, require_learning
from controllers.td3.store import ModelKey, ModelStore, model_key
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
    chosen = get_preset(preset, plant)
    seed = validate.seed(seed, "--seed")
    threads = validate.integer(threads, "--threads", low=1, high=MAX_THREADS)
    if steps is not None:
        steps = validate.integer(steps, "--steps", low=1, high=MAX_TRAIN_STEPS)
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
    require_learning(chosen.total_steps if steps is None else steps, hyper)
    settings = TrainSettings(preset=preset, seed=seed, total_steps=steps, threads=threads, hyper=hyper)
    target = ModelStore(store) if store else ModelStore()
    target.require_writable()  # before the training, not when it saves
    return TrainRequest(resolved, settings, target)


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
    from controllers.td3.train import train, training_config

    s = request.settings
    key = model_key(request.plant.name, s.preset, s.seed, "sb3", s.total_steps)
    # Refuse before the training, not after it, where another configuration is stored at this key.
    request.store.holds(key, training_config(request.plant, get_preset(s.preset), s))
    agent = train(request.plant, request.settings, progress=progress)
    return store_agent(request.store, key, agent, threads=s.threads, command=command)


def train_population_and_store(
    requests: Sequence[TrainRequest], *, command: str, progress: bool
) -> list[tuple[Path, dict[str, object]]]:
    """Train the agents of ``requests`` together with the population trainer, then store each.

    The requests must agree on everything but the seed (one ``bench train`` invocation with several
    seeds); they are trained as one population.
    """
    from controllers.td3.population import TRAINER, train_population

    if not requests:
        raise ConfigError("no agents to train")
    from controllers.td3.train import training_config

    first = requests[0].settings
    keys = [
        model_key(r.plant.name, r.settings.preset, r.settings.seed, TRAINER, first.total_steps)
        for r in requests
    ]
    for request, key in zip(requests, keys, strict=True):  # refuse before the training (see above)
        config = training_config(request.plant, get_preset(key.preset), request.settings)
        request.store.holds(key, config | {"trainer": TRAINER})
    specs = [(r.plant, r.settings.preset, r.settings.seed) for r in requests]
    agents = train_population(
        specs, first.hyper, total_steps=first.total_steps, threads=first.threads, progress=progress
    )
    return [
        store_agent(r.store, key, agent, threads=first.threads, command=command)
        for r, key, agent in zip(requests, keys, agents, strict=True)
    ]


@dataclass(frozen=True)
class Throughput:
    """Training throughput of both trainers, measured side by side (``bench perf training``)."""

    population: int
    """Agents trained together by the population trainer."""
    steps: int
    """Environment steps per agent and round (one gradient step after each, past learning_starts)."""
    sb3_steps_per_s: list[float]
    """SB3 steps/s, one per round."""
    population_steps_per_s: list[float]
    """Population aggregate agent-steps/s, one per round."""

    @property
    def sb3_median(self) -> float:
        """Median SB3 steps/s over the rounds."""
        return statistics.median(self.sb3_steps_per_s)

    @property
    def population_median(self) -> float:
        """Median population aggregate agent-steps/s over the rounds."""
        return statistics.median(self.population_steps_per_s)

    @property
    def ratio(self) -> float:
        """Median population aggregate rate over median SB3 rate."""
        return self.population_median / self.sb3_median


def measure_training(
    *,
    plant: str = "first_order",
    preset: str = "table1-1",
    population: int = 64,
    steps: int = 2000,
    rounds: int = 3,
    threads: int = 1,
    learning_starts: int = 128,
    progress: Callable[[str], None] | None = None,
) -> Throughput:
    """SB3 and the population trainer on one preset, alternating round by round so that both see the
    same load on a shared machine. Each rate is of the training loop only (models built and exported
    outside the timing, as SB3's ``learn`` is timed), with ``learning_starts`` small so that nearly
    every environment step carries one gradient step."""
    from controllers.td3.population import train_population
    from controllers.td3.train import train

    population = validate.integer(population, "--population", low=1, high=MAX_POPULATION)
    steps = validate.integer(steps, "--steps", low=1, high=MAX_TRAIN_STEPS)
    rounds = validate.integer(rounds, "--rounds", low=1, high=MAX_ROUNDS)
    threads = validate.integer(threads, "--threads", low=1, high=MAX_THREADS)
    learning_starts = validate.integer(learning_starts, "learning_starts", low=0, high=MAX_TRAIN_STEPS)
    if learning_starts >= steps:
        raise ConfigError(f"--steps must exceed learning_starts ({learning_starts}), got {steps}")
    system = make_plant(plant)
    get_preset(preset, plant)
    hyper = dataclasses.replace(TD3Hyperparameters(), learning_starts=learning_starts)
    specs = [(system, preset, seed) for seed in range(population)]
    result = Throughput(population, steps, [], [])
    if progress is not None:
        progress(
            f"training throughput on {preset} ({plant}): SB3 (1 agent) and the population trainer "
            f"({population} agents), {steps} steps each, one gradient step per environment step after "
            f"{learning_starts} random steps, {threads} thread(s), {rounds} alternating round(s)"
        )
    for k in range(rounds):
        sb3 = train(system, TrainSettings(preset, seed=0, total_steps=steps, threads=threads, hyper=hyper))
        result.sb3_steps_per_s.append(sb3.steps_per_second)
        agents = train_population(specs, hyper, total_steps=steps, threads=threads)
        result.population_steps_per_s.append(population * agents[0].steps_per_second)
        if progress is not None:
            progress(
                f"round {k + 1}/{rounds}: SB3 {result.sb3_steps_per_s[-1]:.0f} steps/s, population of "
                f"{population} {result.population_steps_per_s[-1]:.0f} agent-steps/s"
            )
    return result
