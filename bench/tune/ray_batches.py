"""``bench tune --executor ray``: batches trained on Ray workers, one population per worker.

The driver (this process) holds the study and does everything that touches it or the model store:
it asks a batch (:func:`~bench.tune.loop.ask_batch`), sends its configurations (each candidate on
every training seed of ``--seeds``) to a Ray task that trains them as one population and evaluates every agent
(:func:`~bench.tune.loop.train_and_evaluate`, which touches neither study nor store), keeps up to
``workers`` batches in flight, and tells each batch as it finishes
(:func:`~bench.tune.loop.tell_batch`, which also stores a new best agent), then asks the next, until
the completed and in-flight candidates reach the budget. TPE's ``constant_liar`` keeps the
candidates of the batches in flight apart. Every worker thus shares the one study storage through
the driver; on a cluster, give an RDB URL (``--storage postgresql://...``) so that the study lives
apart from the driver's machine. The driver holds the study's lease as a local one does
(:mod:`bench.tune.lease`): several drivers work on one study one after another, never at once.

A candidate's agent and metrics depend only on its configuration and its batch's composition, not on
where it was trained: the Ray task runs the same function with the same thread count (the template's,
a task's ``num_cpus``). With ``--workers 1`` the candidates are those a local tune asks, and its
``trials.csv`` is the local one's.

The worker gets the plant too: the driver's :func:`plants.make_plant` of the tune's plant, pickled
(cloudpickle, so the dynamics may be lambdas), and registered in a worker where that name is not
registered. So a plant registered in the driver's process only (:func:`plants.register_plant`, not an
entry point) trains on Ray workers as well.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from bench.core.executors import TuneExecutor, cancel, ray_session
from bench.tune.loop import (
    BatchResult,
    TuneBar,
    Work,
    abandon_untold,
    ask_batch,
    tell_batch,
    train_and_evaluate,
)
from bench.tune.study import completed

if TYPE_CHECKING:
    import optuna

    from bench.tune.lease import StudyLease
    from bench.tune.plan import TunePlan
    from controllers.td3.agent import AgentConfig
    from plants import Plant

_SHIPPED: set[str] = set()
"""Plant names a worker process registered from a shipped plant (replaced by the next one shipped)."""


def _install_plant(plant: Plant) -> None:
    """Make ``plant`` the worker's registration of its name where the worker has none of its own."""
    from plants import list_plants, register_plant

    if plant.name in _SHIPPED or plant.name not in list_plants():
        register_plant(plant.name, lambda: plant, overwrite=True)
        _SHIPPED.add(plant.name)


def train_on_worker(plan: TunePlan, configs: list[AgentConfig], plant: Plant) -> BatchResult:
    """A Ray task: :func:`~bench.tune.loop.train_and_evaluate` with the driver's registered ``plant``
    installed. The agents come back without their replay buffers (the store never saves one, and
    each is preallocated at ``buffer_size``: megabytes per agent to ship for nothing)."""
    _install_plant(plant)
    batch = train_and_evaluate(plan, configs)
    for agent in batch.agents:
        agent.model.replay_buffer = None
    return batch


def run_ray_batches(
    plan: TunePlan,
    study: optuna.Study,
    lease: StudyLease,
    *,
    progress: bool,
    command: str,
    executor: TuneExecutor,
) -> Work:
    """Run batches on Ray until the study holds ``plan.budget`` completed trials (see the module).

    An interrupt (Ctrl-C, SIGTERM) or a failed task cancels the tasks in flight (their workers are
    killed), marks their trials FAIL and enqueues their candidates again
    (:func:`~bench.tune.loop.abandon_untold`), shuts down a Ray instance started here, and raises.
    """
    bar = TuneBar(plan, study, progress)
    try:
        return _ray_loop(plan, study, lease, bar, command, executor)
    finally:
        bar.bar.close()


def _ray_loop(
    plan: TunePlan, study: optuna.Study, lease: StudyLease, bar: TuneBar, command: str, executor: TuneExecutor
) -> Work:
    from plants import make_plant

    threads = plan.template.threads
    with ray_session(executor.address, executor.workers * threads) as ray:
        remote = ray.remote(num_cpus=threads)(train_on_worker)
        shared = ray.put(plan), ray.put(make_plant(plan.plant.name))
        flying: dict[Any, list[optuna.Trial]] = {}
        told: set[int] = set()
        start = time.perf_counter()
        work, bar.since, bar.steps = Work(0, 0, 0.0), start, 0
        try:
            while True:
                _fill(
                    plan,
                    study,
                    lease,
                    executor.workers,
                    flying,
                    lambda c: remote.remote(shared[0], c, shared[1]),
                )
                if not flying:
                    return work
                [ref], _ = ray.wait(list(flying), num_returns=1)
                batch = _result(ray, ref)  # a failed task raises here
                trials = flying[ref]
                agent_steps = len(batch.agents) * plan.template.total_steps  # candidates x seeds
                bar.batch_done(agent_steps)
                tell_batch(plan, study, lease, trials, batch, bar, command, told)
                del flying[ref]
                # the batches overlap: the training time of the call is the loop's wall time
                work = Work(
                    work.candidates + len(trials), work.agent_steps + agent_steps, time.perf_counter() - start
                )
        except BaseException:
            cancel(ray, flying)
            abandon_untold(study, lease, [t for trials in flying.values() for t in trials], told)
            raise


def _result(ray: Any, ref: Any) -> BatchResult:
    """A finished task's batch; a task that raised re-raises here, a bad input (:class:`ConfigError`,
    e.g. a batch too large for memory) as itself, for the command line's one-line message."""
    from common.errors import ConfigError

    try:
        batch: BatchResult = ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, ConfigError):
            raise exc.cause from None
        raise
    return batch


def _fill(
    plan: TunePlan,
    study: optuna.Study,
    lease: StudyLease,
    workers: int,
    flying: dict[Any, list[optuna.Trial]],
    submit: Any,
) -> None:
    """Ask and submit batches until ``workers`` are in flight or completed plus in-flight candidates
    reach the budget."""
    done = len(completed(study))
    while len(flying) < workers:
        left = plan.budget - done - sum(len(t) for t in flying.values())
        if left <= 0:
            return
        trials, configs = ask_batch(plan, study, lease, min(plan.batch, left))
        try:
            flying[submit(configs)] = trials
        except BaseException:
            abandon_untold(study, lease, trials, set())
            raise
