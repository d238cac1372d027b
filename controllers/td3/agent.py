"""An agent is its configuration: :class:`AgentConfig`, its hash, and the label that names it.

Everything that determines a training is one frozen, validated value: the plant (its name and the
fields of :meth:`plants.Plant.describe` that make its dynamics, :data:`PLANT_IDENTITY`), the reward
of eq. (5) (K and the weights), the episode rule (length, start, reference, initial-state
distribution), the training scenario (``None``: the nominal plant), the TD3 hyperparameters, the
training length, the seed, the trainer and the thread count (the count changes the bits). Its hash
(:meth:`AgentConfig.hash`, SHA-256 of the canonical JSON of :meth:`AgentConfig.to_dict`) identifies
the agent in the model store; a *label* ``<name>/<trainer>-seed<S>[-steps<N>]`` names it there, and
``<name>`` names the *design* (everything but seed, trainer, length and threads), so the seeds of
one design sit side by side.

A paper preset is one way to make a configuration (:func:`from_preset`: its K, weights, episode
length and initial-state rule, the paper's hyperparameters and budget); :func:`default_config` is
the other, for any plant and K, with the defaults of :data:`DEFAULTS_DOC` where the paper gives none.

Size: one value object with its validation, its stored form (and the legacy one it still reads) and
the names derived from it, kept in one module so that the hash, the label and the stored form cannot
drift apart.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from common import validate
from common.errors import ConfigError
from common.limits import MAX_STEPS, MAX_THREADS, MAX_TRAIN_STEPS
from controllers.settings import TD3_OBSERVATIONS, TD3_TRAINERS
from controllers.td3.env import EnvSettings, TrainingDraws, initial_state_box
from controllers.td3.identity import PLANT_IDENTITY, config_hash, design_of
from controllers.td3.integral import observation_of
from controllers.td3.presets import Preset, get_preset, presets
from controllers.td3.reward import RewardWeights
from controllers.td3.settings import TD3Hyperparameters, require_learning
from plants import Plant, make_plant
from scenarios.episodes import TRAINING, Episode, draw_episodes
from scenarios.library import scenario_identity
from scenarios.model import Scenario, parse_scenario

DEFAULT_TOTAL_STEPS = 150_000
"""Training steps of a configuration not made from a preset: the paper's budget on its linear
plants (150 episodes of 1000 steps)."""
EPISODE_TIME_CONSTANTS = 10.0
"""A default episode lasts this many time constants ``1/K`` of the specified error decay: five to
settle (``e^-5`` < 1 %), five more at rest, so the agent also learns to hold the steady state."""
EPISODE_FLOOR = 200
"""The shortest default episode, in steps (the paper's pendulum episode)."""
DEFAULTS_DOC = (
    "reward weights lambda1 = lambda2 = 0, w1 = 1, w2 = 0.001 (RewardWeights' defaults, Table I-1's "
    "weights: the |m| term alone encodes the specification e' + K e = 0, and the small input weight "
    "only breaks ties between inputs that meet it); episode length max(200, ceil(10 / (K dt))) steps; "
    "start at the plant's x0, or uniform in the plant's box (pi on angles, 1 elsewhere) for a plant "
    "with angle states, as the paper's pendulum; the paper's TD3 hyperparameters; 150 000 steps"
)
"""The defaults of :func:`default_config`, in words (``bench train --help`` and the docs)."""
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,63}")
"""A design name (the first part of a label): a folder name, 1 to 64 characters."""


def scenario_label(scenario: Mapping[str, Any] | None, plant_name: str) -> str | None:
    """How an agent's training scenario (:attr:`AgentConfig.scenario`, or the ``agent.scenario`` of its
    metadata) is named in labels and reports: its identity (:func:`scenarios.library.scenario_identity`,
    on ``plant_name``), so that a user's scenario is never named as the library's; ``None`` for the
    nominal plant."""
    if scenario is None:
        return None
    data = {key: value for key, value in scenario.items() if key != "source"}
    parsed = parse_scenario(data, source="(the agent's training scenario)")
    return str(scenario_identity(parsed, plant_name))


def scenario_field(scenario: Scenario, plant_name: str) -> dict[str, Any] | None:
    """The :attr:`AgentConfig.scenario` of a training under ``scenario`` on the plant ``plant_name``:
    the scenario resolved for the plant, as JSON types, without its ``source``; ``None`` where it
    changes nothing (no parameter change, no section drawn or set: the nominal plant)."""
    resolved = scenario.for_plant(plant_name)
    data = resolved.to_dict()
    data.pop("source")
    if not resolved.truth and all(
        data[name] is None for name in ("initial", "reference", "noise", "load", "process")
    ):
        return None
    return json.loads(json.dumps(data))


def default_episode_steps(K: float, dt: float) -> int:
    """``max(EPISODE_FLOOR, ceil(EPISODE_TIME_CONSTANTS / (K dt)))``, at most ``MAX_STEPS``."""
    return int(min(MAX_STEPS, max(EPISODE_FLOOR, math.ceil(EPISODE_TIME_CONSTANTS / (K * dt) - 1e-9))))


def plant_identity(plant: Plant) -> dict[str, Any]:
    """The fields of ``plant.describe()`` that make its dynamics (:data:`PLANT_IDENTITY`), as JSON types."""
    described = json.loads(json.dumps(plant.describe()))
    return {name: described[name] for name in PLANT_IDENTITY}


def _floats(values: Any, key: str) -> tuple[float, ...]:
    return validate.numbers(list(values), key)


def _checked_identity(plant: Mapping[str, Any]) -> dict[str, Any]:
    """A plant identity (:data:`PLANT_IDENTITY`) with every value validated, as JSON types."""
    identity = json.loads(json.dumps(dict(plant)))
    if set(identity) != set(PLANT_IDENTITY):
        raise ConfigError(
            f"an agent's plant needs exactly {', '.join(PLANT_IDENTITY)}; got {sorted(identity)}"
        )
    if not isinstance(identity["params"], dict):
        raise ConfigError(f"an agent's plant params must be an object, got {identity['params']!r}")
    identity["name"] = validate.text(identity["name"], "plant name")
    identity["update"] = validate.text(identity["update"], "plant update")
    identity["dt"] = validate.number(identity["dt"], "plant dt", low=0, low_open=True, unit="seconds")
    for name in ("u_low", "u_high"):
        identity[name] = list(_floats(identity[name], f"plant {name}"))
    identity["params"] = {k: validate.number(v, f"plant.{k}") for k, v in identity["params"].items()}
    return identity


@dataclass(frozen=True)
class AgentConfig:
    """Everything that determines one trained TD3 agent; its :meth:`hash` keys the model store."""

    plant: Mapping[str, Any]
    """The plant's identity: ``name``, ``params``, ``dt``, ``u_low``, ``u_high``, ``update``
    (:func:`plant_identity`)."""
    reward: RewardWeights
    """K (1/s) and the weights of eq. (5)."""
    episode: EnvSettings
    """Episode length and initial-state distribution (a random box is stored resolved)."""
    x0: tuple[float, ...]
    """Initial state of every episode without a random start (the plant's ``x0`` at training)."""
    y_ref: tuple[float, ...]
    """The constant reference of the training episodes."""
    hyper: TD3Hyperparameters = field(default_factory=TD3Hyperparameters)
    """TD3 hyperparameters."""
    total_steps: int = DEFAULT_TOTAL_STEPS
    """Environment steps of the training."""
    seed: int = 0
    """Seed of the initialisation, exploration, replay sampling and initial states."""
    trainer: str = "population"
    """``population`` (many agents batched) or ``sb3`` (the reference)."""
    threads: int = 1
    """Torch threads during training (the count changes the bits)."""
    scenario: Mapping[str, Any] | None = None
    """The training scenario (domain randomisation): :meth:`scenarios.model.Scenario.to_dict` of the
    scenario resolved for the plant, without its ``source`` (a file's place is not its content), so
    the hash covers what the scenario does, not only its name; ``None``: the nominal plant (hashed as
    ``null``, so the agents trained before scenarios keep their hashes). Each training episode ``e``
    draws its truth, start, reference and disturbances from the scenario's training stream
    (:data:`scenarios.episodes.TRAINING`) of ``seed`` (:meth:`training_episodes`)."""
    observation: str = "paper"
    """What the agent observes (:data:`controllers.settings.TD3_OBSERVATIONS`): ``paper``, eq. (3);
    ``integral``, that followed by the error's integral (:mod:`controllers.td3.integral`); or
    ``increment``, that followed by its previous command, whose change its action then is
    (:mod:`controllers.td3.increment`). Hashed only where it is not the paper's, so every agent
    trained before the option keeps its hash."""

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "plant", _checked_identity(self.plant))
        for name, kind in (
            ("reward", RewardWeights),
            ("episode", EnvSettings),
            ("hyper", TD3Hyperparameters),
        ):
            if not isinstance(getattr(self, name), kind):
                raise ConfigError(f"{name} must be {kind.__name__}, got {type(getattr(self, name)).__name__}")
        set_(self, "x0", _floats(self.x0, "x0"))
        set_(self, "y_ref", _floats(self.y_ref, "y_ref"))
        steps = validate.integer(self.total_steps, "total steps", low=1, high=MAX_TRAIN_STEPS)
        require_learning(steps, self.hyper)
        set_(self, "total_steps", steps)
        set_(self, "seed", validate.seed(self.seed, "seed"))
        set_(self, "trainer", validate.choice(self.trainer, "--trainer", TD3_TRAINERS))
        set_(self, "threads", validate.integer(self.threads, "threads", low=1, high=MAX_THREADS))
        set_(self, "observation", validate.choice(self.observation, "observation", TD3_OBSERVATIONS))
        if self.scenario is not None:
            if not isinstance(self.scenario, Mapping):
                raise ConfigError(f"scenario must be a mapping or None, got {type(self.scenario).__name__}")
            data = {k: v for k, v in self.scenario.items() if k != "source"}  # to_dict()'s, if given
            parsed = parse_scenario(data, source="(the agent's training scenario)")
            set_(self, "scenario", scenario_field(parsed, self.plant_name))

    def training_scenario(self) -> Scenario | None:
        """The training scenario as a :class:`~scenarios.model.Scenario`, or ``None`` (nominal)."""
        if self.scenario is None:
            return None
        return parse_scenario(dict(self.scenario), source=f"the training scenario {self.scenario['name']!r}")

    def training_episodes(self, plant: Plant, episodes: Sequence[int]) -> list[Episode]:
        """The training episodes ``episodes`` of this configuration on ``plant`` (its training plant):
        :func:`scenarios.episodes.draw_episodes` of the training scenario, ``episode_steps + 1``
        samples and ``seed``, in the :data:`~scenarios.episodes.TRAINING` stream.

        Raises
        ------
        ConfigError
            Without a training scenario, or where the scenario cannot be drawn for the plant.
        """
        scenario = self.training_scenario()
        if scenario is None:
            raise ConfigError("this configuration has no training scenario to draw episodes from")
        return self._draw(scenario, plant, episodes)

    def _draw(self, scenario: Scenario, plant: Plant, episodes: Sequence[int]) -> list[Episode]:
        # One sample more than the episode's steps: the observation after the last action is measured.
        steps = self.episode.episode_steps + 1
        return draw_episodes(scenario, plant, steps, seed=self.seed, episodes=episodes, stream=TRAINING)

    def training_draws(self, plant: Plant) -> TrainingDraws | None:
        """How the training episodes on ``plant`` are drawn (:class:`~controllers.td3.env.TrainingDraws`),
        or ``None`` without a training scenario. The first episode is drawn here, so a scenario that
        cannot be drawn for the plant is refused before the training starts."""
        scenario = self.training_scenario()
        if scenario is None:
            return None
        self._draw(scenario, plant, [0])

        def draw(index: int) -> Episode:
            return self._draw(scenario, plant, [index])[0]

        return TrainingDraws(
            draw, start=scenario.initial is not None, reference=scenario.reference is not None
        )

    def trained_under(self, scenario: Scenario, plant: Plant) -> AgentConfig:
        """This configuration trained under ``scenario`` on ``plant`` (:func:`scenario_field`). Its
        first training episode is drawn here from the scenario as the user gave it, so that one the
        plant cannot draw is refused before any work, naming the scenario's file and full key (the
        stored form knows neither)."""
        config = dataclasses.replace(self, scenario=scenario_field(scenario, plant.name))
        if config.scenario is not None:
            config._draw(scenario, plant, [0])
        return config

    @property
    def plant_name(self) -> str:
        """The plant's registry name."""
        return str(self.plant["name"])

    @property
    def K(self) -> float:  # noqa: N802 (the paper's symbol)
        """The specification's error-decay rate (1/s)."""
        return self.reward.K

    def to_dict(self) -> dict[str, Any]:
        """The configuration as JSON types: what is hashed and stored in ``metadata.json`` (an
        ``observation`` key only for another observation than the paper's)."""
        episode = dataclasses.asdict(self.episode)
        observation = {} if self.observation == "paper" else {"observation": self.observation}
        return observation | {
            "plant": dict(self.plant),
            "reward": dataclasses.asdict(self.reward),
            "episode": {
                "steps": episode["episode_steps"],
                "random_init": episode["random_init"],
                "init_low": _listed(episode["init_low"]),
                "init_high": _listed(episode["init_high"]),
                "x0": list(self.x0),
                "y_ref": list(self.y_ref),
            },
            "scenario": None if self.scenario is None else dict(self.scenario),
            "hyper": dataclasses.asdict(self.hyper) | {"hidden": list(self.hyper.hidden)},
            "total_steps": self.total_steps,
            "seed": self.seed,
            "trainer": self.trainer,
            "threads": self.threads,
        }

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`to_dict`: the agent's identity."""
        return config_hash(self.to_dict())

    def design_hash(self) -> str:
        """The hash of the design: the configuration without seed, trainer, length and threads."""
        return config_hash(design_of(self.to_dict()))

    def build_plant(self) -> Plant:
        """The training plant: the registered plant with this identity, start and reference.

        Raises
        ------
        ConfigError
            If the plant is not registered or cannot be given these fields (e.g. another update rule).
        """
        p = self.plant
        plant = make_plant(self.plant_name)
        fields: dict[str, Any] = {"dt": p["dt"], "u_low": tuple(p["u_low"]), "u_high": tuple(p["u_high"])}
        if plant.update_rule is None:
            fields["integrator"] = p["update"]
        plant = plant.replace(**fields, x0=self.x0, y_ref=self.y_ref).with_params(**p["params"])
        if plant_identity(plant) != self.plant:
            raise ConfigError(
                f"plant {self.plant_name!r} as registered here cannot be made with the agent's identity "
                f"{self.plant} (it gives {plant_identity(plant)})"
            )
        return plant

    def preset_name(self) -> str | None:
        """The preset whose reward and episode rule these are (on this plant, with any
        hyperparameters and training scenario), if any."""
        try:
            plant = self.build_plant()
        except ConfigError:
            return None
        for preset in presets().values():
            if preset.plant != self.plant_name:
                continue
            made = from_preset(plant, preset, seed=self.seed, trainer=self.trainer, hyper=self.hyper)
            if made.design_hash() == dataclasses.replace(self, scenario=None).design_hash():
                return preset.name
        return None


def _listed(values: Any) -> list[float] | None:
    return None if values is None else list(values)


def episode_rule(plant: Plant, steps: int, random_init: bool, box: Any = None) -> EnvSettings:
    """An episode rule with a random box resolved to numbers (so the hash says what was drawn from)."""
    settings = EnvSettings(episode_steps=steps, random_init=random_init)
    if random_init:
        low, high = initial_state_box(plant, settings) if box is None else box
        settings = EnvSettings(steps, True, tuple(map(float, low)), tuple(map(float, high)))
    return settings


def from_preset(
    plant: Plant,
    preset: Preset | str,
    *,
    seed: int = 0,
    trainer: str = "population",
    total_steps: int | None = None,
    threads: int = 1,
    hyper: TD3Hyperparameters | None = None,
) -> AgentConfig:
    """The configuration of a paper entry on ``plant`` (the preset's, possibly with other parameters):
    its K, weights, episode length and initial-state rule; its full budget unless ``total_steps``."""
    chosen = get_preset(preset, plant.name) if isinstance(preset, str) else preset
    weights = {k: getattr(chosen, k) for k in ("K", "lambda1", "lambda2", "w1", "w2")}
    return AgentConfig(
        plant=plant_identity(plant),
        reward=RewardWeights(**weights),
        episode=episode_rule(plant, chosen.episode_steps, chosen.random_init),
        x0=tuple(plant.x0),
        y_ref=tuple(plant.y_ref),
        hyper=TD3Hyperparameters() if hyper is None else hyper,
        total_steps=chosen.total_steps if total_steps is None else total_steps,
        seed=seed,
        trainer=trainer,
        threads=threads,
    )


def default_config(
    plant: Plant,
    K: float,
    *,
    reward: Mapping[str, float] | None = None,
    episode_steps: int | None = None,
    random_init: bool | None = None,
    **rest: Any,
) -> AgentConfig:
    """A configuration for any plant and K, with the documented defaults (:data:`DEFAULTS_DOC`).

    ``reward`` sets ``lambda1``, ``lambda2``, ``w1``, ``w2``; ``rest`` any other field of
    :class:`AgentConfig` (``hyper``, ``total_steps``, ``seed``, ``trainer``, ``threads``).
    """
    weights = RewardWeights(K=K, **dict(reward or {}))
    steps = default_episode_steps(weights.K, plant.dt) if episode_steps is None else episode_steps
    random = any(plant.angle_states) if random_init is None else random_init
    return AgentConfig(
        plant=plant_identity(plant),
        reward=weights,
        episode=episode_rule(plant, steps, random),
        x0=tuple(plant.x0),
        y_ref=tuple(plant.y_ref),
        **rest,
    )


def from_legacy(config: Mapping[str, Any]) -> AgentConfig:
    """The :class:`AgentConfig` of a format-1 training configuration (``{"trainer", "plant":
    describe(), "preset": {...}, "settings": {...}}``, what the store held before configurations):
    the same training, so its agent is this configuration's agent.

    Raises
    ------
    ConfigError
        If the configuration lacks a field or holds an invalid value.
    """
    try:
        plant, preset, settings = config["plant"], config["preset"], config["settings"]
        system = make_plant(plant["name"])
        box = None
        if preset["random_init"]:
            box = initial_state_box(system, EnvSettings(random_init=True))
        hyper = dict(settings["hyper"])
        return AgentConfig(
            plant={k: plant[k] for k in PLANT_IDENTITY},
            reward=RewardWeights(**{k: preset[k] for k in ("K", "lambda1", "lambda2", "w1", "w2")}),
            episode=episode_rule(system, preset["episode_steps"], preset["random_init"], box),
            x0=tuple(plant["x0"]),
            y_ref=tuple(plant["y_ref"]),
            hyper=TD3Hyperparameters(**(hyper | {"hidden": tuple(hyper["hidden"])})),
            total_steps=settings["total_steps"],
            seed=settings["seed"],
            trainer=config["trainer"],
            threads=settings["threads"],
        )
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"a format-1 training configuration without the field {exc}") from None


def from_dict(data: Mapping[str, Any]) -> AgentConfig:
    """The configuration :meth:`AgentConfig.to_dict` wrote (validated again).

    Raises
    ------
    ConfigError
        If a field is missing or invalid.
    """
    try:
        ep, hyper = data["episode"], dict(data["hyper"])
        low, high = ep["init_low"], ep["init_high"]
        return AgentConfig(
            plant=data["plant"],
            reward=RewardWeights(**data["reward"]),
            episode=EnvSettings(
                ep["steps"],
                ep["random_init"],
                None if low is None else tuple(low),
                None if high is None else tuple(high),
            ),
            x0=tuple(ep["x0"]),
            y_ref=tuple(ep["y_ref"]),
            hyper=TD3Hyperparameters(**(hyper | {"hidden": tuple(hyper["hidden"])})),
            total_steps=data["total_steps"],
            seed=data["seed"],
            trainer=data["trainer"],
            threads=data["threads"],
            scenario=data["scenario"],
            observation=observation_of(data),
        )
    except (KeyError, TypeError, AttributeError) as exc:
        raise ConfigError(f"an agent configuration without a valid field {exc}") from None


def check_name(name: str, *, preset: str | None = None) -> str:
    """A design name for a label: a folder name (:data:`NAME_PATTERN`), and a preset's name only for
    that preset's design (so that a preset's label always names the preset).

    Raises
    ------
    ConfigError
        If ``name`` is not such a name.
    """
    name = validate.text(name, "--label")
    if not NAME_PATTERN.fullmatch(name):
        raise ConfigError(
            f"--label must be 1 to 64 letters, digits, '.', '_', '+' or '-', starting with a letter or "
            f"digit, got {name!r}"
        )
    if name in presets() and name != preset:
        raise ConfigError(f"--label {name!r} is a paper preset's name; give another label")
    return name


def design_name(config: AgentConfig, *, label: str | None = None, preset: str | None = None) -> str:
    """The first part of the agent's label: ``label`` if given; else the preset's name where the
    design is the preset's (its reward, episode rule and the default hyperparameters), or
    ``k<K>-<first 8 hex digits of the design hash>``, followed by
    ``+<scenario>`` for an agent trained under a scenario (``table1-1+mismatch``; the hash is then the
    nominal design's, so the pair reads as one design), so that it never shares a name with the
    nominal agent of the same design. The scenario is named by its identity
    (:func:`scenarios.library.scenario_identity`): a user's scenario named ``combined`` whose content
    is not the library's gets ``+combined-<digest>``, never the library scenario's folder.

    Raises
    ------
    ConfigError
        If ``label`` is not a valid name (or a preset's name for another design), or the scenario's
        name makes an invalid one (give a label).
    """
    if label is not None:
        name = check_name(label, preset=preset)
        if name in presets() and config.preset_name() != name:
            raise ConfigError(
                f"--label {name!r} is the paper preset's name, but this configuration's reward or episode "
                "rule is not the preset's (a --set changed it); give another label"
            )
        return name
    if preset is not None and config.preset_name() == preset and config.hyper == TD3Hyperparameters():
        name = preset
    else:  # the nominal design's name: the two agents of one design read as a pair
        # (a preset with other hyperparameters is another design: it never takes the preset's folder)
        name = f"k{config.K:g}-{dataclasses.replace(config, scenario=None).design_hash()[:8]}"
    scenario = scenario_label(config.scenario, config.plant_name)
    if scenario is None:
        return name
    name = f"{name}+{scenario}"
    if not NAME_PATTERN.fullmatch(name):
        raise ConfigError(
            f"the design name {name!r} (with the training scenario's name) is not a valid label; give one "
            "with --label (1 to 64 letters, digits, '.', '_', '+' or '-')"
        )
    return name


def default_length(name: str) -> int:
    """The training length an agent of design ``name`` has without ``-steps<N>`` in its label: the
    preset's budget for a preset's name (also as ``<preset>+<scenario>``), :data:`DEFAULT_TOTAL_STEPS`
    otherwise."""
    preset = presets().get(name.partition("+")[0])  # a preset's design trained under a scenario too
    return DEFAULT_TOTAL_STEPS if preset is None else preset.total_steps


def close(a: float, b: float) -> bool:
    """Whether two K values are the same specification (equal to 12 significant digits)."""
    return bool(np.isclose(a, b, rtol=1e-12, atol=0.0))
