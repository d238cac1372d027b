"""``bench tune``: reward weights found from a design specification, with Optuna.

The paper names its open problem: "a mapping between the performance parameters and the reward
parameters to directly achieve the control system design specifications". A tune searches that
mapping for one plant and one specification (:func:`bench.spec.parse_spec`, e.g.
``"Tr<=0.35,O<=2,SSE<=0.5"``):

1. Optuna asks for a batch of B candidates (K, lambda1, lambda2, w1, w2; the space is
   :mod:`bench.tune_study`'s);
2. the B candidates are trained together as one population
   (:func:`controllers.td3.population.train_population`), each an
   :class:`~controllers.td3.agent.AgentConfig` of the documented defaults
   (:func:`~controllers.td3.agent.default_config`) that differs from the others in its reward only:
   the same episode rule (the plant's paper preset's where it has one), hyperparameters, training
   length and seed, so the batch is one group and its agents start from the same initial weights;
3. each agent runs through the harness (:func:`bench.harness.simulate`) on the nominal plant at its
   test condition (``x0`` to ``y_ref``, one training episode long), is scored by
   :func:`bench.metrics.evaluate` and judged by the spec's margins (:meth:`bench.spec.Spec.margins`);
   with ``--scenario S`` it runs instead on the episodes of ``S`` that ``bench robust`` draws from
   ``--seed``, and is feasible when at least ``--fraction`` of them meet the spec
   (:mod:`bench.tune_scenario`: the constraints, the metrics and the objective of that case);
4. the margins become the trial's Optuna constraints (feasible when every margin <= 0), the
   objective is the control effort ``CE_abs``, and the trials are told.

Why minimise ``CE_abs`` among the feasible: the specification says what the response must do, and
of the agents that do it the one that spends least input is the better design (the paper reports CE
beside every entry for that reason). One objective keeps TPE with constraints simple: the feasible
trials are ranked by one number, the infeasible ones by their total violation. Why TPE: it reads
the constraints of every trial, it proposes a whole batch through ask/tell (with ``constant_liar``,
the pending candidates of a batch are kept apart), and one proposal costs milliseconds; a Gaussian
process sampler costs much more per trial and gains little when every trial is a noisy training.

Outputs in ``out`` (the study's SQLite file ``study.db`` is the resume state, unless ``--storage``
names another database): ``tune.json`` (the tune's identity and storage), ``trials.csv`` (one row per
trial: number, state, the weights, metrics, margins, total violation, feasible, agent hash and, for
the trials that were best when they were found, the label of their stored agent) and ``best.json``
(the best feasible candidate, lowest CE; where none is feasible, the one of least total violation,
with ``"met": false``), both rewritten atomically after every batch. When the study holds its budget,
:func:`finish` writes ``importances.csv`` (PED-ANOVA, or ``importances.txt`` saying why not),
``best-run/`` (the best agent beside pid, place, lqr and mpc: best.json's ``bench run``), for a scenario
tune ``best-robust/`` (the same on the scenario's episodes: best.json's ``bench robust``) and the report
(``report.md``, ``report.html``); rerunning a finished tune's command does only these. Each candidate
that is the best so far when its batch ends is put in the model store at once (``tune-<spec>-<id>-t<trial>/
population-seed<S>``), so an interrupted tune loses at most its running batch.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.config import apply_plant_overrides
from bench.executors import TuneExecutor, tune_executor
from bench.spec import Spec, parse_spec
from bench.training import TrainingChanges, parse_changes
from bench.tune_scenario import TuneScenario, resolve_scenario
from bench.tune_storage import DB_FILE, check_storage, storage_url
from bench.tune_study import SearchSpace, refusal
from common import stored, validate
from common.atomic import directory_lock, make_directories, require_fresh, write_atomic, write_json
from common.errors import ConfigError
from common.limits import MAX_POPULATION, MAX_TRAIN_STEPS
from controllers.td3.agent import DEFAULT_TOTAL_STEPS, AgentConfig, default_config, default_episode_steps
from controllers.td3.presets import default_preset
from controllers.td3.settings import require_learning
from controllers.td3.store import ModelStore
from plants import Plant, make_plant

if TYPE_CHECKING:
    import optuna


MAX_BUDGET = 10_000
"""Candidates of one tune (``--budget``): every one is a training."""
OBJECTIVE = "CE_abs"
"""The metric minimised among the feasible candidates."""
TUNE_FILE, TRIALS_FILE, BEST_FILE = "tune.json", "trials.csv", "best.json"
RESULT_METRICS = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE", "sat_frac")
"""The metric columns of ``trials.csv`` (those a spec may bound, :data:`bench.spec.METRICS`)."""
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
    """``--scenario``: the candidates are judged on its episodes (:mod:`bench.tune_scenario`);
    ``None``: on the nominal plant at its test condition."""

    @property
    def horizon(self) -> int:
        """Closed-loop samples of the evaluation: one training episode."""
        return self.template.episode.episode_steps

    def candidate(self, weights: Mapping[str, float]) -> AgentConfig:
        """The configuration of the candidate with these K and weights."""
        from controllers.td3.env import RewardWeights

        return dataclasses.replace(self.template, reward=RewardWeights(**weights))

    def identity(self) -> dict[str, Any]:
        """What the study's candidates are (compared on resume, :func:`bench.tune_study.open_study`)."""
        from bench.tune_study import FORMAT

        agent = self.template.to_dict()
        agent.pop("reward")
        evaluation = {"horizon": self.horizon, "min_step": self.min_step, "x0": list(self.plant.x0)}
        if self.scenario is not None:  # a nominal tune's identity is the one it always was
            evaluation |= self.scenario.identity()
        return {
            "format": FORMAT,
            "spec": self.spec.text,
            "objective": OBJECTIVE,
            "space": self.space.to_dict(),
            "agent": agent,
            "evaluation": evaluation,
        }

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


def _parse_overrides(overrides: Sequence[str]) -> TrainingChanges:
    """``--set``: :func:`bench.training.parse_changes`, a pinned reward parameter in ``reward``."""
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
    )


def _trained_under(template: AgentConfig, plant: Plant, scenario: str) -> AgentConfig:
    """The template trained under ``scenario`` (``--train-scenario``, as ``bench train --scenario``:
    :attr:`~controllers.td3.agent.AgentConfig.scenario`); refused where the plant cannot draw it."""
    from bench.scenario import load_scenario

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
    if found.get("storage") != option:
        where = found.get("storage") or f"{DB_FILE} in {out}"
        asked = option or f"{DB_FILE} in {out}"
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
) -> TunePlan:
    """Validate a tune (see :func:`tune`); nothing is written.

    Raises
    ------
    ConfigError
        On a malformed spec (listing the valid metrics), a budget outside ``[1, MAX_BUDGET]``, a batch
        outside ``[1, MAX_POPULATION]``, an unknown plant or setting, every parameter pinned, a
        training too short to learn, an output folder that is not this tune's, a storage or model
        store that cannot be written, or a model store without the agents the study stored
        (:func:`_check_store`); an unknown scenario (listing the valid ones), ``episodes``
        outside ``[1, MAX_EPISODES]``, ``fraction`` outside ``(0, 1]``, or either without a scenario.
    """
    from bench.scenario import load_scenario

    parsed = parse_spec(spec)
    budget = validate.integer(budget, "--budget", low=1, high=MAX_BUDGET)
    batch = validate.integer(batch, "--batch", low=1, high=MAX_POPULATION)
    seed = validate.seed(seed, "--seed")
    threads = validate.threads(threads, "--threads")
    if steps_per_candidate is not None:
        steps_per_candidate = validate.integer(steps_per_candidate, "--steps", low=1, high=MAX_TRAIN_STEPS)
    changes = _parse_overrides(overrides)
    space = SearchSpace(changes.reward)
    if not space.free:
        raise ConfigError("every parameter is pinned with --set: nothing to search (bench train trains it)")
    nominal = apply_plant_overrides(make_plant(plant), changes.plant)
    template = _template(nominal, changes, steps_per_candidate, seed, threads)
    from controllers.td3.population import check_replay

    check_replay(batch, template.hyper.buffer_size)  # before the folder and the study exist
    if train_scenario is not None:
        template = _trained_under(template, nominal, train_scenario)
    judged_on = resolve_scenario(scenario, episodes, fraction, nominal, template.episode.episode_steps, seed)
    folder = (
        validate.path(out, "--out") if out is not None else Path("runs", "tune", plant, spec_slug(parsed))
    )
    option = None if storage is None else validate.text(storage, "--storage")
    url = storage_url(option, folder)
    check_storage(url)
    models = ModelStore(validate.path(store, "--store")) if store is not None else ModelStore()
    models.require_writable()
    min_step = load_scenario("nominal").for_plant(nominal.name).min_step
    if judged_on is not None:
        min_step = judged_on.min_step
    plan = TunePlan(
        nominal, parsed, budget, batch, url, option, folder, space, template, models, min_step, judged_on
    )
    _check_out(folder, option, url, plan.identity())
    _check_store(plan)
    return plan


def _check_store(plan: TunePlan) -> None:
    """The agents the study stored must be in ``plan.store``: ``best.json`` and ``best-run/`` name the
    tune's store, and a tune resumed with another would point them to a store without its agents."""
    from bench.tune_study import stored_agents
    from controllers.td3.store import parse_label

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


def tune(
    plant: str,
    spec: str,
    budget: int = 64,
    batch: int = 16,
    storage: str | None = None,
    seed: int = 0,
    out: Path | str | None = None,
    overrides: Sequence[str] = (),
    steps_per_candidate: int | None = None,
    progress: bool = False,
    *,
    threads: int = 1,
    store: Path | str | None = None,
    command: str = API_COMMAND,
    executor: str = "local",
    address: str | None = None,
    workers: int | None = None,
    scenario: str | None = None,
    episodes: object = None,
    fraction: object = None,
    train_scenario: str | None = None,
) -> TuneResult:
    """Search K and the reward weights of eq. (5) for agents that meet ``spec`` on ``plant``.

    Parameters
    ----------
    plant : str
        A registered plant.
    spec : str
        The specification, e.g. ``"Tr<=0.35,O<=2,SSE<=0.5"`` (:func:`bench.spec.parse_spec`).
    budget, batch : int
        Candidates to complete in the study, and candidates per population (the last batch may be
        smaller). Rerunning with a larger budget resumes the study.
    storage : str, optional
        SQLAlchemy URL of the study's database (``sqlite:///...``, ``postgresql://...``); default a
        SQLite file ``study.db`` in ``out``.
    seed : int
        Training seed of every candidate, and the sampler's seed.
    out : path, optional
        Output folder (default ``runs/tune/<plant>/<spec>``); rerunning into it resumes.
    overrides : sequence of str
        ``--set``: pin a parameter (``K=4``, ``lambda1=0``), ``episode.steps=N``, a TD3 hyperparameter
        (``learning_starts=500``), or the plant (``plant.<field or parameter>=...``).
    steps_per_candidate : int, optional
        Training steps per candidate (default: the paper's budget for the plant, else 150 000).
    progress : bool
        A progress bar on stderr: trials done, feasible so far, best CE so far, agent-steps/s.
    threads : int
        Torch threads (recorded in every configuration: the count changes the bits).
    store : path, optional
        Model store of the best agents (default: ``$BENCH_MODEL_STORE``, else the user store).
    command : str
        Recorded in the stored agents' provenance.
    executor, address, workers
        Where the batches run (:func:`bench.executors.tune_executor`): ``local`` (one after another
        here) or ``ray`` (up to ``workers`` at once on the Ray cluster at ``address``, else a local Ray
        instance of ``workers * threads`` CPUs; :mod:`bench.tune_ray`). Not part of the tune's identity.
    scenario : str, optional
        Judge every candidate on the episodes of this scenario (a library name or a ``.toml`` path,
        as ``bench robust --scenario``) instead of the nominal test condition; the episodes are drawn
        from ``seed`` (:mod:`bench.tune_scenario`).
    episodes : int, optional
        Episodes of ``scenario`` per candidate (default 20).
    fraction : float, optional
        Share of the judged episodes that must meet the spec, in ``(0, 1]`` (default 0.9).
    train_scenario : str, optional
        Train the candidates under this scenario (``bench train --scenario``); default the nominal plant.

    Raises
    ------
    ConfigError
        On bad input (:func:`resolve_tune`) or a storage holding a study of another tune.
    """
    where = tune_executor(executor, address, workers, threads=threads)
    plan = resolve_tune(
        plant,
        spec,
        budget=budget,
        batch=batch,
        storage=storage,
        seed=seed,
        out=out,
        overrides=overrides,
        steps_per_candidate=steps_per_candidate,
        threads=threads,
        store=store,
        scenario=scenario,
        episodes=episodes,
        fraction=fraction,
        train_scenario=train_scenario,
    )
    return run_tune(plan, progress=progress, command=command, executor=where)


def run_tune(
    plan: TunePlan,
    *,
    progress: bool = False,
    command: str = API_COMMAND,
    executor: TuneExecutor | None = None,
) -> TuneResult:
    """Run (or resume) the tune of ``plan`` until its study holds ``plan.budget`` completed trials
    (on ``executor``; default: here, one batch after another). The call drives the study alone
    (:func:`bench.tune_study.held_study`): a study that another tune drives is refused."""
    from bench.tune_study import held_study, quiet_optuna

    quiet_optuna()
    where = executor if executor is not None else TuneExecutor()
    start = time.perf_counter()
    # Ray is connected to (or started) before anything is written: an address that does not answer
    # leaves the output folder as it was
    with where.session(plan.template.threads):
        created = not plan.out.exists()
        make_directories(plan.out)
        with directory_lock(plan.out), contextlib.ExitStack() as held:
            try:
                study, lease = held.enter_context(
                    held_study(plan.storage, plan.out, plan.identity(), plan.template.seed)
                )
            except ConfigError:
                if created:
                    shutil.rmtree(plan.out, ignore_errors=True)
                raise
            if not (plan.out / TUNE_FILE).exists():
                record = {"identity": plan.identity(), "storage": plan.storage_option}
                write_json(plan.out / TUNE_FILE, record)
            from bench.tune_loop import run_batches

            work = run_batches(plan, study, lease, progress=progress, command=command, executor=where)
            trials, best = write_outputs(plan, study)
            finish(plan, study, best)
    seconds, training = time.perf_counter() - start, work.training_seconds
    rate = work.agent_steps / training if training > 0 else math.nan
    return TuneResult(plan.out, trials, best, work.candidates, seconds, training, rate)


def write_outputs(plan: TunePlan, study: optuna.Study) -> tuple[pd.DataFrame, dict[str, Any] | None]:
    """Write ``trials.csv`` and ``best.json`` (atomically) from the study."""
    from bench.tune_outputs import best_record, trials_table

    table = trials_table(plan, study)
    write_atomic(plan.out / TRIALS_FILE, table.to_csv(index=False))
    best = best_record(plan, study)
    if best is not None:
        write_json(plan.out / BEST_FILE, best)
    return table, best


def finish(plan: TunePlan, study: optuna.Study, best: Mapping[str, Any] | None) -> None:
    """The finishing steps of a tune whose study holds its budget: ``importances.csv`` (or
    ``importances.txt``, why not), ``best-run/`` (best.json's ``bench run``), for a scenario tune
    ``best-robust/`` (best.json's ``bench robust``), and the report
    (``report.md``, ``report.html``, ``figures/``: :func:`reports.render_tune`). Rerunning the command
    of a finished tune does only these."""
    import reports
    from bench.tune_outputs import write_best_run, write_importances

    write_importances(plan, study)
    write_best_run(plan, best)
    if plan.scenario is not None:
        from bench.tune_scenario import write_best_robust

        write_best_robust(plan.out, best)
    reports.render_tune(plan.out)
