"""The batches of ``bench tune``: ask B candidates, train them as one population, evaluate, tell.

Each told trial keeps its weights, metrics, margins and configuration in its user attributes, from
which :mod:`bench.tune.outputs` writes the tables.
"""

from __future__ import annotations

import math
import sys
import time
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from tqdm import tqdm

from bench.training import store_agent
from bench.tune.judge import RESULT_METRICS, Evaluation
from bench.tune.outputs import write_outputs
from bench.tune.plan import TunePlan
from bench.tune.study import abandon, completed, set_constraints, trial_value, violation
from common.signals import shielded
from controllers.td3.store import key_of

if TYPE_CHECKING:
    import optuna

    from bench.executors import TuneExecutor
    from bench.grid import Loop
    from bench.tune.lease import StudyLease
    from controllers import Controller
    from controllers.td3.agent import AgentConfig
    from controllers.td3.population import PopulationAgent

_RATE_EVERY = 1.0
"""Seconds between updates of the progress bar's rate during a training."""


def evaluate_agent(plan: TunePlan, agent: PopulationAgent, loops: Sequence[Loop] | None = None) -> Evaluation:
    """Judge a trained agent (:meth:`bench.tune.judge.Judge.judge` of the plan's judge): on the nominal
    plant at its test condition, or, in a scenario tune, on the scenario's episodes ``loops`` (drawn
    there if not given).

    The controller is :class:`controllers.td3.controller.TD3Controller` on the trained model, as
    ``bench run`` and ``bench robust`` evaluate a stored one, without the round trip through the store.
    """
    return plan.judge.judge(_controller(plan, agent), loops)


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


class _Bar:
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
    executor: TuneExecutor | None = None,
) -> Work:
    """Run batches until the study holds ``plan.budget`` completed trials: one after another here, or
    up to ``executor.workers`` at once on Ray workers (:func:`bench.tune.ray_batches.run_ray_batches`), with
    the study's ``lease`` held (renewed before every ask and tell)."""
    bar = _Bar(plan, study, progress)
    if executor is not None and executor.kind == "ray":
        from bench.tune.ray_batches import run_ray_batches

        try:
            return run_ray_batches(plan, study, lease, bar, command, executor)
        finally:
            bar.bar.close()
    work = Work(0, 0, 0.0)
    try:
        while (done := len(completed(study))) < plan.budget:
            size = min(plan.batch, plan.budget - done)
            seconds = _batch(plan, study, lease, size, bar, command)
            work = Work(
                work.candidates + size,
                work.agent_steps + size * plan.template.total_steps,
                work.training_seconds + seconds,
            )
    finally:
        bar.bar.close()
    return work


@dataclass(frozen=True)
class BatchResult:
    """What training and evaluating one batch gives (:func:`train_and_evaluate`)."""

    agents: list[PopulationAgent]
    """The trained agents, in the order of the configurations."""
    results: list[Evaluation]
    """Each agent's evaluation, in the same order."""
    training_seconds: float
    """Wall time of the training (building the models, training, exporting them)."""


def train_and_evaluate(
    plan: TunePlan, configs: Sequence[AgentConfig], on_steps: typing.Callable[[int], None] | None = None
) -> BatchResult:
    """Train ``configs`` together as one population and evaluate every agent (:func:`evaluate_agent`).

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
        results = [evaluate_agent(plan, agent, loops) for agent in agents]
    finally:
        torch.set_num_threads(threads)
    return BatchResult(agents, results, training)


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
        return trials, [plan.candidate(plan.space.weights(t.params)) for t in trials]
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
    bar: _Bar,
    command: str,
    told: set[int],
) -> None:
    """Store a new best, record and tell every trial of a trained batch (adding each to ``told``), the
    lease renewed first (:meth:`~bench.tune.lease.StudyLease.require`), then rewrite ``trials.csv``
    and ``best.json`` (:func:`bench.tune.write_outputs`, atomically), so that an interrupted tune
    leaves the outputs of every batch it told."""
    lease.require()
    _store_new_best(plan, study, trials, batch.agents, batch.results, command)
    for trial, agent, result in zip(trials, batch.agents, batch.results, strict=True):
        _record(trial, plan, agent, result)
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
    plan: TunePlan, study: optuna.Study, lease: StudyLease, size: int, bar: _Bar, command: str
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


def _record(trial: optuna.Trial, plan: TunePlan, agent: PopulationAgent, result: Evaluation) -> None:
    trial.set_user_attr("weights", plan.space.weights(trial.params))
    trial.set_user_attr("metrics", {k: result.metrics[k] for k in (*RESULT_METRICS, "notes")})
    trial.set_user_attr("margins", result.margins)
    trial.set_user_attr("agent_hash", agent.config_hash)
    trial.set_user_attr("agent", agent.config.to_dict())
    if result.scenario is not None:
        trial.set_user_attr("scenario", result.scenario)
    set_constraints(trial, result.margins)


def _store_new_best(
    plan: TunePlan,
    study: optuna.Study,
    trials: Sequence[optuna.Trial],
    agents: Sequence[PopulationAgent],
    results: Sequence[Evaluation],
    command: str,
) -> None:
    """Store the batch's best agent if it beats every completed trial (before the batch is told, so
    that its trial records the label)."""
    i = min(range(len(results)), key=lambda k: results[k].rank)
    if results[i].rank >= _best_so_far(study):
        return
    key = key_of(agents[i].config, plan.design_name(trials[i].number))
    store_agent(plan.store, key, agents[i], command=command)
    trials[i].set_user_attr("label", key.label)
