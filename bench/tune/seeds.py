"""``bench tune --seeds N``: every candidate trained on N training seeds and judged on all of them.

Seeds
-----
The training seeds of a tune are ``seed, seed + 1, ..., seed + N - 1`` (``--seed`` is the first,
:func:`training_seeds`); they are part of the tune's identity where ``N > 1`` (a one-seed tune's
identity is the one it always was). Each candidate (its K and weights) is trained once per seed, and
the ``B`` candidates of a batch on their ``N`` seeds are one population of ``B x N`` agents
(:func:`controllers.td3.population.train_population` groups configurations that differ in reward and
seed only), candidate-major: agent ``i N + j`` is candidate ``i`` on seed ``j``. The agents of one
seed start from the same initial weights, so within a seed the candidates differ by their reward
only, as in a one-seed tune. A batch holds at most :data:`common.limits.MAX_POPULATION` agents:
``--batch`` x ``--seeds`` above it is refused (:func:`check_population`), not split.

Feasibility
-----------
A candidate meets the spec when it holds on at least the fraction ``F`` (``--fraction``, default
0.9) of its *runs*: in a nominal tune its ``N`` agents, each run once at the test condition; under
``--scenario`` its ``(seed, episode)`` runs pooled, ``N`` times the scenario's episodes. With ``s``
successes of the ``n`` judged runs and ``k = ceil(F n)`` (:func:`bench.tune.scenario.required_count`)
the candidate is feasible when ``s >= k``: with 3 seeds and the default 0.9, ``k = ceil(2.7) = 3``,
every seed; ``--fraction 0.6`` asks 2 of 3.

The Optuna constraints are those of a scenario tune (:func:`bench.tune.scenario.scenario_margins`)
over the runs: per spec margin (``settled`` first) its F-quantile, the ``k``-th smallest, and
``success = (k - s) / n``, so that every constraint <= 0 is exactly ``s >= k``. The objective is the
mean ``CE_abs`` over the judged runs (``inf`` where one leaves it undefined), and the metric columns
of ``trials.csv`` are the means (:func:`pool`).

Spread
------
Each trial keeps, per seed, its agent's hash and evaluation (``per_seed`` in its user attributes,
:func:`per_seed`): ``met`` (that agent alone meets the spec: at the test condition, or on at least
``F`` of its own episodes), its metrics and margins. ``trials.csv`` adds ``seeds_met`` (how many of
the ``N``), ``CE_abs_sd`` (sample standard deviation, ``ddof = 1``), ``CE_abs_min`` and
``CE_abs_max`` over the seeds where ``CE_abs`` is defined, and per seed ``S`` the columns
``met_seed<S>`` (1 or 0), ``CE_abs_seed<S>`` and, under a scenario, ``success_seed<S>``
(:func:`seed_cells`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.tune.judge import OBJECTIVE, RESULT_METRICS, Evaluation, Judge
from bench.tune.scenario import judge_episodes
from bench.tune.study import violation
from common import validate
from common.errors import ConfigError
from common.limits import MAX_POPULATION, MAX_SEED

if TYPE_CHECKING:
    from controllers.td3.population import PopulationAgent

MAX_SEEDS = 16
"""Training seeds per candidate (``--seeds``): each is a training of every candidate."""


def training_seeds(first: int, count: object) -> tuple[int, ...]:
    """The seeds ``first, first + 1, ..., first + count - 1`` of ``--seed first --seeds count``.

    Raises
    ------
    ConfigError
        If ``count`` is not an integer in ``[1, MAX_SEEDS]`` or the last seed passes
        :data:`common.limits.MAX_SEED`.
    """
    n = validate.integer(count, "--seeds", low=1, high=MAX_SEEDS)
    if first + n - 1 > MAX_SEED:
        raise ConfigError(
            f"--seed {first} with --seeds {n} trains the seeds {first} to {first + n - 1}, beyond the "
            f"largest seed {MAX_SEED}; give a smaller --seed"
        )
    return tuple(range(first, first + n))


def check_population(batch: int, seeds: int) -> None:
    """Refuse a batch whose ``batch x seeds`` agents (one population) pass
    :data:`common.limits.MAX_POPULATION`.

    Raises
    ------
    ConfigError
        Naming both numbers and the bound.
    """
    if batch * seeds > MAX_POPULATION:
        raise ConfigError(
            f"--batch {batch} with --seeds {seeds} trains {batch * seeds} agents in one population, more "
            f"than {MAX_POPULATION}: lower --batch (at most {MAX_POPULATION // seeds} with {seeds} seeds) "
            "or --seeds"
        )


def pool(
    judge: Judge, seeds: Sequence[int], rows: Sequence[Sequence[Mapping[str, Any]]], fraction: float
) -> Evaluation:
    """A candidate's evaluation on all its seeds: the metric rows of its agents (``rows[j]``: those of
    seed ``seeds[j]``, :meth:`bench.tune.judge.Judge.rows`) judged pooled, as one scenario tune's
    episodes are (:func:`bench.tune.scenario.judge_episodes` with ``fraction``): the means, the
    F-quantile margins and ``success`` of the module docstring. Under a scenario the evaluation's
    ``scenario`` holds the pooled success, the runs judged and their verdicts, seed after seed."""
    runs = [row for of_seed in rows for row in of_seed]
    if judge.scenario is None:
        names = [f"seed {s}" for s in seeds]
        what = "seeds"
    else:
        names = [
            f"seed {s} episode {i}"
            for s, of_seed in zip(seeds, rows, strict=True)
            for i in range(len(of_seed))
        ]
        what = "runs (seed, episode)"
    judged = judge_episodes(judge.spec, runs, fraction, RESULT_METRICS, runs=what, names=names)
    found = None
    if judge.scenario is not None:
        found = {"success": judged.success, "judged": judged.judged, "verdicts": list(judged.verdicts)}
    return Evaluation(judged.metrics, judged.margins, found)


def per_seed(agents: Sequence[PopulationAgent], runs: Sequence[Evaluation]) -> list[dict[str, Any]]:
    """The ``per_seed`` user attribute of a trial: for each of its agents (in seed order) the seed,
    the agent's hash, ``met`` (its own evaluation ``runs[j]`` has every margin <= 0), its metrics and
    ``notes``, its margins and, under a scenario, its ``success`` and episodes ``judged``."""
    records = []
    for agent, run in zip(agents, runs, strict=True):
        record: dict[str, Any] = {
            "seed": agent.config.seed,
            "agent_hash": agent.config_hash,
            "met": violation(run.margins) == 0,
            "metrics": {k: run.metrics[k] for k in (*RESULT_METRICS, "notes")},
            "margins": run.margins,
        }
        if run.scenario is not None:
            record |= {"success": run.scenario["success"], "judged": run.scenario["judged"]}
        records.append(record)
    return records


def seed_columns(seeds: Sequence[int], scenario: bool) -> list[str]:
    """The columns :func:`seed_cells` adds to ``trials.csv`` for a tune of ``seeds`` (none for one)."""
    if len(seeds) < 2:
        return []
    columns = ["seeds_met", f"{OBJECTIVE}_sd", f"{OBJECTIVE}_min", f"{OBJECTIVE}_max"]
    for s in seeds:
        columns += [f"met_seed{s}", f"{OBJECTIVE}_seed{s}"]
        if scenario:
            columns.append(f"success_seed{s}")
    return columns


def seed_cells(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """The cells of :func:`seed_columns` of one trial from its ``per_seed`` records."""
    values = [float(r["metrics"][OBJECTIVE]) for r in records]
    defined = np.array([v for v in values if math.isfinite(v)])
    cells: dict[str, Any] = {
        "seeds_met": sum(1 for r in records if r["met"]),
        f"{OBJECTIVE}_sd": float(np.std(defined, ddof=1)) if len(defined) > 1 else math.nan,
        f"{OBJECTIVE}_min": float(defined.min()) if len(defined) else math.nan,
        f"{OBJECTIVE}_max": float(defined.max()) if len(defined) else math.nan,
    }
    for r, value in zip(records, values, strict=True):
        s = r["seed"]
        cells |= {f"met_seed{s}": int(r["met"]), f"{OBJECTIVE}_seed{s}": value}
        if "success" in r:
            cells[f"success_seed{s}"] = r["success"]
    return cells
