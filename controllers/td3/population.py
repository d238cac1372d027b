"""Train a population of TD3 agents in one process: P agents, one batched update for all.

The paper's method is a sweep over reward weights and seeds; :func:`train_population` trains such a
sweep at once. Agents on one plant (with one episode length, initial-state rule and step budget)
form a *group*: their plants are stepped together through ``plant.step(x, plant.saturate(u))`` on
states of shape (P, n_x), observed and rewarded by :class:`~controllers.td3.observation.BatchErrorObserver`
and :func:`~controllers.td3.reward.batch_reward` (the definitions the SB3 environment uses), and
their networks are stacked (:mod:`controllers.td3.batched`) so that one gradient step of the whole
group is a few dozen batched kernels. Each agent keeps its own preset (K and reward weights), its
own seed, replay buffer, networks and optimiser moments: nothing is shared but the kernels.

The algorithm is SB3's TD3 (``controllers.td3.train`` builds the reference) with the same
hyperparameters, step for step: ``learning_starts`` steps of uniform random actions (plus exploration
noise, as SB3 adds it), then ``gradient_steps`` updates after every environment step; truncation at
the preset's episode length is a timeout, bootstrapped; both targets are updated with the actor every
``policy_delay``-th critic update. Deliberate deviations from SB3:

- Random numbers come from one numpy generator (actions, exploration noise, initial states) and one
  torch generator (minibatch indices, target smoothing noise) per group, seeded through
  ``numpy.random.SeedSequence`` from the group's seeds in order. SB3's streams (global numpy/torch
  state per agent) cannot be reproduced, so an agent's trajectory depends on its group, not only on
  its seed. The initial weights are SB3's: each agent's networks start from
  ``build_model(..., seed)``, bit for bit.
- Gradients are written out by hand (:mod:`controllers.td3.batched`), so they equal autograd's up
  to float32 summation order (about 1e-7 relative); Adam's square root is numpy's (correctly
  rounded) where torch's differs by 1 ulp on a few entries; with one thread, subnormal floats are
  flushed to zero during training. Together: one update of an agent matches SB3's on the same
  minibatch and noise to ~1e-8 (``tests/test_population.py``).
- The acting policy's tanh output is used as the action; SB3 passes it through its unscale/scale
  pair (the identity on ``[-1, 1]`` up to float32 rounding) before adding the noise.
- The exported SB3 model carries the trained actor, critics and targets but fresh optimiser states
  and no replay buffer: it is for evaluation, not for resuming training.
- ``build_model`` seeds SB3's global generators (Python, numpy, torch) with each agent's seed, as
  SB3's trainer does; training itself draws from the group's generators only.

Seeded training on the CPU with a fixed thread count is bit-reproducible.

Size: the trainer's loop with its batched plants and scenario episodes; the batched learner is
:mod:`controllers.td3.population_td3`, the networks :mod:`controllers.td3.batched`.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from common import validate
from common.limits import MAX_REPLAY, MAX_THREADS, MAX_TRAIN_STEPS
from common.signals import picklable
from controllers.td3 import shards
from controllers.td3.agent import AgentConfig, from_preset
from controllers.td3.env import TrainingDraws, initial_state_box
from controllers.td3.integral import observer_class
from controllers.td3.observation import BatchErrorObserver, scale_action
from controllers.td3.population_td3 import Networks, PopulationTD3, ReplayLayout, Rows
from controllers.td3.presets import get_preset
from controllers.td3.reward import StackedRewardWeights, batch_reward
from controllers.td3.sb3 import SplitLRTD3
from controllers.td3.settings import TD3Hyperparameters
from controllers.td3.train import TRUTH_PREFIX, TrainedAgent, build_model, curve_columns, make_env
from plants import ConfigError, Plant, make_plant
from scenarios.disturbances import Disturbances

AgentSpec = AgentConfig | tuple[Plant, str, int]
"""One agent of a population: its configuration (trainer ``population``), or ``(plant, preset name,
seed)``, the configuration of a paper preset (:func:`~controllers.td3.agent.from_preset`)."""

TRAINER = "population"
"""The ``trainer`` recorded in configurations and model-store keys of agents trained here."""


@dataclass(frozen=True)
class PopulationAgent(TrainedAgent):
    """A :class:`~controllers.td3.train.TrainedAgent` of this trainer, with the group it learnt in.

    Its ``config`` is the agent's own (``trainer="population"``), so its hash depends on the agent's
    settings only. The group's seeds, in order, seed the random streams of all its members, so
    ``group`` is also part of what made the agent: record it beside the hash (for example in the
    stored metadata).
    """

    group: tuple[tuple[str, str, int], ...] = ()
    """``(plant, agent hash, seed)`` of every agent of the group, in training order."""
    index: int = 0
    """This agent's position in ``group``."""
    workers: int = 1
    """Processes its group trained on (:func:`train_population`'s ``workers``, less for a small
    group): how it was trained, not what it is, since the bits do not depend on it."""


@dataclass(frozen=True)
class _Member:
    index: int
    """Position in the specification list."""
    plant: Plant
    config: AgentConfig


def _member(
    index: int, spec: AgentSpec, hyper: TD3Hyperparameters, total_steps: int | None, threads: int
) -> _Member:
    if isinstance(spec, AgentConfig):
        if spec.trainer != TRAINER:
            raise ConfigError(
                f"agent {index}: its configuration is for trainer {spec.trainer}, not {TRAINER}"
            )
        return _Member(index, spec.build_plant(), spec)
    try:
        plant, preset_name, seed = spec
    except (TypeError, ValueError):
        raise ConfigError(
            f"agent {index}: expected an AgentConfig or (plant, preset, seed), got {spec!r}"
        ) from None
    if not isinstance(plant, Plant):
        raise ConfigError(f"agent {index}: plant must be a Plant, got {type(plant).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= seed < 2**32:
        raise ConfigError(f"agent {index}: seed must be an integer in [0, 2**32), got {seed!r}")
    config = from_preset(
        plant,
        get_preset(preset_name, plant.name),
        seed=int(seed),
        trainer=TRAINER,
        total_steps=total_steps,
        threads=threads,
        hyper=hyper,
    )
    return _Member(index, plant, config)


def _groups(members: Sequence[_Member]) -> list[list[_Member]]:
    """Members grouped by what must be common to step together: plant (with its start and reference),
    episode rule, step budget, hyperparameters, threads, training scenario (whose draws differ per
    agent, by its seed) and observation."""
    groups: list[tuple[tuple[object, ...], list[_Member]]] = []
    for m in members:
        c = m.config
        key = (m.plant, c.episode, c.total_steps, c.hyper, c.threads, c.scenario, c.observation)
        for k, group in groups:
            if k == key:
                group.append(m)
                break
        else:
            groups.append((key, [m]))
    return [group for _, group in groups]


class _Plants:
    """The environments of a group: states (P, n_x), stepped and observed in batch."""

    def __init__(
        self,
        plant: Plant,
        configs: Sequence[AgentConfig],
        rng: np.random.Generator,
        rows: Rows | None = None,
    ) -> None:
        # ``rows``: where these agents lie in their group (the group's draws are read there).
        self.plant, self.rng, c0 = plant, rng, configs[0]
        self.rows = Rows.whole(len(configs)) if rows is None else rows
        self.weights = StackedRewardWeights.stack([c.reward for c in configs])
        self.observer = observer_class(c0.observation)(plant, self.weights.K)
        self.episode_steps = c0.episode.episode_steps
        self.box = initial_state_box(plant, c0.episode) if c0.episode.random_init else None
        self.reference = np.asarray(plant.y_ref, dtype=float)
        self.x = np.empty((len(configs), plant.n_x))
        found = [c.training_draws(plant) for c in configs]
        self.draws = None if c0.scenario is None else [d for d in found if d is not None]
        self.scenario = _Scenario(plant, self.weights) if self.draws is not None else None

    def reset(self, out: np.ndarray) -> None:
        """Start new episodes; write the first observations into ``out`` (P, observation_size)."""
        if self.box is None:
            self.x = np.tile(np.asarray(self.plant.x0, dtype=float), (len(self.x), 1))
        elif self.draws is None or not self.draws[0].start:
            drawn = self.rng.uniform(*self.box, size=(self.rows.size, self.plant.n_x))  # the group's
            self.x = drawn[self.rows.slice]
        if self.scenario is None or self.draws is None:
            self.observer.reset(self.x, self.reference, out=out)
            return
        self.x = self.scenario.start(self.draws, self.x, self.reference)
        self.scenario.reset(self.observer, self.x, out)

    def step(self, action: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Apply normalised actions (P, n_u); observations into ``out``; returns the rewards (P,)."""
        u = self.plant.saturate(scale_action(self.plant, self.observer.command(action)))  # as the env
        if self.scenario is not None:
            self.x, o = self.scenario.step(self.observer, self.x, u, out)
            return batch_reward(self.weights, o.e, o.e_dot, o.m, u)
        self.x = self.plant.step(self.x, u)
        o = self.observer
        o.observe(self.x, self.reference, out=out)
        return batch_reward(self.weights, o.e, o.e_dot, o.m, u)


class _Scenario:
    """The episodes of a group trained under a scenario: per agent its own drawn truth (the plant's
    update evaluated with parameter arrays of shape (P,)), start, reference and disturbances, the
    disturbances applied as :func:`bench.core.harness.simulate` applies them
    (:class:`~controllers.td3.env.TrainingDraws`)."""

    def __init__(self, plant: Plant, weights: StackedRewardWeights) -> None:
        self.plant, self.episode, self.k = plant, 0, 0
        self.truths: list[dict[str, np.ndarray]] = []
        """Per episode started, the drawn parameters of every agent (name -> (P,)) and, where the
        scenario draws a step, impulse, ramp or sequence load, its columns
        (:meth:`~scenarios.loads.DrawnLoad.columns`, name -> (P,))."""
        self.params: dict[str, np.ndarray] = {}
        self.reference: np.ndarray = np.asarray(plant.y_ref, dtype=float)
        self.dist = Disturbances()
        self.true_observer = BatchErrorObserver(plant, weights.K)

    def start(self, draws: Sequence[TrainingDraws], x: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """Draw the next episode of every agent; its initial states (P, n_x) (``x`` unless drawn)."""
        episodes = [d.draw(self.episode) for d in draws]
        self.episode, self.k = self.episode + 1, 0
        self.params = {n: np.array([e.truth.params[n] for e in episodes]) for n in self.plant.params}
        loads = [e.load.columns(self.plant.input_names) for e in episodes if e.load is not None]
        drawn = {n: np.array([load[n] for load in loads]) for n in (loads[0] if loads else ())}
        self.truths.append({f"{TRUTH_PREFIX}{n}": v for n, v in self.params.items()} | drawn)
        self.reference = np.stack([e.reference for e in episodes]) if draws[0].reference else reference
        self.dist = _stacked([e.disturbances for e in episodes])
        return np.stack([e.x0 for e in episodes]) if draws[0].start else x

    def reset(self, observer: BatchErrorObserver, x: np.ndarray, out: np.ndarray) -> None:
        if self.dist.noise_z is not None:
            self.true_observer.reset(x, self.reference)
        observer.reset(self.dist.measured(x, 0), self.reference, out=out)

    def step(
        self, observer: BatchErrorObserver, x: np.ndarray, u: np.ndarray, out: np.ndarray
    ) -> tuple[np.ndarray, BatchErrorObserver]:
        """The next states (P, n_x) and the observer whose e, e', m the reward scores (the true state's)."""
        dist, k = self.dist, self.k
        x = self.plant.step(x, u if dist.load is None else u + dist.load[k], self.params)
        if dist.process is not None:
            x = x + dist.process[k]
        self.k = k = k + 1
        observer.observe(dist.measured(x, k), self.reference, out=out)
        if dist.noise_z is None:
            return x, observer
        self.true_observer.observe(x, self.reference)
        return x, self.true_observer


def _stacked(parts: Sequence[Disturbances]) -> Disturbances:
    """The disturbances of P agents in one record: per-sample arrays (steps, P, ...), per-state
    standard deviations (P, n_x), so that :meth:`Disturbances.measured` and ``load[k]`` act on the
    batch (the parts a scenario has are the same for every agent)."""
    fields: dict[str, np.ndarray | None] = {}
    for name in ("noise_z", "load", "process"):
        values = [getattr(d, name) for d in parts]
        fields[name] = None if values[0] is None else np.stack(values, axis=1)
    for name in ("noise_abs", "noise_rel"):
        values = [getattr(d, name) for d in parts]
        fields[name] = None if values[0] is None else np.stack(values)
    return Disturbances(**fields)


@contextmanager
def _flushed_denormals(flush: bool) -> Iterator[None]:
    # Adam's moments of units whose gradient vanished decay through the subnormal range, where every
    # arithmetic instruction takes a slow microcode path (~15 % of the training time); flushing them
    # to zero changes no value above 1.2e-38. The flag is per thread and torch's worker threads copy
    # it only when they are created, so with more than one thread flushing would make the bits depend
    # on the process's history: it is used single-threaded only. Torch's default (off) is restored.
    torch.set_flush_denormal(flush)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def _generators(members: Sequence[_Member]) -> tuple[np.random.Generator, torch.Generator]:
    env_seq, learner_seq = np.random.SeedSequence([m.config.seed for m in members]).spawn(2)
    gen = torch.Generator().manual_seed(int(learner_seq.generate_state(1, np.uint64)[0]))
    return np.random.default_rng(env_seq), gen


@dataclass
class _GroupRun:
    """What training one group (or one shard of it) produced."""

    networks: Networks
    """The trained networks of its agents."""
    updates: int
    """Gradient steps made (the same for every agent)."""
    returns: list[np.ndarray]
    """Per finished episode, the returns of all agents (P,)."""
    episode_ends: list[int]
    """Per finished episode, the group's step count at its end."""
    seconds: float
    truths: list[dict[str, np.ndarray]] = dataclasses.field(default_factory=list)
    """Per episode started under a training scenario, its curve columns of what was drawn: the
    parameters (``truth.<name>``) and the load (column -> (P,))."""
    workers: int = 1
    """Processes the group trained on."""


class _Progress:
    """Where a group's training reports: agent-steps made, and each finished episode's mean return."""

    def __init__(self, bar: tqdm | None, on_steps: Callable[[int], None] | None) -> None:
        self.bar, self.on_steps = bar, on_steps

    def steps(self, count: int) -> None:
        if self.bar is not None:
            self.bar.update(count)
        if self.on_steps is not None:
            self.on_steps(count)

    def episode(self, episodes: int, mean_return: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix(episodes=episodes, mean_return=f"{mean_return:.4g}")


def _train_group(members: Sequence[_Member], rows: Rows, init: Networks, progress: _Progress) -> _GroupRun:
    """Train the agents ``rows`` of the group ``members`` (all of them, or one shard), from the
    networks ``init`` (theirs only). Every draw of the group's generators is made at the group's
    size and read at ``rows`` (:class:`~controllers.td3.population_td3.Rows`)."""
    plant, hyper, steps = members[0].plant, members[0].config.hyper, members[0].config.total_steps
    rng, gen = _generators(members)
    envs = _Plants(plant, [m.config for m in members[rows.slice]], rng, rows)
    P, n_u, G, mine = rows.count, plant.n_u, rows.size, rows.slice
    layout = ReplayLayout(envs.observer.observation_size, n_u)
    learner = PopulationTD3(P, layout, hyper, gen, rows)
    learner.networks.put(0, init)
    row = np.zeros((P, layout.width), dtype=np.float32)  # the transition being assembled
    row_t = torch.from_numpy(row)
    obs, next_obs = row[:, layout.obs], row[:, layout.next_obs]
    envs.reset(out=obs)
    sigma, returns, ends = hyper.exploration_noise, [], []
    episode_return, k = np.zeros(P), 0
    start = time.perf_counter()
    with torch.inference_mode(), _flushed_denormals(torch.get_num_threads() == 1):
        for t in range(1, steps + 1):
            if t <= hyper.learning_starts:  # SB3 samples the action space while num_timesteps < it
                action = rng.uniform(-1.0, 1.0, size=(G, n_u)).astype(np.float32)[mine]
            else:
                action = learner.act(row_t[:, layout.obs])
            action = np.clip(action + rng.normal(0.0, sigma, size=(G, n_u))[mine], -1.0, 1.0)
            reward = envs.step(action, out=next_obs)
            row[:, layout.action], row[:, layout.reward] = action, reward[:, None]
            learner.replay.add(row_t)
            episode_return += row[:, layout.reward.start]  # the float32 reward, as SB3's log sums it
            k += 1
            if k == envs.episode_steps:  # a timeout: stored as non-terminal, next_obs kept
                returns.append(episode_return.copy())
                ends.append(t)
                progress.episode(len(ends), float(episode_return.mean()))
                episode_return[:], k = 0.0, 0
                envs.reset(out=obs)
            else:
                obs[:] = next_obs
            if t > hyper.learning_starts:
                for _ in range(hyper.gradient_steps):
                    learner.update()
            progress.steps(P)
    truths = [] if envs.scenario is None else envs.scenario.truths
    seconds = time.perf_counter() - start
    return _GroupRun(learner.networks, learner.updates, returns, ends, seconds, truths)


def _records(
    members: Sequence[_Member], run: _GroupRun, models: Sequence[SplitLRTD3]
) -> list[PopulationAgent]:
    out = []
    group = tuple((m.config.plant_name, m.config.hash(), m.config.seed) for m in members)
    steps = members[0].config.total_steps
    for p, (m, model) in enumerate(zip(members, models, strict=True)):
        run.networks.export_sb3(p, model)
        model.num_timesteps, model._n_updates = steps, run.updates
        columns: dict[str, Any] = {
            "episode": np.arange(1, len(run.episode_ends) + 1),
            "steps": run.episode_ends,
            "return": [float(r[p]) for r in run.returns],
        }
        for name in run.truths[0] if run.truths else ():
            columns[name] = [float(t[name][p]) for t in run.truths[: len(run.returns)]]
        curve = pd.DataFrame(columns, columns=curve_columns(m.config))
        agent = PopulationAgent(
            model, curve, m.config, m.config.hash(), run.seconds, steps, group, p, run.workers
        )
        out.append(agent)
    return out


def check_replay(size: int, buffer: int) -> None:
    """Refuse a group of ``size`` agents whose replay buffers of ``buffer_size`` transitions each would
    hold more than :data:`common.limits.MAX_REPLAY` transitions in memory (one tensor for the group).

    Raises
    ------
    ConfigError
        Saying how many transitions, the bound, and what to lower.
    """
    if size * buffer > MAX_REPLAY:
        raise ConfigError(
            f"{size} agents trained together with buffer_size {buffer} would hold "
            f"{size * buffer:,} replay transitions in memory, more than {MAX_REPLAY:,}: "
            "train fewer agents at once or lower buffer_size"
        )


def train_population(
    specs: Sequence[AgentSpec],
    hyper: TD3Hyperparameters | None = None,
    *,
    total_steps: int | None = None,
    threads: int = 1,
    progress: bool = False,
    on_steps: Callable[[int], None] | None = None,
    workers: int = 1,
) -> list[PopulationAgent]:
    """Train one TD3 agent per specification, in batched groups, in this process or sharded over
    worker processes.

    Parameters
    ----------
    specs : sequence of AgentConfig or (Plant, str, int)
        Per agent its configuration (trainer ``population``; any plant, K and weights), or
        ``(plant, preset name, seed)``. Agents whose plant, episode rule, step budget,
        hyperparameters and thread count agree are trained together as one group; groups are trained
        one after another.
    hyper, total_steps, threads
        For the ``(plant, preset, seed)`` specifications only (a configuration carries its own): the
        hyperparameters (the paper's if omitted), the environment steps per agent (``None``: the
        preset's ``episodes * episode_steps``) and ``torch.set_num_threads`` during training
        (restored afterwards; fixed, since the count changes the bits).
    progress : bool
        Show a progress bar per group on stderr (agent-steps/s, episodes, mean return).
    on_steps : callable, optional
        Called with the agent-steps a group made since the last call: after every environment step
        (the group's size), or with ``workers`` every few dozen steps of a shard; e.g. to report
        progress to another process; it should be cheap.
    workers : int
        Processes per group: 1 (default) trains each group in this process; more cut each group
        into as many contiguous shards (:mod:`controllers.td3.shards`), each trained
        single-threaded in a process of its own, to the same bits as one group trained in one
        single-threaded process. Needs ``threads`` 1 (each worker is one thread; a configuration
        of more threads is refused); a group whose plant cannot be pickled trains here.

    Returns
    -------
    list of PopulationAgent
        In the order of ``specs``: the SB3 model, the training curve, the configuration, its hash and
        the agent's group. ``seconds`` is the wall time of the whole group, so ``steps_per_second``
        is per agent; the group's aggregate rate is that times its size.
    """
    hyper = TD3Hyperparameters() if hyper is None else hyper
    if not specs:
        raise ConfigError("train_population needs at least one agent configuration")
    if total_steps is not None:
        total_steps = validate.integer(total_steps, "total_steps", low=1, high=MAX_TRAIN_STEPS)
    threads = validate.integer(threads, "threads", low=1, high=MAX_THREADS)
    workers = validate.integer(workers, "workers", low=1, high=MAX_THREADS)
    groups = _groups([_member(i, spec, hyper, total_steps, threads) for i, spec in enumerate(specs)])
    for members in groups:
        check_replay(len(members), members[0].config.hyper.buffer_size)
        if workers > 1 and members[0].config.threads != 1:
            raise ConfigError(
                f"workers={workers} trains each shard in a single-threaded process of its own, so the "
                f"agents' threads must be 1, not {members[0].config.threads} (the count is part of "
                "what made the bits); use threads=1, or workers=1 for torch's threads"
            )
    by_index: dict[int, PopulationAgent] = {}
    previous_threads = torch.get_num_threads()
    try:
        for members in groups:
            torch.set_num_threads(members[0].config.threads)
            records = _group(members, progress, on_steps, workers)
            by_index.update((m.index, r) for m, r in zip(members, records, strict=True))
    finally:
        torch.set_num_threads(previous_threads)
    return [by_index[i] for i in range(len(specs))]


def _group(
    members: Sequence[_Member], progress: bool, on_steps: Callable[[int], None] | None, workers: int
) -> list[PopulationAgent]:
    steps, P = members[0].config.total_steps, len(members)
    # SB3's own constructor gives each agent its initial weights, and later holds the trained ones.
    models = [build_model(make_env(m.config, m.plant), m.config.hyper, m.config.seed) for m in members]
    obs_shape, act_shape = models[0].observation_space.shape, models[0].action_space.shape
    assert obs_shape is not None and act_shape is not None  # Box spaces
    layout = ReplayLayout(int(obs_shape[0]), int(act_shape[0]))
    networks = Networks.zeros(P, layout, tuple(members[0].config.hyper.hidden))
    for p, model in enumerate(models):
        networks.load_sb3(p, model)
    desc = f"{members[0].plant.name} x{P}"
    bar = tqdm(
        total=steps * P, unit="agent-step", unit_scale=True, desc=desc, disable=not progress, file=sys.stderr
    )
    shard_rows = shards.split(P, workers)
    with bar:
        report = _Progress(bar, on_steps)
        # A plant made in a script (a lambda in it) cannot travel to a worker: its group trains here.
        if len(shard_rows) > 1 and picklable(members):
            run = _sharded(members, shard_rows, networks, report)
        else:
            run = _train_group(members, Rows.whole(P), networks, report)
    return _records(members, run, models)


def _sharded(
    members: Sequence[_Member], shard_rows: Sequence[Rows], networks: Networks, report: _Progress
) -> _GroupRun:
    """Train ``shard_rows`` of the group in worker processes (:mod:`controllers.td3.shards`) and put
    the group's record together: the shards' networks into ``networks``, returns and draws side by
    side in agent order. ``seconds`` is the wall time here, the workers' start included."""
    start = time.perf_counter()
    tasks = [(members, rows, networks.rows(rows)) for rows in shard_rows]
    runs = shards.run(_train_shard, tasks, report.steps)
    for rows, run in zip(shard_rows, runs, strict=True):
        networks.put(rows.start, run.networks)
    first = runs[0]
    returns = [np.concatenate([r.returns[i] for r in runs]) for i in range(len(first.returns))]
    truths = [
        {name: np.concatenate([r.truths[i][name] for r in runs]) for name in drawn}
        for i, drawn in enumerate(first.truths)
    ]
    seconds = time.perf_counter() - start
    return _GroupRun(networks, first.updates, returns, first.episode_ends, seconds, truths, len(runs))


def _train_shard(task: tuple[Sequence[_Member], Rows, Networks], reporter: shards.Reporter) -> _GroupRun:
    """A worker's shard (see :func:`_sharded`), single-threaded as :func:`train_population` checked."""
    members, rows, init = task
    torch.set_num_threads(1)
    return _train_group(members, rows, init, _Progress(None, reporter))


def measure_throughput(
    population: int,
    steps: int = 2000,
    *,
    plant: str = "first_order",
    preset: str = "table1-1",
    threads: int = 1,
    learning_starts: int = 128,
    workers: int = 1,
) -> float:
    """Aggregate training throughput in agent-steps/s, one gradient step per environment step.

    Trains ``population`` agents (seeds 0 ... P-1) for ``steps`` steps with ``learning_starts``
    small, so that nearly every step carries a gradient step, and divides ``P * steps`` by the wall
    time of the training loop (model building and export excluded, as in SB3's ``learn`` timing;
    with ``workers`` > 1 the workers' start and the networks' way to them and back included).
    """
    hyper = TD3Hyperparameters(learning_starts=learning_starts)
    system = make_plant(plant)
    specs = [(system, preset, seed) for seed in range(population)]
    agents = train_population(specs, hyper, total_steps=steps, threads=threads, workers=workers)
    return population * steps / agents[0].seconds
