"""``bench sweep``: train what is missing for presets x seeds, evaluate everything, summarise across seeds.

Each agent is identified by its :class:`~controllers.td3.store.ModelKey` and verified by the hash of
its training configuration: an agent whose stored metadata carries the expected hash is never
trained again, so an interrupted sweep resumes where it stopped (every agent is stored atomically as
soon as its training ends). Training runs as tasks on an executor: local processes (the default) or
Ray (optional extra). Evaluation goes through the same harness and metrics as ``bench run``.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from bench.core.config import parse_controllers, resolve
from bench.core.executors import cancel, check_address, check_executor, ray_session
from bench.core.runner import run
from common import validate
from common.limits import MAX_SEED, MAX_TRAIN_STEPS
from common.signals import sync_manager, worker_pool
from controllers.settings import TD3_TRAINERS
from controllers.td3.presets import get_preset, list_presets, presets
from controllers.td3.settings import TD3Hyperparameters, require_learning
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import ModelKey, model_key
from plants import ConfigError

TRAINERS = TD3_TRAINERS
API_COMMAND = "(called from Python: bench.workflows.sweep)"
"""What an agent's metadata records as its command where no command line is given."""
WORKERS = 2
"""Training processes of the local executor (and CPUs of a Ray instance it starts): the cores here."""
TABLES = {"I": "I", "II": "II", "III": "III", "1": "I", "2": "II", "3": "III"}
SUMMARY_METRICS = ("Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE")


@dataclass(frozen=True)
class SweepPlan:
    """A resolved ``bench sweep``."""

    presets: tuple[str, ...]
    seeds: tuple[int, ...]
    trainer: str
    controllers: tuple[str, ...]
    """Controllers evaluated per preset and seed (``td3`` and classical baselines at the preset's K)."""
    store: ModelStore
    steps: int | None = None
    """Training steps per agent; ``None``: each preset's full length. Agents of another length are
    other agents (their own store entries, :class:`~controllers.td3.store.ModelKey`)."""
    command: str = API_COMMAND
    """The command line that made the plan, recorded in the metadata of every agent it trains."""

    def keys(self) -> list[ModelKey]:
        """Every agent of the sweep, preset-major, each once."""
        keys = (
            model_key(get_preset(p).plant, p, s, self.trainer, self.steps)
            for p in self.presets
            for s in self.seeds
        )
        return list(dict.fromkeys(keys))

    def td3_overrides(self, seed: int) -> list[str]:
        """The ``--set`` assignments that make ``td3`` evaluate this sweep's agent of ``seed``."""
        chosen = [f"td3.seed={seed}", f"td3.trainer={self.trainer}", f"td3.store={self.store.root}"]
        return chosen if self.steps is None else [*chosen, f"td3.steps={self.steps}"]


def select_presets(names: str | None, table: str | None) -> tuple[str, ...]:
    """Presets from ``--presets a,b`` or ``--table I|II|III|all`` (exactly one of them)."""
    if (names is None) == (table is None):
        raise ConfigError("give exactly one of --presets a,b,... or --table I|II|III|all")
    if names is not None:
        return validate.name_list(names, "--presets", valid=list(presets()), what="preset")
    assert table is not None
    if table == "all":
        return tuple(presets())
    if table not in TABLES:
        raise ConfigError(f"unknown table {table!r}; valid: I, II, III, all")
    return tuple(n for n in list_presets() if presets()[n].table == TABLES[table])


def parse_seeds(text: str, option: str = "--seeds") -> tuple[int, ...]:
    """``"0,1,2"`` -> ``(0, 1, 2)``: distinct seeds in ``[0, 2**32 - 1]``, no empty entry (``option``
    names them in errors)."""
    return validate.integer_list(text, option, low=0, high=MAX_SEED)


def make_plan(
    *,
    presets_arg: str | None,
    table: str | None,
    seeds: str,
    trainer: str,
    controllers: str,
    store: Path | None = None,
    steps: int | None = None,
    command: str = API_COMMAND,
) -> SweepPlan:
    """Validate the command-line inputs of a sweep; ``command`` is the command line that asks for it
    (``shlex.join(["bench", *argv])``), recorded with every agent trained."""
    if trainer not in TRAINERS:
        raise ConfigError(f"unknown trainer {trainer!r}; valid: {', '.join(TRAINERS)}")
    names = parse_controllers(controllers)
    if steps is not None:
        steps = validate.integer(steps, "--steps", low=1, high=MAX_TRAIN_STEPS)
        require_learning(steps, TD3Hyperparameters(), settable=False)
    root = ModelStore(store) if store else ModelStore()
    chosen = select_presets(presets_arg, table)
    return SweepPlan(chosen, parse_seeds(seeds), trainer, names, root, steps, command)


def expected_config(key: ModelKey) -> dict[str, Any]:
    """The configuration an agent of ``key`` (a preset's) trained now would carry."""
    from controllers.td3.agent import from_preset
    from plants import make_plant

    plant = make_plant(key.plant)
    config = from_preset(plant, key.name, seed=key.seed, trainer=key.trainer, total_steps=key.total_steps())
    return config.to_dict()


def missing(plan: SweepPlan) -> list[ModelKey]:
    """Agents without a verified stored model of the expected configuration (a damaged entry is
    missing: training replaces it).

    Raises
    ------
    ModelStoreError
        Before any training, if a verified agent of another configuration is stored at a key of the
        plan: it would never be replaced (:meth:`~controllers.td3.store.ModelStore.holds`).
    """
    return [key for key in plan.keys() if not plan.store.holds(key, expected_config(key))]


class _Reporter:
    """Forwards a worker's agent-steps to the sweep's progress bar through a queue, batched so that
    at most a few messages a second cross the process boundary."""

    def __init__(self, queue: Any, interval: float = 0.5) -> None:
        self.queue, self.interval = queue, interval
        self.pending, self.last = 0, time.perf_counter()

    def __call__(self, agent_steps: int) -> None:
        self.pending += agent_steps
        if time.perf_counter() - self.last >= self.interval:
            self.flush()

    def flush(self) -> None:
        if self.pending:
            self.queue.put(self.pending)
        self.pending, self.last = 0, time.perf_counter()


def train_task(
    keys: Sequence[ModelKey],
    trainer: str,
    steps: int | None,
    store_root: str,
    queue: Any = None,
    command: str = API_COMMAND,
) -> int:
    """Train and store the agents of ``keys`` (one task); returns the agent-steps trained.

    With the SB3 trainer the agents are trained one after another; with the population trainer all
    of them at once, in batched groups. If ``queue`` is given (a ``multiprocessing`` queue), the
    agent-steps are also put on it as training goes, for a live progress bar. Every key must be of
    ``trainer`` and of ``steps`` (``None``: the preset's full length), and ``command`` (the plan's
    :attr:`SweepPlan.command`) is recorded in each agent's metadata.
    """
    from bench.workflows.training import resolve_training, store_agent, train_and_store

    keys = list(dict.fromkeys(keys))
    wrong = [k for k in keys if k != model_key(k.plant, k.name, k.seed, trainer, steps)]
    if wrong:
        raise ValueError(f"train_task({trainer}, steps={steps}) was given keys of another agent: {wrong}")
    report = _Reporter(queue) if queue is not None else None
    store = ModelStore(Path(store_root))
    if trainer == "sb3":
        total = 0
        for key in keys:
            request = resolve_training(key.plant, key.name, seed=key.seed, steps=steps, store=store.root)
            meta = train_and_store(request, command=command, progress=False).metadata
            total += int(meta["steps"])  # type: ignore[call-overload]
            if report is not None:
                report(int(meta["steps"]))  # type: ignore[call-overload]
                report.flush()
        return total
    from controllers.td3.population import train_population
    from plants import make_plant

    specs = [(make_plant(k.plant), k.name, k.seed) for k in keys]
    agents = train_population(specs, total_steps=steps, on_steps=report)
    for key, agent in zip(keys, agents, strict=True):
        store_agent(store, key, agent, command=command)
    if report is not None:
        report.flush()
    return sum(agent.steps for agent in agents)


def _tasks(todo: list[ModelKey], trainer: str, workers: int = WORKERS) -> list[list[ModelKey]]:
    """SB3: one task per agent. Population: each plant's agents in ``workers`` balanced groups.

    A population task trains its agents together, so one task per plant would leave workers idle
    when there are fewer plants than workers (and the longest plant would set the wall time); splitting
    each plant's agents ``workers`` ways keeps every worker busy at close to the best group size (the
    throughput is flat from P = 16 to 128, ``benchmarks/test_bench_population.py``). Agents are split
    in plan order, so the same missing set gives the same groups.
    """
    todo = list(dict.fromkeys(todo))  # a key twice would be trained twice and race to be stored
    if trainer == "sb3":
        return [[key] for key in todo]
    by_plant: dict[str, list[ModelKey]] = {}
    for key in todo:
        by_plant.setdefault(key.plant, []).append(key)
    tasks: list[list[ModelKey]] = []
    for keys in by_plant.values():
        parts = min(workers, len(keys))
        tasks.extend(keys[i::parts] for i in range(parts))
    return tasks


def _run_local(
    tasks: list[list[ModelKey]],
    plan: SweepPlan,
    agents_done: Callable[[int], None],
    steps_done: Callable[[int], None],
) -> None:
    """Run the tasks on :data:`WORKERS` processes.

    An interrupt (Ctrl-C, SIGTERM as :class:`common.signals.Terminated`) or a failed task terminates
    the workers at once: each gets SIGTERM, which :func:`common.signals.init_worker` turns into an
    exit that runs the clean-up, so an agent being stored is removed by the atomic writer (and one
    killed harder is a stale temporary, cleaned by the next save). Agents already stored stay stored.
    """
    with sync_manager() as manager, worker_pool(WORKERS) as pool:
        queue = manager.Queue()
        args = (plan.trainer, plan.steps, str(plan.store.root), queue, plan.command)
        pending = [(pool.apply_async(train_task, (task, *args)), len(task)) for task in tasks]
        while pending:
            pending[0][0].wait(timeout=0.5)
            if not pending[0][0].ready():
                pool.check()  # a worker that died never completes its task
            while not queue.empty():
                steps_done(queue.get())
            for result, size in [p for p in pending if p[0].ready()]:
                result.get()  # a failed task raises here
                agents_done(size)
            pending = [p for p in pending if not p[0].ready()]


def _run_ray(
    tasks: list[list[ModelKey]],
    plan: SweepPlan,
    agents_done: Callable[[int], None],
    steps_done: Callable[[int], None],
    address: str | None,
) -> None:
    # Ray tasks report when they finish (a queue across a cluster would need a Ray actor).
    with ray_session(address, WORKERS) as ray:
        remote = ray.remote(train_task)
        args = (plan.trainer, plan.steps, str(plan.store.root), None, plan.command)
        refs = {remote.remote(t, *args): len(t) for t in tasks}
        pending = list(refs)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    steps_done(ray.get(ref))
                    agents_done(refs[ref])
        except BaseException:
            cancel(ray, pending)  # an interrupt stops the running tasks too, not only the queued ones
            raise


def train_missing(
    plan: SweepPlan, *, executor: str = "local", address: str | None = None, progress: bool = False
) -> list[ModelKey]:
    """Train every missing agent; one progress bar with agents done / total and agent-steps/s."""
    check_executor(executor)
    address = check_address(executor, address)
    todo = missing(plan)
    if todo:
        plan.store.require_writable()  # before the training, not when the first agent is saved
    total = len(plan.keys())
    bar = tqdm(
        total=total,
        initial=total - len(todo),
        unit="agent",
        desc="sweep",
        disable=not progress,
        file=sys.stderr,
    )
    start, steps = time.perf_counter(), [0]

    def steps_done(agent_steps: int) -> None:
        steps[0] += agent_steps
        bar.set_postfix(agent_steps_s=f"{steps[0] / (time.perf_counter() - start):.0f}")

    try:
        if todo and executor == "local":
            _run_local(_tasks(todo, plan.trainer), plan, bar.update, steps_done)
        elif todo:
            _run_ray(_tasks(todo, plan.trainer), plan, bar.update, steps_done, address)
    finally:
        bar.close()
    return todo


def evaluate(plan: SweepPlan) -> pd.DataFrame:
    """One row per preset x seed x controller, through the harness (the classical rows use the
    preset's K and repeat across seeds: they are deterministic)."""
    frames = []
    names = ",".join(plan.controllers)
    for key in plan.keys():
        overrides = plan.td3_overrides(key.seed) if "td3" in plan.controllers else []
        metrics = run(resolve(key.plant, names, preset=key.name, overrides=overrides)).metrics
        frames.append(metrics.assign(preset=key.name, seed=key.seed, trainer=key.trainer))
    columns = ["preset", "seed", "trainer"]
    table = pd.concat(frames, ignore_index=True)
    return table[columns + [c for c in table.columns if c not in columns]]


def paper_rows(names: Iterable[str]) -> pd.DataFrame:
    """The published figures of the presets, as ``preset, metric, paper`` rows."""
    rows = [{"preset": n, "metric": m, "paper": v} for n in names for m, v in get_preset(n).published.items()]
    return pd.DataFrame(rows, columns=["preset", "metric", "paper"])


def to_dict(plan: SweepPlan) -> dict[str, Any]:
    """The plan as JSON-serialisable settings, for provenance."""
    data = dataclasses.asdict(plan)
    data["store"] = store_label(plan.store.root)
    return data


def store_label(root: Path) -> str:
    """A store's path as recorded: relative to the project for a store inside it (``models``), so
    that shipped results name no path of the machine that made them; as given otherwise."""
    from controllers.td3.store_roots import shipped_root

    try:
        return Path(root).resolve().relative_to(shipped_root().parent).as_posix()
    except ValueError:
        return str(root)


def summary_table(plan: SweepPlan, results: pd.DataFrame, *, seed: int = 0) -> pd.DataFrame:
    """Median and IQM with 95 % bootstrap intervals across seeds, per preset, controller and metric,
    beside the paper's published value where it gives one (for the TD3 rows)."""
    from bench.core.stats import summarise

    table = summarise(results, SUMMARY_METRICS, ("preset", "controller"), seed=seed)
    paper = paper_rows(plan.presets).assign(controller="td3")
    return table.merge(paper, on=["preset", "controller", "metric"], how="left")


def write_sweep(plan: SweepPlan, results: pd.DataFrame, out: Path, *, command: str) -> Path:
    """``results.csv`` (tidy), ``summary.csv`` and ``config.json`` (plan and provenance), atomically."""
    from bench.core import provenance
    from common.atomic import StagedDirectory, write_json

    with StagedDirectory(out) as stage:
        tmp = stage.path
        results.to_csv(tmp / "results.csv", index=False)
        summary_table(plan, results).to_csv(tmp / "summary.csv", index=False)
        meta = provenance.collect(seed=min(plan.seeds), threads=1, command=command)
        write_json(tmp / "config.json", {"sweep": to_dict(plan), "provenance": meta})
    assert stage.published is not None
    return stage.published
