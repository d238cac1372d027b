"""Running a resolved tune: :func:`tune` (resolve and run), :func:`run_tune` (the study held, the
batches run, the outputs written) and :func:`finish` (the steps of a tune whose study holds its
budget)."""

from __future__ import annotations

import contextlib
import math
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.core.executors import TuneExecutor, tune_executor
from bench.tune.outputs import write_outputs
from bench.tune.plan import API_COMMAND, TUNE_FILE, TunePlan, TuneResult, resolve_tune
from bench.tune.storage import recorded
from common.atomic import directory_lock, make_directories, write_json
from common.errors import ConfigError

if TYPE_CHECKING:
    import optuna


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
    seeds: int = 1,
) -> TuneResult:
    """Search K and the reward weights of eq. (5) for agents that meet ``spec`` on ``plant``.

    Parameters
    ----------
    plant : str
        A registered plant.
    spec : str
        The specification, e.g. ``"Tr<=0.35,O<=2,SSE<=0.5"`` (:func:`bench.core.spec.parse_spec`).
    budget, batch : int
        Candidates to complete in the study, and candidates per population (the last batch may be
        smaller). Rerunning with a larger budget resumes the study.
    storage : str, optional
        SQLAlchemy URL of the study's database (``sqlite:///...``, ``postgresql://...``); default a
        SQLite file ``study.db`` in ``out``.
    seed : int
        Training seed of every candidate (the first of ``seeds``), the sampler's seed and that of a
        scenario's episodes.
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
        Where the batches run (:func:`bench.core.executors.tune_executor`): ``local`` (one after another
        here) or ``ray`` (up to ``workers`` at once on the Ray cluster at ``address``, else a local Ray
        instance of ``workers * threads`` CPUs; :mod:`bench.tune.ray_batches`). Not part of the
        tune's identity.
    scenario : str, optional
        Judge every candidate on the episodes of this scenario (a library name or a ``.toml`` path,
        as ``bench robust --scenario``) instead of the nominal test condition; the episodes are drawn
        from ``seed`` (:mod:`bench.tune.scenario`).
    episodes : int, optional
        Episodes of ``scenario`` per candidate (default 20).
    fraction : float, optional
        Share of a candidate's runs that must meet the spec, in ``(0, 1]`` (default 0.9): of its judged
        episodes under ``scenario`` (pooled over its seeds), of its seeds in a nominal tune of several
        seeds; refused for a nominal tune of one seed.
    train_scenario : str, optional
        Train the candidates under this scenario (``bench train --scenario``); default the nominal plant.
    seeds : int
        Training seeds per candidate, ``seed`` to ``seed + seeds - 1``, in ``[1, MAX_SEEDS]`` (16): every
        candidate is trained on each, the batch's candidates on all their seeds as one population of
        ``batch * seeds`` agents (at most ``MAX_POPULATION``), and judged on all its agents
        (:mod:`bench.tune.seeds`).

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
        seeds=seeds,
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
    (:func:`bench.tune.study.held_study`): a study that another tune drives is refused."""
    from bench.tune.loop import run_batches
    from bench.tune.ray_batches import run_ray_batches
    from bench.tune.study import held_study, quiet_optuna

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
                record = {"identity": plan.identity(), "storage": recorded(plan.storage_option)}
                write_json(plan.out / TUNE_FILE, record)
            if not study.trials:
                enqueue_default(plan, study)
            if where.kind == "ray":
                work = run_ray_batches(plan, study, lease, progress=progress, command=command, executor=where)
            else:
                work = run_batches(plan, study, lease, progress=progress, command=command)
            trials, best = write_outputs(plan, study)
            finish(plan, study, best)
    seconds, training = time.perf_counter() - start, work.training_seconds
    rate = work.agent_steps / training if training > 0 else math.nan
    return TuneResult(plan.out, trials, best, work.candidates, seconds, training, rate)


def finish(plan: TunePlan, study: optuna.Study, best: Mapping[str, Any] | None) -> None:
    """The finishing steps of a tune whose study holds its budget: ``importances.csv`` (or
    ``importances.txt``, why not), ``best-run/`` (best.json's ``bench run``), for a scenario tune
    ``best-robust/`` (best.json's ``bench robust``), and the report
    (``report.md``, ``report.html``, ``figures/``: :func:`reports.render_tune`). Rerunning the command
    of a finished tune does only these."""
    import reports
    from bench.tune.outputs import write_best_run, write_importances

    write_importances(plan, study)
    write_best_run(plan, best)
    if plan.scenario is not None:
        from bench.tune.outputs import write_best_robust

        write_best_robust(plan, best)
    reports.render_tune(plan.out)


def enqueue_default(plan: TunePlan, study: optuna.Study) -> None:
    """Make the first trial of a new study TD3's default: the reward of the plant's paper preset
    (:func:`controllers.td3.search.search_space`'s default point; its pinned parameters left out),
    as every family's default is the first trial of its study (:mod:`bench.tune.designs`). Nothing
    where the plant has no preset or its reward lies outside the space."""
    from controllers.base import DecayTarget
    from controllers.td3.search import search_space

    default = search_space(plan.plant, DecayTarget()).default
    if default is None:
        return
    study.enqueue_trial({name: value for name, value in default.items() if name not in plan.space.pinned})
