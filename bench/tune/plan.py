"""A resolved ``bench tune``: :class:`TunePlan` (everything validated, nothing written) and
:func:`resolve_tune`, which builds it from the command's arguments; :class:`TuneResult`, what a run
gives back. The tune itself is described in :mod:`bench.tune`."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.core.config import apply_plant_overrides
from bench.core.spec import Spec, parse_spec
from bench.tune.judge import OBJECTIVE, Judge
from bench.tune.scenario import TuneScenario, resolve_fraction, resolve_scenario
from bench.tune.seeds import check_population, training_seeds
from bench.tune.storage import DB_FILE, check_storage, recorded, storage_url
from bench.tune.study import SearchSpace, refusal
from bench.workflows.training import TrainingChanges, parse_changes
from common import stored, validate
from common.atomic import require_fresh
from common.errors import ConfigError
from common.limits import MAX_POPULATION, MAX_TRAIN_STEPS
from controllers.td3.agent import DEFAULT_TOTAL_STEPS, AgentConfig, default_config, default_episode_steps
from controllers.td3.presets import default_preset
from controllers.td3.settings import require_learning
from controllers.td3.store import ModelStore
from plants import Plant, make_plant

if TYPE_CHECKING:
    pass


TD3 = "td3"
"""The registry name of the learned controller, whose tune is this module's (the others' are design
tunes, :mod:`bench.tune.designs`)."""

MAX_BUDGET = 10_000
"""Candidates of one tune (``--budget``): every one is a training."""
TUNE_FILE, TRIALS_FILE, BEST_FILE = "tune.json", "trials.csv", "best.json"
API_COMMAND = "(called from Python: bench.tune)"


@dataclass(frozen=True)
class TunePlan:
    """A resolved ``bench tune``: everything validated, nothing written yet."""

    plant: Plant
    """The nominal plant (with ``--set plant.*``): trained on and evaluated on."""
    spec: Spec
    budget: int
    """Completed candidates to reach (a resumed tune counts those already in the study)."""
    batch: int
    """Candidates trained together as one population."""
    storage: str
    """The study's storage URL."""
    storage_option: str | None
    """``--storage`` as given (``None``: ``study.db`` in ``out``, wherever ``out`` is moved)."""
    out: Path
    space: SearchSpace
    template: AgentConfig
    """Every candidate's configuration but its reward (episode rule, hyperparameters, steps, seed)."""
    store: ModelStore
    """Where the best agents are stored."""
    min_step: float
    """Smallest step with step metrics (the nominal scenario's, or ``scenario``'s)."""
    scenario: TuneScenario | None = None
    """``--scenario``: the candidates are judged on its episodes (:mod:`bench.tune.scenario`);
    ``None``: on the nominal plant at its test condition."""
    seeds: int = 1
    """``--seeds``: training seeds per candidate, ``template.seed`` the first (:mod:`bench.tune.seeds`)."""
    seeds_fraction: float | None = None
    """``--fraction`` of a nominal tune of several seeds: the share of its seeds on which a candidate
    must meet the spec; ``None`` for a scenario tune (whose fraction is the scenario's) or one seed."""

    @property
    def training_seeds(self) -> tuple[int, ...]:
        """The training seeds of every candidate: ``template.seed`` and the next ``seeds - 1``."""
        return tuple(range(self.template.seed, self.template.seed + self.seeds))

    @property
    def fraction(self) -> float:
        """The share of a candidate's runs that must meet the spec (:mod:`bench.tune.seeds`): of its
        seeds in a nominal tune, of its (seed, episode) runs under a scenario (1 for one run)."""
        if self.scenario is not None:
            return self.scenario.fraction
        return 1.0 if self.seeds_fraction is None else self.seeds_fraction

    @property
    def horizon(self) -> int:
        """Closed-loop samples of the evaluation: one training episode."""
        return self.template.episode.episode_steps

    @property
    def judge(self) -> Judge:
        """How the candidates are judged: on the nominal plant for one training episode, or on the
        episodes of :attr:`scenario` drawn from the training seed."""
        return Judge(self.plant, self.spec, self.horizon, self.min_step, self.scenario, self.template.seed)

    def candidate(self, weights: Mapping[str, float]) -> AgentConfig:
        """The configuration of the candidate with these K and weights."""
        from controllers.td3.reward import RewardWeights

        return dataclasses.replace(self.template, reward=RewardWeights(**weights))

    def candidates(self, weights: Mapping[str, float]) -> list[AgentConfig]:
        """The configurations of the candidate with these K and weights, one per training seed."""
        first = self.candidate(weights)
        return [dataclasses.replace(first, seed=s) for s in self.training_seeds]

    def identity(self) -> dict[str, Any]:
        """What the study's candidates are (compared on resume, :func:`bench.tune.study.open_study`)."""
        from bench.tune.study import FORMAT

        agent = self.template.to_dict()
        agent.pop("reward")
        evaluation = self.judge.identity()
        identity = {
            "format": FORMAT,
            "spec": self.spec.text,
            "objective": OBJECTIVE,
            "space": self.space.to_dict(),
            "agent": agent,
            "evaluation": evaluation,
        }
        if self.seeds > 1:  # a one-seed tune's identity is the one it always was
            identity["seeds"] = list(self.training_seeds)
            if self.seeds_fraction is not None:
                identity["fraction"] = self.seeds_fraction
        return identity

    def design_name(self, number: int) -> str:
        """The store name of trial ``number``'s agent: ``tune-<spec>-<8 hex of the identity>-t<N>``."""
        from controllers.td3.identity import config_hash

        tail = f"-{config_hash(self.identity())[:8]}-t{number}"
        return f"tune-{spec_slug(self.spec)[: 64 - 5 - len(tail)]}{tail}"


def spec_slug(spec: Spec) -> str:
    """The spec as a folder name: ``Tr<=0.35,O<=2`` -> ``Trle0.35-Ole2``."""
    words = {"<=": "le", "<": "lt", ">=": "ge", ">": "gt"}
    parts = [f"{c.metric}{words[c.op]}{c.bound:g}" for c in spec.constraints]
    return "-".join(parts)


def parse_overrides(overrides: Sequence[str]) -> TrainingChanges:
    """``--set``: :func:`bench.workflows.training.parse_changes`, a pinned reward parameter in ``reward``."""
    return parse_changes(overrides, what="tune", episode_keys=("steps",))


def _template(
    plant: Plant, changes: TrainingChanges, steps: int | None, seed: int, threads: int
) -> AgentConfig:
    """The candidates' common configuration: the paper's training conditions for the plant where it
    has a preset (episode length, random starts, budget), the documented defaults otherwise."""
    preset = default_preset(plant.name)
    K = changes.reward.get("K", 1.0)
    if preset is not None:
        episode, random_init, budget = preset.episode_steps, preset.random_init, preset.total_steps
    else:
        episode, random_init, budget = default_episode_steps(K, plant.dt), None, DEFAULT_TOTAL_STEPS
    total = budget if steps is None else steps
    require_learning(total, changes.hyper, "--steps")
    return default_config(
        plant,
        K,
        episode_steps=changes.episode.get("steps", episode),
        random_init=random_init,
        hyper=changes.hyper,
        total_steps=total,
        seed=seed,
        trainer="population",
        threads=threads,
        observation=changes.observation,
    )


def _trained_under(template: AgentConfig, plant: Plant, scenario: str) -> AgentConfig:
    """The template trained under ``scenario`` (``--train-scenario``, as ``bench train --scenario``:
    :attr:`~controllers.td3.agent.AgentConfig.scenario`); refused where the plant cannot draw it."""
    from scenarios.library import load_scenario

    return template.trained_under(load_scenario(validate.text(scenario, "--train-scenario")), plant)


def _check_out(out: Path, option: str | None, url: str, identity: Mapping[str, Any]) -> None:
    """``out`` must be new (and creatable), or the folder of this very tune."""
    record = out / TUNE_FILE
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        require_fresh(out)
        return
    if not record.is_file():
        raise ConfigError(
            f"{out} exists and is not a bench tune folder (no {TUNE_FILE}); choose another --out"
        )
    found = stored.read_json(record, what="tune record")
    if "comparison" in found:
        raise ConfigError(
            f"{out} holds a comparison of several controllers (bench tune --controllers); resume it with "
            "its --controllers, or give another --out"
        )
    if found.get("storage") != recorded(option):
        where = found.get("storage") or f"{DB_FILE} in {out}"
        asked = recorded(option) or f"{DB_FILE} in {out}"
        raise ConfigError(
            f"{out} holds the tune whose study is in {where}, not {asked}; give that --storage to resume "
            "it, or another --out"
        )
    if found.get("identity") != identity:
        raise refusal(url, found.get("identity"), identity)


def resolve_tune(
    plant: str,
    spec: str,
    *,
    budget: int = 64,
    batch: int = 16,
    storage: str | None = None,
    seed: int = 0,
    out: Path | str | None = None,
    overrides: Sequence[str] = (),
    steps_per_candidate: int | None = None,
    threads: int = 1,
    store: Path | str | None = None,
    scenario: str | None = None,
    episodes: object = None,
    fraction: object = None,
    train_scenario: str | None = None,
    seeds: object = 1,
    study_folder: Path | None = None,
    check_state: bool = True,
) -> TunePlan:
    """Validate a tune (see :func:`bench.tune.run.tune`); nothing is written. ``study_folder`` is
    where the default storage (``study.db``) lives: ``out`` unless the tune is one controller's of a
    comparison, whose studies share the comparison's (:mod:`bench.tune.compare`). With
    ``check_state`` false, the output folder and the model store are not checked against what the
    tune stored (for a comparison that resolves the TD3 tune for its judge only, without TD3).

    Raises
    ------
    ConfigError
        On a malformed spec (listing the valid metrics), a budget outside ``[1, MAX_BUDGET]``, a batch
        outside ``[1, MAX_POPULATION]``, an unknown plant or setting, every parameter pinned, a
        training too short to learn, an output folder that is not this tune's, a storage or model
        store that cannot be written, or a model store without the agents the study stored
        (:func:`_check_store`); an unknown scenario (listing the valid ones), ``episodes``
        outside ``[1, MAX_EPISODES]``, ``fraction`` outside ``(0, 1]``, ``episodes`` without a
        scenario, ``fraction`` without a scenario and with one seed; ``seeds`` outside
        ``[1, MAX_SEEDS]`` or seeds beyond the largest, or ``batch x seeds`` agents above
        ``MAX_POPULATION`` (:func:`bench.tune.seeds.check_population`).
    """
    from scenarios.library import load_scenario

    parsed = parse_spec(spec)
    budget = validate.integer(budget, "--budget", low=1, high=MAX_BUDGET)
    batch = validate.integer(batch, "--batch", low=1, high=MAX_POPULATION)
    seed = validate.seed(seed, "--seed")
    count = len(training_seeds(seed, seeds))
    check_population(batch, count)
    threads = validate.threads(threads, "--threads")
    if steps_per_candidate is not None:
        steps_per_candidate = validate.integer(steps_per_candidate, "--steps", low=1, high=MAX_TRAIN_STEPS)
    changes = parse_overrides(overrides)
    space = SearchSpace(changes.reward)
    if not space.free:
        raise ConfigError("every parameter is pinned with --set: nothing to search (bench train trains it)")
    nominal = apply_plant_overrides(make_plant(plant), changes.plant)
    template = _template(nominal, changes, steps_per_candidate, seed, threads)
    from controllers.td3.population import check_replay

    check_replay(batch * count, template.hyper.buffer_size)  # before the folder and the study exist
    if train_scenario is not None:
        template = _trained_under(template, nominal, train_scenario)
    # a nominal tune of several seeds takes --fraction of its seeds; of one seed, it has none to take
    of_seeds = scenario is None and count > 1
    judged_on = resolve_scenario(
        scenario, episodes, None if of_seeds else fraction, nominal, template.episode.episode_steps, seed
    )
    seeds_fraction = resolve_fraction(fraction) if of_seeds else None
    folder = (
        validate.path(out, "--out") if out is not None else Path("runs", "tune", plant, spec_slug(parsed))
    )
    option = None if storage is None else validate.text(storage, "--storage")
    url = storage_url(option, folder if study_folder is None else study_folder)
    check_storage(url)
    models = ModelStore(validate.path(store, "--store")) if store is not None else ModelStore()
    models.require_writable()
    min_step = load_scenario("nominal").for_plant(nominal.name).min_step
    if judged_on is not None:
        min_step = judged_on.min_step
    plan = TunePlan(
        nominal,
        parsed,
        budget,
        batch,
        url,
        option,
        folder,
        space,
        template,
        models,
        min_step,
        judged_on,
        count,
        seeds_fraction,
    )
    if check_state:
        _check_out(folder, option, url, plan.identity())
        _check_store(plan)
    return plan


def _check_store(plan: TunePlan) -> None:
    """The agents the study stored must be in ``plan.store``: ``best.json`` and ``best-run/`` name the
    tune's store, and a tune resumed with another would point them to a store without its agents."""
    from bench.tune.study import stored_agents
    from controllers.td3.store_keys import parse_label

    missing = []
    for number, label, agent in stored_agents(plan.storage):
        key = parse_label(plan.plant.name, label)
        if not plan.store.holds(key, agent):  # another agent under that label raises
            state = "damaged" if plan.store.directory(key).exists() else "missing"
            missing.append(f"{label} (trial {number}, {state})")
    if not missing:
        return
    shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
    raise ConfigError(
        f"the model store {plan.store.root} does not hold the agents this tune stored: {shown}; resume "
        f"it with the --store that holds them{_recorded_store(plan.out)}, or give another --out"
    )


def _recorded_store(out: Path) -> str:
    """Where ``best.json`` in ``out`` says the tune's agents are, as a parenthesis ("" if it cannot say)."""
    try:
        best = stored.read_json(out / BEST_FILE, what="best candidate")
    except ConfigError:
        return ""
    return f" ({BEST_FILE} says {best.get('store') or 'the default model store'})"


@dataclass(frozen=True)
class TuneResult:
    """What a tune did and found."""

    out: Path
    trials: pd.DataFrame
    """The rows of ``trials.csv``."""
    best: dict[str, Any] | None
    """The content of ``best.json`` (``None`` before any candidate completed)."""
    new: int
    """Candidates completed by this call."""
    seconds: float
    training_seconds: float
    """Of ``seconds``, the time spent training (the rest: Optuna, evaluation, storing, writing)."""
    agent_steps_per_s: float
    """Training rate of this call, agent-steps per second of training time (NaN if it trained nothing)."""
