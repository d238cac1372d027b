"""``bench train``: train TD3 agents of one configuration (any plant, K and weights, or a paper preset,
on the nominal plant or under a scenario) and put them in the model store with provenance."""

from __future__ import annotations

import dataclasses
import statistics
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.core import provenance
from bench.core.config import (
    apply_plant_overrides,
    default_k,
    parse_plant_override,
    parse_value,
    split_assignments,
)
from common import validate
from common.limits import MAX_POPULATION, MAX_ROUNDS, MAX_STEPS, MAX_TRAIN_STEPS, MIN_STEPS
from controllers.settings import TD3_OBSERVATIONS
from controllers.td3.agent import (
    DEFAULT_TOTAL_STEPS,
    AgentConfig,
    default_config,
    design_name,
    episode_rule,
    from_preset,
)
from controllers.td3.presets import get_preset
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import ModelKey, key_of
from plants import ConfigError, Plant, make_plant
from scenarios.library import load_scenario

if TYPE_CHECKING:
    from controllers.td3.train import TrainedAgent

REWARD_KEYS = ("K", "lambda1", "lambda2", "w1", "w2")
"""``--set reward.<name>`` (and ``--set K``): the reward of eq. (5)."""
EPISODE_KEYS = ("steps", "random_init", "init_low", "init_high")
"""``--set episode.<name>``: the episode rule."""


@dataclass(frozen=True)
class TrainRequest:
    """A resolved ``bench train`` invocation for one seed."""

    config: AgentConfig
    """The agent's configuration (its identity)."""
    key: ModelKey
    """Where it is stored: its plant and label."""
    store: ModelStore


class StoredAgent(typing.NamedTuple):
    """A trained agent's place in the store (:func:`store_agent`)."""

    where: Path
    """Its entry folder."""
    metadata: dict[str, object]
    """The metadata of this training (configuration and hash, throughput, provenance)."""
    kept: bool
    """``True`` where a verified agent of the same configuration hash was already stored there: that
    one was kept and this training discarded (the two are the same agent)."""


@dataclass
class TrainingChanges:
    """The ``--set`` options of a training (or of a tune's candidates), sorted by what they change."""

    plant: dict[str, Any] = dataclasses.field(default_factory=dict)
    reward: dict[str, float] = dataclasses.field(default_factory=dict)
    episode: dict[str, Any] = dataclasses.field(default_factory=dict)
    hyper: TD3Hyperparameters = dataclasses.field(default_factory=TD3Hyperparameters)
    observation: str = "paper"
    """``--set observation=integral``: what the agent observes (a fixed option, never searched)."""


_EPISODE_VALUES: dict[str, typing.Callable[[str, str], Any]] = {
    "steps": lambda value, key: validate.integer(value, key, low=MIN_STEPS, high=MAX_STEPS),
    "random_init": lambda value, key: parse_value(value, bool, key),
    "init_low": validate.numbers,
    "init_high": validate.numbers,
}
"""How each ``episode.<key>`` of :data:`EPISODE_KEYS` is read."""


def parse_changes(
    overrides: Sequence[str], *, what: str = "training", episode_keys: Sequence[str] = EPISODE_KEYS
) -> TrainingChanges:
    """Sort ``--set KEY=VALUE`` options: ``plant.<field or parameter>``, ``K`` and the reward weights
    (``reward.lambda1`` or ``lambda1``: finite, >= 0, K > 0), ``episode.<one of episode_keys>``,
    ``observation`` (:data:`controllers.settings.TD3_OBSERVATIONS`) and the TD3 hyperparameters. The
    one parser of ``bench train`` and ``bench tune`` (``what`` names the command in the error; a tune
    takes ``episode.steps`` only, and the observation as a fixed option of every candidate).

    Raises
    ------
    ConfigError
        On an unknown key (listing the valid ones) or a bad value.
    """
    changes = TrainingChanges()
    hints = typing.get_type_hints(TD3Hyperparameters)
    for key, value in split_assignments(overrides):
        head, _, tail = key.partition(".")
        weight = tail if head == "reward" else key
        if head == "plant" and tail:
            changes.plant[tail] = parse_plant_override(tail, value, key)
        elif weight in REWARD_KEYS and (head == "reward" or not tail):
            if weight in changes.reward:  # K and reward.K name one weight
                raise ConfigError(f"--set gives the reward weight {weight} twice; give it once")
            changes.reward[weight] = validate.number(value, key, low=0, low_open=weight == "K")
        elif head == "episode" and tail in episode_keys:
            changes.episode[tail] = _EPISODE_VALUES[tail](value, key)
        elif key == "observation":
            changes.observation = validate.choice(value, key, TD3_OBSERVATIONS)
        elif key in hints:
            changes.hyper = dataclasses.replace(changes.hyper, **{key: parse_value(value, hints[key], key)})
        else:
            valid = [
                "K",
                *(f"reward.{k}" for k in REWARD_KEYS),
                *(f"episode.{k}" for k in episode_keys),
                "observation",
                "plant.<field or parameter>",
                *hints,
            ]
            raise ConfigError(f"unknown {what} setting {key!r}; valid: {', '.join(valid)}")
    return changes


def _episode(plant: Plant, base: AgentConfig, changes: dict[str, Any]) -> Any:
    """The base's episode rule with ``--set episode.*`` applied (a random box given or resolved)."""
    from controllers.td3.env import EnvSettings, initial_state_box

    steps = changes.get("steps", base.episode.episode_steps)
    random_init = changes.get("random_init", base.episode.random_init)
    low, high = changes.get("init_low"), changes.get("init_high")
    if (low is not None or high is not None) and not random_init:
        raise ConfigError("episode.init_low / episode.init_high need episode.random_init=true")
    box: Any = None
    if random_init and low is None and high is None and base.episode.random_init:
        box = (base.episode.init_low, base.episode.init_high)
    elif random_init:
        box = initial_state_box(plant, EnvSettings(steps, True, low, high))
    return episode_rule(plant, steps, random_init, box)


def build_config(
    plant: Plant,
    preset: str | None,
    changes: TrainingChanges,
    *,
    seed: int,
    steps: int | None,
    threads: int,
    trainer: str,
) -> AgentConfig:
    """The configuration of a training: the preset's (or the defaults at the plant's K) with the
    reward, episode and observation changes applied."""
    rest: dict[str, Any] = {"seed": seed, "threads": threads, "trainer": trainer, "hyper": changes.hyper}
    if preset is None:
        reward = dict(changes.reward)
        K = reward.pop("K", default_k(plant.name))
        base = default_config(plant, K, reward=reward, total_steps=steps or DEFAULT_TOTAL_STEPS, **rest)
    else:
        base = from_preset(plant, get_preset(preset, plant.name), total_steps=steps, **rest)
        if changes.reward:
            base = dataclasses.replace(base, reward=dataclasses.replace(base.reward, **changes.reward))
    if changes.episode:
        base = dataclasses.replace(base, episode=_episode(plant, base, changes.episode))
    return dataclasses.replace(base, observation=changes.observation)


def resolve_training(
    plant: str,
    preset: str | None = None,
    *,
    seed: int = 0,
    steps: int | None = None,
    threads: int = 1,
    store: Path | None = None,
    overrides: Sequence[str] = (),
    trainer: str = "sb3",
    label: str | None = None,
    scenario: str | None = None,
) -> TrainRequest:
    """Validate a training request.

    ``--set`` takes ``K`` and ``reward.<K|lambda1|lambda2|w1|w2>``, ``episode.<steps|random_init|
    init_low|init_high>``, ``plant.<field or parameter>``, ``observation=paper|integral`` and any
    :class:`~controllers.td3.settings.TD3Hyperparameters` field (``actor_lr=3e-4``). Without
    ``preset`` the configuration starts from :func:`~controllers.td3.agent.default_config` at the
    plant's default K; with one, from the preset's. The label's name is ``label``, else the preset's
    where the reward and episode rule are the preset's, else ``k<K>-<hash>``; with ``scenario`` (a
    library name or a ``.toml`` path, :func:`bench.scenario.load_scenario`) the agent trains under it
    (domain randomisation, :attr:`~controllers.td3.agent.AgentConfig.scenario`) and its design name
    ends in ``+<scenario>``.
    """
    base = make_plant(plant)
    if preset is not None:
        get_preset(preset, plant)
    seed = validate.seed(seed, "--seed")
    threads = validate.threads(threads, "--threads")
    if steps is not None:
        steps = validate.integer(steps, "--steps", low=1, high=MAX_TRAIN_STEPS)
    changes = parse_changes(overrides)
    resolved = apply_plant_overrides(base, changes.plant)
    config = build_config(resolved, preset, changes, seed=seed, steps=steps, threads=threads, trainer=trainer)
    if scenario is not None:
        config = config.trained_under(load_scenario(validate.text(scenario, "--scenario")), resolved)
    key = key_of(config, design_name(config, label=label, preset=preset))
    target = ModelStore(store) if store else ModelStore()
    target.require_writable()  # before the training, not when it saves
    return TrainRequest(config, key, target)


def store_agent(store: ModelStore, key: ModelKey, agent: TrainedAgent, *, command: str) -> StoredAgent:
    """Store a trained agent with its metadata (configuration and hash, label, seed, threads,
    versions, training time and throughput) and training curve; returns where, the metadata, and
    whether an identical stored agent was kept instead."""
    config = agent.config
    metadata: dict[str, object] = {
        "agent": config.to_dict(),
        "agent_hash": agent.config_hash,
        "threads": config.threads,
        "steps": agent.steps,
        "episodes": len(agent.curve),
        "training_seconds": agent.seconds,
        "steps_per_second": agent.steps_per_second,
        "final_return_mean10": float(agent.curve["return"].tail(10).mean()) if len(agent.curve) else None,
        "provenance": provenance.collect(seed=config.seed, threads=config.threads, command=command),
    }
    group = getattr(agent, "group", None)
    if group:
        # The population trainer's random streams are seeded by its whole group, so the group is part
        # of what made the agent: kept beside the hash, which depends on the agent's settings only.
        metadata["group"] = [list(member) for member in group]
        metadata["workers"] = getattr(agent, "workers", 1)  # how, not what: the bits do not depend on it
    where, published = store.put(key, agent.model, metadata, agent.curve)
    return StoredAgent(where, metadata, kept=not published)


def train_and_store(request: TrainRequest, *, command: str, progress: bool) -> StoredAgent:
    """Train with the reference (SB3) trainer, then store the agent (see :func:`store_agent`)."""
    from controllers.td3.train import train_agent

    # Refuse before the training, not after it, where another configuration is stored at this key.
    request.store.holds(request.key, request.config)
    agent = train_agent(request.config, progress=progress)
    return store_agent(request.store, request.key, agent, command=command)


def train_population_and_store(
    requests: Sequence[TrainRequest], *, command: str, progress: bool, workers: int = 1
) -> list[StoredAgent]:
    """Train the agents of ``requests`` together with the population trainer, then store each
    (one ``bench train`` invocation with several seeds: they are trained as one population, cut into
    ``workers`` single-threaded shards where that is more than 1: see
    :func:`~controllers.td3.population.train_population`)."""
    from controllers.td3.population import train_population

    if not requests:
        raise ConfigError("no agents to train")
    for request in requests:  # refuse before the training (see above)
        request.store.holds(request.key, request.config)
    agents = train_population([r.config for r in requests], progress=progress, workers=workers)
    return [
        store_agent(r.store, r.key, agent, command=command) for r, agent in zip(requests, agents, strict=True)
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
    threads = validate.threads(threads, "--threads")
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
