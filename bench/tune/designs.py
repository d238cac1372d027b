"""The tune of a classical controller family: its declared search space searched with Optuna, each
candidate designed, run and judged exactly as a TD3 candidate is.

A family declares what a tune may change of it beside its own code (:mod:`controllers.search`; e.g.
:func:`controllers.place.search_space`). A *design tune* of that family on one plant and one
specification:

1. asks its study (``bench-tune-<controller>`` in the tune's storage) for a batch of B points of the
   space (TPE, the sampler and batch of a TD3 tune, :func:`bench.tune.study.make_sampler`); the
   very first trial of a study is the family's default design
   (:attr:`~controllers.search.SearchSpace.default`, enqueued, as safe-control-gym enqueues its
   defaults), where the default lies in the space;
2. turns each point into the family's settings (:meth:`~controllers.search.SearchSpace.settings`),
   designs the controller on the nominal plant (:func:`controllers.registry.make_controller`) and
   judges it with the tune's :class:`~bench.tune.judge.Judge` (the TD3 candidates' judge: same
   plant, horizon, test condition or scenario episodes, metrics and margins). A point the family
   refuses (a repeated pole that ``place`` cannot place, a gain the settings class rejects) is no
   design: it is told with infinite margins (infeasible) and its reason is kept (``refused`` in
   ``trials.csv``), so that it counts toward the budget as every other trial does;
3. tells the trials, with the spec's margins as constraints and ``CE_abs`` as the objective (the
   TD3 tune's, :mod:`bench.tune`), and rewrites ``trials.csv`` and ``best.json`` atomically.

Where the time goes
-------------------
A design costs milliseconds (MPC: a CasADi solve per sample) and its episode a fraction of a second,
so the storage and the sampler would cost as much as the designs if every ask and tell went to the
storage: each call there is a transaction (the ask, each parameter, each attribute and constraint,
the tell: 10 to 15 per trial), a file sync on SQLite, and every ask of TPE's constant liar reads
every running trial back. So a batch is asked, judged and told on a *draft* of the study
(:func:`bench.tune.study.draft`, in memory, holding the stored trials and the study's sampler) and
then written to the storage whole, one transaction per trial (``Study.add_trials``), with its record
in one user attribute (:data:`~bench.tune.design_outputs.RECORD_KEY`) and its constraints in one
system attribute (:func:`bench.tune.study.one_constraint`), since each attribute is a row and two
statements. The sampler sees the same trials as on the stored study, so it draws the same points.
The storage never holds a running trial of a design tune: an interrupted batch leaves the study as
its last written batch left it (nothing to recover), and the next run asks its batch anew. SQLite's
faster settings are not used for the file syncs that remain (``journal_mode=WAL`` with
``synchronous=NORMAL``): WAL is a lasting property of the database file, needs shared memory (no
study on a network file system) and keeps recent trials in a side file that a copy of ``study.db``
alone would lose, while ``synchronous=NORMAL`` without WAL may corrupt the file on a power cut, and
the study is what makes a tune resumable.

The points of a batch are judged on :data:`~bench.tune.designer.WORKERS` worker processes where the
machine has the cores (:func:`bench.tune.designer.judging`); each worker rebuilds the family's
space and designs from plain data, and the evaluations, taken in order, are those of one process.
The batches keep the sampler's information the same as a TD3 tune's of the same ``--batch``.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from bench.tune.design_outputs import record_trial, write_design_outputs
from bench.tune.designer import WORKERS, Designer, Judging, available_cores, judging
from bench.tune.judge import OBJECTIVE, Evaluation, Judge
from bench.tune.storage import recorded
from bench.tune.study import FORMAT, completed, held_study, one_constraint, refusal
from common import stored
from common.atomic import directory_lock, make_directories, require_fresh, write_json
from common.errors import ConfigError
from controllers.search import SearchSpace

if TYPE_CHECKING:
    import optuna

    from scenarios.episodes import Episode

TUNE_FILE = "tune.json"
"""A design tune's record in its folder (that of a TD3 tune, :mod:`bench.tune`)."""


def study_name(controller: str) -> str:
    """The study of ``controller``'s design tune in the tune's storage."""
    return f"bench-tune-{controller}"


@dataclass(frozen=True)
class DesignPlan:
    """A resolved design tune of one controller family: everything validated, nothing written."""

    controller: str
    """The registered controller (a family with a settings search space)."""
    judge: Judge
    space: SearchSpace
    K: float
    """The specification the family's default design is made for (``e' + K e = 0``: see
    :func:`bench.tune.compare.spec_k`); the searched parameters do not depend on it."""
    budget: int
    """Completed trials to reach (a resumed tune counts those already in the study)."""
    batch: int
    """Points asked before any of them is told (the TD3 tune's ``--batch``)."""
    storage: str
    """The study's storage URL."""
    storage_option: str | None
    """``--storage`` as given (``None``: the comparison's ``study.db``)."""
    out: Path
    """This family's folder of the comparison (``<out>/<controller>``)."""
    seed: int
    """The sampler's seed (the tune's ``--seed``)."""

    @property
    def study_name(self) -> str:
        return study_name(self.controller)

    def identity(self) -> dict[str, Any]:
        """What the study's candidates are (compared on resume), as JSON data."""
        import json

        return json.loads(json.dumps(self._identity()))

    def _identity(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "controller": self.controller,
            "spec": self.judge.spec.text,
            "objective": OBJECTIVE,
            "space": self.space.to_dict(),
            "K": self.K,
            "plant": self.judge.plant.describe(),
            "evaluation": self.judge.identity(),
        }

    @property
    def designer(self) -> Designer:
        """What designs and judges a point of the space (plain data, as worker processes get it)."""
        return Designer(self.controller, self.judge, self.K)

    def settings(self, point: Mapping[str, Any]) -> Any:
        """The family's settings at ``point`` (its defaults with the point's overrides)."""
        return self.designer.settings(self.space, point)

    def design(self, point: Mapping[str, Any]) -> Any:
        """The controller of ``point``, designed on the nominal plant.

        Raises
        ------
        ConfigError
            Where the family refuses the point (no design).
        """
        return self.designer.design(self.space, point)

    def evaluate(self, point: Mapping[str, Any], loops: Sequence[Episode] | None = None) -> Evaluation:
        """Design and judge ``point`` (a refusal is an infeasible evaluation with its reason)."""
        return self.designer.evaluate(self.space, point, loops)


def check_folder(plan: DesignPlan) -> None:
    """The family's folder must be new, or the folder of this very design tune (the storage is the
    comparison's to check: :func:`bench.tune.compare.resolve_comparison`).

    Raises
    ------
    ConfigError
        If the folder holds a design tune of another identity (naming what differs), or is no tune
        folder.
    """
    out, record = plan.out, plan.out / TUNE_FILE
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        require_fresh(out)
        return
    if not record.is_file():
        raise ConfigError(
            f"{out} exists and is not a bench tune folder (no {TUNE_FILE}); choose another --out"
        )
    found = stored.read_json(record, what="tune record")
    if found.get("identity") != plan.identity():
        raise refusal(plan.storage, found.get("identity"), plan.identity(), plan.study_name)


@dataclass(frozen=True)
class DesignResult:
    """What a design tune did and found."""

    controller: str
    out: Path
    trials: pd.DataFrame
    best: dict[str, Any] | None
    new: int
    """Trials completed by this call."""
    seconds: float
    cpu_seconds: float
    """CPU time of this call: this process's and its worker processes'."""
    phases: Phases
    """Where this call's batches spent their wall time."""


@dataclass(frozen=True)
class Phases:
    """Wall time of a design tune's batches by phase, in seconds (the opening of the study, the
    final outputs and the workers' start are in none of them)."""

    sampling: float
    """Asking the sampler for the batches' points (TPE, on the draft)."""
    judging: float
    """Designing and judging the points (the harness), here or on the workers."""
    storing: float
    """Telling the draft, writing the trials to the storage, and ``trials.csv`` and ``best.json``."""

    def __add__(self, other: Phases) -> Phases:
        return Phases(
            self.sampling + other.sampling, self.judging + other.judging, self.storing + other.storing
        )


def run_design_tune(plan: DesignPlan, *, progress: bool = False, workers: int | None = None) -> DesignResult:
    """Run (or resume) the design tune of ``plan`` until its study holds ``plan.budget`` completed
    trials; the study is driven by this call alone (:func:`bench.tune.study.held_study`).

    Each batch is asked, judged and told on a draft of the study (:func:`bench.tune.study.draft`),
    then written to the storage, one transaction per trial (see the module). ``workers`` processes
    judge a batch's points (:func:`bench.tune.designer.judging`; ``None``: :func:`default_workers`);
    the trials are the same with any number of them.
    """
    from tqdm import tqdm

    from bench.tune.study import quiet_optuna

    quiet_optuna()
    start, cpu = time.perf_counter(), _cpu_seconds()
    created = not plan.out.exists()
    make_directories(plan.out)
    new, phases = 0, Phases(0.0, 0.0, 0.0)
    with directory_lock(plan.out), contextlib.ExitStack() as held:
        try:
            study, lease = held.enter_context(
                held_study(plan.storage, plan.out, plan.identity(), plan.seed, plan.study_name)
            )
        except ConfigError:
            if created:
                import shutil

                shutil.rmtree(plan.out, ignore_errors=True)
            raise
        if not (plan.out / TUNE_FILE).exists():
            write_json(
                plan.out / TUNE_FILE, {"identity": plan.identity(), "storage": recorded(plan.storage_option)}
            )
        drafted = _draft(plan, study)
        loops = plan.judge.loops()  # drawn once: every candidate runs the same episodes
        count = default_workers(plan) if workers is None else workers
        judge_batch = held.enter_context(judging(plan.designer, plan.space, loops, count))
        done = len(completed(study))
        bar = tqdm(
            total=plan.budget,
            initial=min(done, plan.budget),
            desc=f"tune {plan.controller}",
            unit="trial",
            disable=not progress,
            file=sys.stderr,
        )
        try:
            while (done := len(completed(study))) < plan.budget:
                size = min(plan.batch, plan.budget - done)
                lease.require()
                phases += _batch(plan, study, drafted, judge_batch, size, lease.require)
                new += size
                bar.update(size)
        finally:
            bar.close()
        table, best = write_design_outputs(plan, study)
    return DesignResult(
        plan.controller,
        plan.out,
        table,
        best,
        new,
        time.perf_counter() - start,
        _cpu_seconds() - cpu,
        phases,
    )


def _draft(plan: DesignPlan, study: optuna.Study) -> optuna.Study:
    """The draft of ``study`` (:func:`bench.tune.study.draft`) with the points to ask first enqueued:
    the family's default in a new study, or those an earlier version left enqueued in the storage."""
    from bench.tune.study import draft

    fresh = not study.trials
    enqueued = _left_waiting(plan, study)
    if fresh and plan.space.default is not None:
        enqueued.insert(0, dict(plan.space.default))
    drafted = draft(study)
    for point in enqueued:
        drafted.enqueue_trial(point)
    return drafted


def _batch(
    plan: DesignPlan,
    study: optuna.Study,
    drafted: optuna.Study,
    judge_batch: Judging,
    size: int,
    require: Callable[[], None],
) -> Phases:
    """Ask ``size`` points on the draft, judge them, tell them there, and write them to ``study``
    (once ``require`` has checked that the lease is still held) and the tables; the phases' times."""
    asked = time.perf_counter()
    trials = [drafted.ask() for _ in range(size)]
    points = [plan.space.suggest(trial) for trial in trials]
    judged = time.perf_counter()
    results = judge_batch(points)
    told = time.perf_counter()
    for trial, point, result in zip(trials, points, results, strict=True):
        record_trial(trial, plan, point, result)
        drafted.tell(trial, result.value)
    require()
    study.add_trials(map(one_constraint, drafted.get_trials(deepcopy=False)[-size:]))
    write_design_outputs(plan, study)
    return Phases(judged - asked, told - judged, time.perf_counter() - told)


def _cpu_seconds() -> float:
    """CPU time of this process and of its ended (joined) child processes, in seconds."""
    import os

    times = os.times()
    return time.process_time() + times.children_user + times.children_system


def default_workers(plan: DesignPlan) -> int:
    """Processes that judge a batch: :data:`WORKERS` where the machine has the cores, and the batch
    more than one point; else 1 (this process)."""
    return max(1, min(WORKERS, available_cores(), plan.batch))


def _left_waiting(plan: DesignPlan, study: optuna.Study) -> list[dict[str, Any]]:
    """The points of the trials left enqueued in the storage (by a driver of an earlier version, which
    enqueued there): each is asked there and failed, and its point is returned, to be asked again on
    the draft. This version enqueues on the draft only, so that the storage holds finished trials."""
    from optuna.trial import TrialState

    points = []
    for _ in study.get_trials(deepcopy=False, states=(TrialState.WAITING,)):
        trial = study.ask()
        points.append(plan.space.suggest(trial))
        study.tell(trial, state=TrialState.FAIL)
    return points
