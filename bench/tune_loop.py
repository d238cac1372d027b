"""The batches of ``bench tune``: ask B candidates, train them as one population, evaluate, tell.

Also the tables a study gives (:func:`trials_table`, :func:`best_record`), read back from the trials'
user attributes, where each completed trial keeps its weights, metrics, margins and configuration.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import pandas as pd
from tqdm import tqdm

from bench.harness import simulate
from bench.metrics import evaluate
from bench.spec import SETTLED
from bench.training import store_agent
from bench.tune import OBJECTIVE, RESULT_METRICS, TunePlan
from bench.tune_study import PARAMETERS, abandon, set_constraints, violation
from common.signals import shielded
from controllers.td3.store import key_of

if TYPE_CHECKING:
    import optuna

    from bench.executors import TuneExecutor
    from bench.grid import Loop
    from controllers import Controller
    from controllers.td3.agent import AgentConfig
    from controllers.td3.population import PopulationAgent

_RATE_EVERY = 1.0
"""Seconds between updates of the progress bar's rate during a training."""


@dataclass(frozen=True)
class Evaluation:
    """One candidate's result on the nominal test condition, or on a scenario's episodes."""

    metrics: dict[str, Any]
    """The row of :func:`bench.metrics.evaluate` (``metrics.csv``'s columns); under a scenario the
    means over the judged episodes (:class:`bench.tune_scenario.Judged`)."""
    margins: dict[str, float]
    """:meth:`bench.spec.Spec.margins` of that row; under a scenario
    :func:`bench.tune_scenario.scenario_margins`."""
    scenario: dict[str, Any] | None = None
    """Under a scenario: ``success`` (share of the judged episodes meeting the spec), ``judged``
    (episodes judged) and ``verdicts`` (per episode 1, 0 or ``None``); ``None`` for a nominal tune."""

    @property
    def value(self) -> float:
        """The objective: ``CE_abs``, or ``inf`` where it is undefined (a stopped episode)."""
        ce = float(self.metrics[OBJECTIVE])
        return ce if math.isfinite(ce) else math.inf

    @property
    def rank(self) -> tuple[float, float]:
        """Sort key of "better": less total violation, then less effort."""
        return violation(self.margins), self.value


def evaluate_agent(plan: TunePlan, agent: PopulationAgent, loops: Sequence[Loop] | None = None) -> Evaluation:
    """Run a trained agent through the harness on the nominal plant at its test condition, or, in a
    scenario tune, on the scenario's episodes ``loops`` (:func:`bench.tune_scenario.scenario_loops`,
    drawn here if not given) through the robust runner, judged there.

    The controller is :class:`controllers.td3.controller.TD3Controller` on the trained model, as
    ``bench run`` and ``bench robust`` evaluate a stored one, without the round trip through the store.
    """
    controller = _controller(plan, agent)
    if plan.scenario is not None:
        from bench.tune_scenario import episode_rows, judge_episodes, scenario_loops

        if loops is None:
            loops = scenario_loops(plan.scenario, plan.plant, plan.horizon, plan.template.seed)
        rows = episode_rows(controller, loops, plan.plant, plan.horizon, plan.min_step)
        judged = judge_episodes(plan.spec, rows, plan.scenario.fraction, RESULT_METRICS)
        found = {"success": judged.success, "judged": judged.judged, "verdicts": list(judged.verdicts)}
        return Evaluation(judged.metrics, judged.margins, found)
    traj = simulate(plan.plant, controller, plan.horizon)
    angle = plan.plant.angle_outputs[0]
    row = dataclasses.asdict(evaluate(traj, plan.plant.name, angle=angle, min_step=plan.min_step))
    return Evaluation(row, plan.spec.margins(row))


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
    controller = TD3Controller(plan.plant, agent.model, f"candidate {agent.config_hash[:8]}", metadata, [])
    # TD3Controller declares ``design`` a dict where the protocol says Mapping (an invariant attribute).
    return typing.cast("Controller", controller)


class _Bar:
    """The progress bar: trials done, feasible so far, best CE so far, agent-steps/s."""

    def __init__(self, plan: TunePlan, study: optuna.Study, enabled: bool) -> None:
        done = _completed(study)
        self.bar = tqdm(
            total=plan.budget,
            initial=min(len(done), plan.budget),
            desc="tune",
            unit="trial",
            disable=not enabled,
            file=sys.stderr,
        )
        self.feasible = sum(1 for t in done if violation(t.user_attrs["margins"]) == 0)
        values = [_value(t) for t in done if violation(t.user_attrs["margins"]) == 0]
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


def _value(trial: optuna.trial.FrozenTrial) -> float:
    """A completed trial's objective value (``inf`` stands for an undefined effort)."""
    return math.inf if trial.value is None else float(trial.value)


def _completed(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def _best_so_far(study: optuna.Study) -> tuple[float, float]:
    ranks = [(violation(t.user_attrs["margins"]), _value(t)) for t in _completed(study)]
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
    (:func:`bench.tune_ray.run_ray_batches`)."""


def run_batches(
    plan: TunePlan, study: optuna.Study, *, progress: bool, command: str, executor: TuneExecutor | None = None
) -> Work:
    """Run batches until the study holds ``plan.budget`` completed trials: one after another here, or
    up to ``executor.workers`` at once on Ray workers (:func:`bench.tune_ray.run_ray_batches`)."""
    bar = _Bar(plan, study, progress)
    if executor is not None and executor.kind == "ray":
        from bench.tune_ray import run_ray_batches

        try:
            return run_ray_batches(plan, study, bar, command, executor)
        finally:
            bar.bar.close()
    work = Work(0, 0, 0.0)
    try:
        while (done := len(_completed(study))) < plan.budget:
            size = min(plan.batch, plan.budget - done)
            seconds = _batch(plan, study, size, bar, command)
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
        loops = None
        if plan.scenario is not None:  # drawn once: every candidate runs the same episodes
            from bench.tune_scenario import scenario_loops

            loops = scenario_loops(plan.scenario, plan.plant, plan.horizon, plan.template.seed)
        results = [evaluate_agent(plan, agent, loops) for agent in agents]
    finally:
        torch.set_num_threads(threads)
    return BatchResult(agents, results, training)


def ask_batch(plan: TunePlan, study: optuna.Study, size: int) -> tuple[list[optuna.Trial], list[AgentConfig]]:
    """Ask the study for ``size`` trials and suggest their parameters; returns the trials and the
    candidates' configurations. On failure the trials asked so far are abandoned (see :func:`tell_batch`)."""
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
    trials: Sequence[optuna.Trial],
    batch: BatchResult,
    bar: _Bar,
    command: str,
    told: set[int],
) -> None:
    """Store a new best, record and tell every trial of a trained batch (adding each to ``told``)."""
    _store_new_best(plan, study, trials, batch.agents, batch.results, command)
    for trial, agent, result in zip(trials, batch.agents, batch.results, strict=True):
        _record(trial, plan, agent, result)
        study.tell(trial, result.value)
        told.add(trial.number)
        bar.told(result)


def abandon_untold(study: optuna.Study, trials: Sequence[optuna.Trial], told: set[int]) -> None:
    """Mark the trials not in ``told`` FAIL and enqueue their candidates again (shielded from signals)."""
    with shielded():
        left = [t for t in trials if t.number not in told]
        abandon(study, [t.number for t in left], [t.params for t in left])


def _batch(plan: TunePlan, study: optuna.Study, size: int, bar: _Bar, command: str) -> float:
    """One batch: ask, train as one population, evaluate, store a new best, tell; returns the training
    time. A trial not told when something stops the batch is marked FAIL and its candidate enqueued
    (asked again)."""
    trials, configs = ask_batch(plan, study, size)
    told: set[int] = set()
    try:
        bar.since, bar.steps = time.perf_counter(), 0
        batch = train_and_evaluate(plan, configs, on_steps=bar.on_steps)
        tell_batch(plan, study, trials, batch, bar, command, told)
    except BaseException:
        abandon_untold(study, trials, told)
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


def _finite(value: Any) -> Any:
    """JSON has no infinity or NaN: ``None`` in their place."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    return value


def trials_table(plan: TunePlan, study: optuna.Study) -> pd.DataFrame:
    """One row per trial of the study (enqueued ones left out): ``number``, ``state``, the weights,
    the metrics and ``notes``, ``margin_<constraint>`` per margin (``margin_settled`` first),
    ``violation``, ``feasible`` (every margin <= 0), ``agent_hash`` and ``label`` (of a stored agent).

    A scenario tune's metrics are the means over its judged episodes, its margins the F-quantiles and
    ``margin_success`` (:mod:`bench.tune_scenario`); it adds ``success_fraction`` and
    ``episodes_judged`` before the margins."""
    from optuna.trial import TrialState

    from bench.tune_scenario import SUCCESS

    margin_names = [SETTLED, *(str(c) for c in plan.spec.constraints)]
    scenario_columns = []
    if plan.scenario is not None:
        margin_names.append(SUCCESS)
        scenario_columns = ["success_fraction", "episodes_judged"]
    columns = [
        "number",
        "state",
        *PARAMETERS,
        *RESULT_METRICS,
        "notes",
        *scenario_columns,
        *(f"margin_{m}" for m in margin_names),
        "violation",
        "feasible",
        "agent_hash",
        "label",
    ]
    rows = []
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.WAITING:
            continue
        attrs = t.user_attrs
        row: dict[str, Any] = {"number": t.number, "state": t.state.name}
        row |= attrs.get("weights") or plan.space.weights(
            {p: t.params.get(p, math.nan) for p in PARAMETERS if p not in plan.space.pinned}
        )
        row |= attrs.get("metrics", {})
        if "scenario" in attrs:
            row |= {
                "success_fraction": attrs["scenario"]["success"],
                "episodes_judged": attrs["scenario"]["judged"],
            }
        margins = attrs.get("margins")
        if margins is not None:
            row |= {f"margin_{k}": v for k, v in margins.items()}
            row |= {"violation": violation(margins), "feasible": violation(margins) == 0}
        row |= {"agent_hash": attrs.get("agent_hash", ""), "label": attrs.get("label", "")}
        rows.append(row)
    return pd.DataFrame(rows, columns=columns)


def _run_command(plan: TunePlan, config: AgentConfig, label: str | None) -> str | None:
    """The ``bench run`` that evaluates the stored agent of ``label`` at the tune's test condition."""
    from controllers.td3.agent import run_command
    from controllers.td3.store import parse_label

    if label is None:
        return None
    command = f"{run_command(config, parse_label(config.plant_name, label))} --steps {plan.horizon}"
    if not _default_store(plan):
        command += f" --set td3.store={plan.store.root}"
    return command


def _default_store(plan: TunePlan) -> bool:
    """Whether the tune stores its agents in the default store (``$BENCH_MODEL_STORE`` or the shipped one)."""
    from controllers.td3.store import default_root

    return plan.store.root.resolve() == default_root().resolve()


def best_record(plan: TunePlan, study: optuna.Study) -> dict[str, Any] | None:
    """``best.json``: the best completed candidate (see :mod:`bench.tune`), or ``None`` if none."""
    from controllers.td3.agent import from_dict

    done = _completed(study)
    if not done:
        return None
    best = min(done, key=lambda t: (violation(t.user_attrs["margins"]), _value(t)))
    attrs = best.user_attrs
    met = violation(attrs["margins"]) == 0
    label = attrs.get("label")
    config = from_dict(attrs["agent"])
    feasible = sum(1 for t in done if violation(t.user_attrs["margins"]) == 0)
    run_command = _run_command(plan, config, label)
    return _finite(
        {
            "met": met,
            "verdict": _verdict(plan, met),
            "spec": plan.spec.text,
            "objective": f"minimise {OBJECTIVE} among the feasible",
            "trial": best.number,
            "candidates": len(done),
            "feasible": feasible,
            "weights": attrs["weights"],
            "metrics": attrs["metrics"],
            "margins": attrs["margins"],
            "violation": violation(attrs["margins"]),
            "agent_hash": attrs["agent_hash"],
            "agent": attrs["agent"],
            "label": label,
            # The shipped store is wherever this project is installed: recorded as null, not as a path
            # of this machine; another store is recorded as it was given.
            "store": None if _default_store(plan) else str(plan.store.root),
            "run_command": run_command,
        }
        | _scenario_record(plan, attrs, run_command)
    )


def _verdict(plan: TunePlan, met: bool) -> str:
    where = ""
    if plan.scenario is not None:
        s = plan.scenario
        where = f" on at least {s.fraction:.0%} of the judged episodes of {s.name} ({s.episodes} episodes)"
    if met:
        return f"met{where}"
    return f"not met{where}: no candidate meets the spec; this one violates it least"


def _scenario_record(plan: TunePlan, attrs: Mapping[str, Any], run_command: str | None) -> dict[str, Any]:
    """best.json's keys of a scenario tune: the scenario, episodes, fraction, the best candidate's
    success, and the ``bench robust`` of its stored agent on the same episodes (none for a nominal tune)."""
    from bench.tune_scenario import robust_command

    if plan.scenario is None:
        return {}
    s = plan.scenario
    found = attrs["scenario"]
    command = None if run_command is None else robust_command(run_command, s, plan.template.seed, plan.spec)
    return {
        "scenario": s.name,
        "scenario_arg": s.arg,
        "episodes": s.episodes,
        "episodes_seed": plan.template.seed,
        "fraction": s.fraction,
        "success": found["success"],
        "episodes_judged": found["judged"],
        "robust_command": command,
    }


IMPORTANCES_FILE, IMPORTANCES_REASON_FILE, BEST_RUN_DIR = "importances.csv", "importances.txt", "best-run"
"""The finishing outputs (:func:`write_importances`, :func:`write_best_run`)."""
_RANK_TARGET_QUANTILE = 0.1
"""PED-ANOVA's top quantile: the importances say what it takes to be among the best 10 %."""


def write_importances(plan: TunePlan, study: optuna.Study) -> None:
    """``importances.csv`` (``parameter``, ``importance``, summing to 1), or ``importances.txt`` saying
    why there is none (fewer than 2 completed trials, fewer than 2 searched parameters, or the
    evaluator failed); the other file is removed.

    The evaluator is :class:`optuna.importance.PedAnovaImportanceEvaluator` (Optuna 5's default,
    which needs nothing beyond Optuna; fANOVA needs scikit-learn). Its target is each completed trial's
    place in the tune's order (less total violation, then less ``CE_abs``), so that an infeasible
    candidate of low effort does not count as a good one.
    """
    import warnings

    import optuna

    from common.atomic import write_atomic

    done = _completed(study)
    reason = ""
    table = None
    if len(done) < 2:
        reason = f"{len(done)} completed trial(s): importances need at least 2"
    elif len(plan.space.free) < 2:
        reason = "one searched parameter: its importance is 1 by definition"
    else:
        order = sorted(done, key=lambda t: (violation(t.user_attrs["margins"]), _value(t), t.number))
        place = {t.number: float(i) for i, t in enumerate(order)}
        evaluator = optuna.importance.PedAnovaImportanceEvaluator(target_quantile=_RANK_TARGET_QUANTILE)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                found = optuna.importance.get_param_importances(
                    study, evaluator=evaluator, target=lambda t: place[t.number]
                )
        except Exception as exc:  # any failure of the evaluator is reported, not raised
            reason = f"the importance evaluator failed: {type(exc).__name__}: {exc}"
        else:
            table = pd.DataFrame({"parameter": list(found), "importance": list(found.values())})
    keep, drop = (
        (IMPORTANCES_FILE, IMPORTANCES_REASON_FILE)
        if table is not None
        else (
            IMPORTANCES_REASON_FILE,
            IMPORTANCES_FILE,
        )
    )
    if table is not None:
        write_atomic(plan.out / keep, table.to_csv(index=False))
    else:
        write_atomic(plan.out / keep, reason + "\n")
    (plan.out / drop).unlink(missing_ok=True)


def run_arguments(command: str) -> dict[str, Any]:
    """The arguments of :func:`bench.config.resolve` of a ``bench run`` command as best.json writes it
    (``--plant``, ``--controllers``, ``--steps``, ``--set``), or of :func:`bench.robust.resolve_robust`
    of its ``bench robust`` command (also ``--scenario``, ``--episodes``, ``--seed``, ``--spec``)."""
    import shlex

    words = shlex.split(command)[2:]
    found: dict[str, Any] = {"overrides": []}
    for option, value in zip(words[::2], words[1::2], strict=True):
        if option == "--set":
            found["overrides"].append(value)
        elif option == "--steps":
            found["steps"] = int(value)
        else:
            found[option.removeprefix("--")] = value
    return found


def write_best_run(plan: TunePlan, best: Mapping[str, Any] | None) -> None:
    """``best-run/``: best.json's ``bench run`` (the best agent beside pid, place, lqr and mpc at its K
    and the tune's test condition), a run folder written atomically (replacing the previous one)."""
    from bench.config import resolve
    from bench.runner import run
    from common.atomic import replace_directory

    target = plan.out / BEST_RUN_DIR
    if best is None or not best.get("run_command"):
        return
    command = str(best["run_command"])
    args = run_arguments(command)
    config = resolve(args.pop("plant"), args.pop("controllers"), **args)
    if not target.exists():
        run(config, target, command=command)
        return
    staged = plan.out / f"{BEST_RUN_DIR}.new"
    if staged.exists():
        import shutil

        shutil.rmtree(staged)
    run(config, staged, command=command)
    replace_directory(staged, target)
