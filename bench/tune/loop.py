"""The batches of ``bench tune``: ask B candidates, train them as one population, evaluate, tell.

With ``--seeds N`` the population holds each candidate on its N training seeds, B x N agents, and a
candidate is judged on all of its agents (:mod:`bench.tune.seeds`). Each told trial keeps its weights,
metrics, margins and configuration (and, for N > 1, its seeds and each seed's result) in its user
attributes, from which :mod:`bench.tune.outputs` writes the tables.
"""

from __future__ import annotations

import math
import sys
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from bench.tune.judge import RESULT_METRICS, Evaluation
from bench.tune.outputs import write_outputs
from bench.tune.plan import TunePlan
from bench.tune.seeds import per_seed, pool
from bench.tune.study import abandon, completed, set_constraints, trial_value, violation
from bench.workflows.training import store_agent
from common.signals import shielded
from controllers.td3.store_keys import key_of

if TYPE_CHECKING:
    import optuna

    from bench.tune.lease import StudyLease
    from controllers import Controller
    from controllers.td3.agent import AgentConfig
    from controllers.td3.population import PopulationAgent
    from scenarios.episodes import Episode

_RATE_EVERY = 1.0
"""Seconds between updates of the progress bar's rate during a training."""


def evaluate_agent(
    plan: TunePlan, agent: PopulationAgent, loops: Sequence[Episode] | None = None
) -> list[dict[str, Any]]:
    """Run a trained agent and score it (:meth:`bench.tune.judge.Judge.rows` of the plan's judge): its
    metric row on the nominal plant at its test condition, or, in a scenario tune, one per episode of
    the scenario's ``loops`` (drawn there if not given); the judge's ``summarise`` judges them.

    The controller is :class:`controllers.td3.controller.TD3Controller` on the trained model, as
    ``bench run`` and ``bench robust`` evaluate a stored one, without the round trip through the store.
    """
    return plan.judge.rows(_controller(plan, agent), loops)


def _controller(plan: TunePlan, agent: PopulationAgent) -> Controller:
    """The trained agent as a controller designed on the nominal plant."""
    from controllers.td3.controller import TD3Controller

    config = agent.config
    metadata = {
        "agent": config.to_dict(),
        "agent_hash": agent.config_hash,
        "trainer": config.trainer,
        "seed": config.seed,
        "model_sha256": None,
        "steps": agent.steps,
    }
    return TD3Controller(plan.plant, agent.model, f"candidate {agent.config_hash[:8]}", metadata, [])


class TuneBar:
    """The progress bar: trials done, feasible so far, best CE so far, agent-steps/s."""

    def __init__(self, plan: TunePlan, study: optuna.Study, enabled: bool) -> None:
        done = completed(study)
        self.bar = tqdm(
            total=plan.budget,
            initial=min(len(done), plan.budget),
            desc="tune",
            unit="trial",
            disable=not enabled,
            file=sys.stderr,
        )
        self.feasible = sum(1 for t in done if violation(t.user_attrs["margins"]) == 0)
        values = [trial_value(t) for t in done if violation(t.user_attrs["margins"]) == 0]
        self.best = min(values, default=math.nan)
        self.steps, self.since, self.shown = 0, time.perf_counter(), 0.0
        self.rate = math.nan

    def on_steps(self, n: int) -> None:
        """The trainer's callback: ``n`` more agent-steps (the rate is shown once a second)."""
        self.steps += n
        now = time.perf_counter()
        if now - self.shown >= _RATE_EVERY:
            self.shown = now
            self.rate = self.steps / max(now - self.since, 1e-9)
            self._show()

    def batch_done(self, n: int) -> None:
        """A batch of ``n`` agent-steps finished elsewhere (a Ray worker): the rate is that of the
        finished batches since :attr:`since`, shown at once."""
        self.steps += n
        self.rate = self.steps / max(time.perf_counter() - self.since, 1e-9)
        self._show()

    def told(self, evaluation: Evaluation) -> None:
        """One more trial done."""
        if violation(evaluation.margins) == 0:
            self.feasible += 1
            self.best = evaluation.value if math.isnan(self.best) else min(self.best, evaluation.value)
        self.bar.update(1)
        self._show()

    def _show(self) -> None:
        best = f"{self.best:.4g}" if math.isfinite(self.best) else "-"
        rate = f"{self.rate:.0f}" if math.isfinite(self.rate) else "-"
        self.bar.set_postfix_str(f"feasible {self.feasible}, best CE {best}, {rate} agent-steps/s")


def _best_so_far(study: optuna.Study) -> tuple[float, float]:
    ranks = [(violation(t.user_attrs["margins"]), trial_value(t)) for t in completed(study)]
    return min(ranks, default=(math.inf, math.inf))


@dataclass(frozen=True)
class Work:
    """What the batches of one call did."""

    candidates: int
    """Candidates completed."""
    agent_steps: int
    """Environment steps trained, summed over the agents."""
    training_seconds: float
    """Wall time of the :func:`~controllers.td3.population.train_population` calls (building the
    models, training, exporting them); with Ray, of the whole loop, whose batches overlap
    (:func:`bench.tune.ray_batches.run_ray_batches`)."""


def run_batches(
    plan: TunePlan,
    study: optuna.Study,
    lease: StudyLease,
    *,
    progress: bool,
    command: str,
) -> Work:
    """Run batches until the study holds ``plan.budget`` completed trials, one after another here, with
    the study's ``lease`` held (renewed before every ask and tell). On Ray workers the loop is
    :func:`bench.tune.ray_batches.run_ray_batches`; :func:`bench.tune.run.run_tune` chooses."""
    bar = TuneBar(plan, study, progress)
    work = Work(0, 0, 0.0)
    try:
        while (done := len(completed(study))) < plan.budget:
            size = min(plan.batch, plan.budget - done)
            seconds = _batch(plan, study, lease, size, bar, command)
            work = Work(
                work.candidates + size,
                work.agent_steps + size * plan.seeds * plan.template.total_steps,
                work.training_seconds + seconds,
            )
    finally:
        bar.bar.close()
    return work


@dataclass(frozen=True)
class BatchResult:
    """What training and evaluating one batch gives (:func:`train_and_evaluate`)."""

    agents: list[PopulationAgent]
    """The trained agents, in the order of the configurations: candidate-major, agent ``i N + j`` is
    candidate ``i`` on its ``j``-th training seed (``N = plan.seeds``)."""
    results: list[Evaluation]
    """Each candidate's evaluation (what is told): its agent's, or with several seeds its agents'
    pooled (:func:`bench.tune.seeds.pool`)."""
    training_seconds: float
    """Wall time of the training (building the models, training, exporting them)."""
    runs: list[Evaluation]
    """Each agent's own evaluation, in the order of :attr:`agents`."""

    def of(self, i: int) -> tuple[list[PopulationAgent], list[Evaluation]]:
        """Candidate ``i``'s agents and their own evaluations, in seed order."""
        n = len(self.agents) // len(self.results)
        return self.agents[i * n : (i + 1) * n], self.runs[i * n : (i + 1) * n]


def train_and_evaluate(
    plan: TunePlan, configs: Sequence[AgentConfig], on_steps: typing.Callable[[int], None] | None = None
) -> BatchResult:
    """Train ``configs`` (candidate-major, ``plan.seeds`` per candidate: :func:`ask_batch`'s) together as
    one population and evaluate every agent (:func:`evaluate_agent`), then every candidate on its seeds.

    Touches neither the study nor the store: the part of a batch that may run anywhere (a Ray worker).
    The thread count of the evaluation is the template's (it can change the bits); the caller's is
    restored.
    """
    import torch

    from controllers.td3.population import train_population

    threads = torch.get_num_threads()
    try:
        start = time.perf_counter()
        agents = train_population(list(configs), on_steps=on_steps)
        training = time.perf_counter() - start
        torch.set_num_threads(plan.template.threads)
        loops = plan.judge.loops()  # drawn once: every candidate runs the same episodes
        rows = [evaluate_agent(plan, agent, loops) for agent in agents]
    finally:
        torch.set_num_threads(threads)
    runs = [plan.judge.summarise(r) for r in rows]
    n = plan.seeds
    if n == 1:
        return BatchResult(agents, runs, training, runs)
    seeds = plan.training_seeds
    results = [pool(plan.judge, seeds, rows[i : i + n], plan.fraction) for i in range(0, len(rows), n)]
    return BatchResult(agents, results, training, runs)


def ask_batch(
    plan: TunePlan, study: optuna.Study, lease: StudyLease, size: int
) -> tuple[list[optuna.Trial], list[AgentConfig]]:
    """Ask the study for ``size`` trials and suggest their parameters; returns the trials and the
    candidates' configurations. On failure the trials asked so far are abandoned (see :func:`tell_batch`).
    The lease is renewed first (:meth:`~bench.tune.lease.StudyLease.require`)."""
    lease.require()
    trials: list[optuna.Trial] = []
    try:
        for _ in range(size):
            trials.append(study.ask())
            plan.space.suggest(trials[-1])
        return trials, [c for t in trials for c in plan.candidates(plan.space.weights(t.params))]
    except BaseException:
        with shielded():
            abandon(study, [t.number for t in trials], [t.params for t in trials])
        raise


def tell_batch(
    plan: TunePlan,
    study: optuna.Study,
    lease: StudyLease,
    trials: Sequence[optuna.Trial],
    batch: BatchResult,
    bar: TuneBar,
    command: str,
    told: set[int],
) -> None:
    """Store a new best, record and tell every trial of a trained batch (adding each to ``told``), the
    lease renewed first (:meth:`~bench.tune.lease.StudyLease.require`), then rewrite ``trials.csv``
    and ``best.json`` (:func:`bench.tune.write_outputs`, atomically), so that an interrupted tune
    leaves the outputs of every batch it told."""
    lease.require()
    labels = _store_new_best(plan, study, trials, batch, command)
    for i, (trial, result) in enumerate(zip(trials, batch.results, strict=True)):
        _record(trial, plan, *batch.of(i), result, labels.get(i, []))
        study.tell(trial, result.value)
        told.add(trial.number)
        bar.told(result)
    write_outputs(plan, study)


def abandon_untold(
    study: optuna.Study, lease: StudyLease, trials: Sequence[optuna.Trial], told: set[int]
) -> None:
    """Mark the trials not in ``told`` FAIL and enqueue their candidates again (shielded from signals);
    nothing where the lease was lost: the study's new driver has recovered them."""
    if not lease.held:
        return
    with shielded():
        left = [t for t in trials if t.number not in told]
        abandon(study, [t.number for t in left], [t.params for t in left])


def _batch(
    plan: TunePlan, study: optuna.Study, lease: StudyLease, size: int, bar: TuneBar, command: str
) -> float:
    """One batch: ask, train as one population, evaluate, store a new best, tell; returns the training
    time. A trial not told when something stops the batch is marked FAIL and its candidate enqueued
    (asked again)."""
    trials, configs = ask_batch(plan, study, lease, size)
    told: set[int] = set()
    try:
        bar.since, bar.steps = time.perf_counter(), 0
        batch = train_and_evaluate(plan, configs, on_steps=bar.on_steps)
        tell_batch(plan, study, lease, trials, batch, bar, command, told)
    except BaseException:
        abandon_untold(study, lease, trials, told)
        raise
    return batch.training_seconds


def _record(
    trial: optuna.Trial,
    plan: TunePlan,
    agents: Sequence[PopulationAgent],
    runs: Sequence[Evaluation],
    result: Evaluation,
    labels: Sequence[str],
) -> None:
    """Keep a trial's result in its user attributes: its weights, metrics, margins, its (first seed's)
    agent, the ``label`` of its stored agent; with several seeds also ``seeds``, ``labels`` (one per
    seed) and ``per_seed`` (:func:`bench.tune.seeds.per_seed`)."""
    agent = agents[0]
    trial.set_user_attr("weights", plan.space.weights(trial.params))
    trial.set_user_attr("metrics", {k: result.metrics[k] for k in (*RESULT_METRICS, "notes")})
    trial.set_user_attr("margins", result.margins)
    trial.set_user_attr("agent_hash", agent.config_hash)
    trial.set_user_attr("agent", agent.config.to_dict())
    if result.scenario is not None:
        trial.set_user_attr("scenario", result.scenario)
    if labels:
        trial.set_user_attr("label", labels[0])
    if plan.seeds > 1:
        trial.set_user_attr("seeds", [a.config.seed for a in agents])
        trial.set_user_attr("per_seed", per_seed(agents, runs))
        if labels:
            trial.set_user_attr("labels", list(labels))
    set_constraints(trial, result.margins)


def _store_new_best(
    plan: TunePlan,
    study: optuna.Study,
    trials: Sequence[optuna.Trial],
    batch: BatchResult,
    command: str,
) -> dict[int, list[str]]:
    """Store the batch's best candidate if it beats every completed trial (before the batch is told,
    so that its trial records the labels): its agent on every training seed, each under its label
    ``<design name>/population-seed<S>``. Returns ``{candidate index: labels}`` (empty if none)."""
    results = batch.results
    i = min(range(len(results)), key=lambda k: results[k].rank)
    if results[i].rank >= _best_so_far(study):
        return {}
    labels = []
    for agent in batch.of(i)[0]:
        key = key_of(agent.config, plan.design_name(trials[i].number))
        store_agent(plan.store, key, agent, command=command)
        labels.append(key.label)
    return {i: labels}
