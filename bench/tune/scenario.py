"""``bench tune --scenario S``: each candidate judged on the episodes of a scenario, the spec held by
a stated fraction of them.

Episodes
--------
The episodes are those of ``bench robust --scenario S --episodes N --seed SEED`` at the tune's
horizon: :func:`bench.core.grid.draw_grid` of the scenario with the tune's ``--seed``, run by
:func:`bench.core.grid.run_loops` (the robust runner itself), each agent designed on the nominal plant and
the truth drawn per episode. The draws depend only on the scenario, the plant, the horizon and the
seed, so every candidate of a tune sees the identical episodes (common random numbers), and
``best.json``'s ``robust_command`` gives back the same episodes for the best agent beside pid, place,
lqr and mpc.

Feasibility
-----------
Each episode is judged with :meth:`bench.core.spec.Spec.judge` (success: not stopped, settled within the
horizon, every constraint held) and gets the spec's margins (:meth:`bench.core.spec.Spec.margins`).
Episodes that are not judged (a step below the scenario's ``min_step``) are left out: ``n`` is the
number judged, and every statistic below is over them. With ``s`` successes and the required count
``k = ceil(F n)`` (``F`` read as the decimal it is written as, so that ``0.7 x 10`` is 7, not 8), the
candidate is **feasible when s >= k**: the spec holds on at least the fraction ``F`` of the episodes.

The trial's Optuna constraints (:func:`scenario_margins`) say how far it is from that:

* per spec constraint, and ``settled``, the *F-quantile* of that margin over the episodes: the
  ``k``-th smallest, the value that at least ``k`` episodes do not exceed (numpy's ``inverted_cdf``
  quantile, with ``k`` counted exactly);
* ``success``: ``(k - s) / n``, the share of episodes missing from the required count (``F - s/n``
  where ``F n`` is whole).

If ``s >= k`` then every constraint holds on at least ``k`` episodes, so every quantile is <= 0: all
constraints <= 0 is exactly ``s >= k``, while TPE still sees how far each constraint is. If no episode
is judged, every margin is ``+inf`` (the candidate is infeasible) and the success fraction is NaN.

With ``--seeds N`` the episodes of the candidate's N agents (the same episodes for each) are judged
pooled, as ``N x`` the episodes of one agent (:func:`bench.tune.seeds.pool`): ``n`` counts the
judged (seed, episode) runs, and every statistic here is over them.

Objective and metrics
---------------------
The metric columns of a scenario tune (``trials.csv``, ``best.json``) are the **means over the
judged episodes**, NaN where any of them leaves the metric undefined; the objective is the mean
``CE_abs``, ``inf`` where it is NaN (a stopped episode), as for a nominal tune.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.core.spec import SETTLED, Spec
from common import validate
from common.errors import ConfigError
from common.limits import MAX_EPISODES

if TYPE_CHECKING:
    from bench.core.config import RunArguments
    from controllers import Controller
    from plants import Plant
    from scenarios.episodes import Episode
    from scenarios.model import Scenario

DEFAULT_EPISODES = 20
"""Episodes per candidate (``--episodes``)."""
DEFAULT_FRACTION = 0.9
"""Share of the judged episodes that must meet the spec (``--fraction``)."""
SUCCESS = "success"
"""The margin (Optuna constraint) of the success count: ``(ceil(F n) - s) / n``."""


@dataclass(frozen=True)
class TuneScenario:
    """The scenario a tune judges its candidates on (plain data: a plan is pickled to Ray workers)."""

    arg: str
    """The scenario as the user named it (a library name or a ``.toml`` path): the commands use it."""
    data: Mapping[str, Any]
    """:meth:`scenarios.model.Scenario.to_dict` of the scenario resolved for the plant and named by its
    identity (:func:`scenarios.library.identified`), without its ``source`` (a file's place is not its
    content)."""
    episodes: int
    fraction: float

    @property
    def name(self) -> str:
        return str(self.data["name"])

    @property
    def min_step(self) -> float:
        return float(self.data["min_step"])

    def model(self) -> Scenario:
        """The scenario as a :class:`~scenarios.model.Scenario`."""
        from scenarios.model import parse_scenario

        return parse_scenario(dict(self.data), source=f"the tune's scenario {self.name!r}")

    def identity(self) -> dict[str, Any]:
        """What the evaluation adds to the tune's identity (compared on resume)."""
        return {"scenario": dict(self.data), "episodes": self.episodes, "fraction": self.fraction}


def resolve_scenario(
    scenario: str | None, episodes: object, fraction: object, plant: Plant, horizon: int, seed: int
) -> TuneScenario | None:
    """Validate ``--scenario``, ``--episodes`` and ``--fraction``; the episodes are drawn once, so that a
    scenario this plant cannot draw is refused before anything is written.

    Raises
    ------
    ConfigError
        An unknown scenario (listing the valid ones), episodes outside ``[1, MAX_EPISODES]``, a fraction
        outside ``(0, 1]``, or ``--episodes`` / ``--fraction`` without ``--scenario``.
    """
    import json

    from bench.core.grid import draw_grid
    from scenarios.library import identified, load_scenario

    if scenario is None:
        if episodes is not None or fraction is not None:
            raise ConfigError(
                "--episodes and --fraction apply to a tune with --scenario (--fraction also to one with "
                "--seeds 2 or more); give --scenario S"
            )
        return None
    arg = validate.text(scenario, "--scenario")
    resolved = identified(load_scenario(arg), plant.name)  # a user's "combined" is not the library's
    data = resolved.to_dict()
    data.pop("source")
    count = validate.integer(
        DEFAULT_EPISODES if episodes is None else episodes, "--episodes", low=1, high=MAX_EPISODES
    )
    chosen = TuneScenario(arg, json.loads(json.dumps(data)), count, resolve_fraction(fraction))
    chosen.model()  # the form every batch reads back, so that nothing fails after work
    draw_grid(resolved, plant, horizon, seed=seed, episodes=count)  # its messages name file and key
    return chosen


def resolve_fraction(fraction: object) -> float:
    """``--fraction``, in ``(0, 1]``; :data:`DEFAULT_FRACTION` where it is not given."""
    share = DEFAULT_FRACTION if fraction is None else fraction
    return validate.number(share, "--fraction", low=0, low_open=True, high=1)


def required_count(fraction: float, n: int) -> int:
    """``ceil(F n)``, with ``F`` the decimal it is written as (``repr``): 0.7 of 10 is 7."""
    return math.ceil(Fraction(repr(float(fraction))) * n)


def quantile_margin(values: Sequence[float], fraction: float) -> float:
    """The F-quantile of ``values``: the ``ceil(F n)``-th smallest, which at least ``ceil(F n)`` values
    do not exceed (numpy's ``inverted_cdf``; the count is taken exactly, :func:`required_count`);
    ``+inf`` for no values."""
    if not len(values):
        return math.inf
    return float(np.sort(np.asarray(values, dtype=float))[required_count(fraction, len(values)) - 1])


def scenario_margins(spec: Spec, rows: Sequence[Mapping[str, Any]], fraction: float) -> dict[str, float]:
    """The Optuna constraints of a candidate from its judged episodes' metric ``rows`` (see the module
    docstring): per spec margin (``settled`` first) its F-quantile, then :data:`SUCCESS`."""
    per_episode = [spec.margins(row) for row in rows]
    names = [SETTLED, *(str(c) for c in spec.constraints)]
    margins = {name: quantile_margin([m[name] for m in per_episode], fraction) for name in names}
    n = len(rows)
    successes = sum(1 for row in rows if spec.judge(row)[0])
    margins[SUCCESS] = (required_count(fraction, n) - successes) / n if n else math.inf
    return margins


@dataclass(frozen=True)
class Judged:
    """A candidate's episodes, judged (:func:`judge_episodes`)."""

    metrics: dict[str, Any]
    """Mean of each metric over the judged episodes (NaN where any is undefined), and ``notes``."""
    margins: dict[str, float]
    """:func:`scenario_margins`."""
    success: float
    """Share of the judged episodes that meet the spec (NaN when none is judged)."""
    judged: int
    verdicts: tuple[float | None, ...]
    """Per episode, in order: 1.0 success, 0.0 failure, ``None`` not judged."""


def judge_episodes(
    spec: Spec,
    rows: Sequence[Mapping[str, Any]],
    fraction: float,
    metrics: Sequence[str],
    *,
    runs: str = "episodes",
    names: Sequence[str] | None = None,
) -> Judged:
    """Judge every episode's metric row; summarise the judged ones (means of ``metrics``).

    ``runs`` names the rows in the notes (``"2 of 3 judged episodes meet the spec"``), ``names`` each
    row in the note of the first failure (default ``episode <i>``): a tune of several training seeds
    judges its agents' rows pooled (:func:`bench.tune.seeds.pool`)."""
    verdicts = [spec.judge(row) for row in rows]
    judged = [row for row, (ok, _) in zip(rows, verdicts, strict=True) if ok is not None]
    n, successes = len(judged), sum(1 for ok, _ in verdicts if ok)
    means = {m: float(np.mean([float(r[m]) for r in judged])) if n else math.nan for m in metrics}
    notes = [f"{successes} of {n} judged {runs} meet the spec"]
    if n < len(rows):
        notes.append(f"{len(rows) - n} not judged")
    failed = [(i, why) for i, (ok, why) in enumerate(verdicts) if ok is False]
    if failed:
        first = f"episode {failed[0][0]}" if names is None else names[failed[0][0]]
        notes.append(f"{first}: {failed[0][1]}")
    return Judged(
        metrics=means | {"notes": "; ".join(notes)},
        margins=scenario_margins(spec, judged, fraction),
        success=successes / n if n else math.nan,
        judged=n,
        verdicts=tuple(None if ok is None else float(ok) for ok, _ in verdicts),
    )


def scenario_loops(scenario: TuneScenario, plant: Plant, horizon: int, seed: int) -> list[Episode]:
    """The loops of the scenario's episodes, drawn as ``bench robust`` draws them
    (:func:`bench.core.grid.draw_grid`, no grid, no nominal counterparts)."""
    from bench.core.grid import draw_grid, loops_of

    drawn = draw_grid(scenario.model(), plant, horizon, seed=seed, episodes=scenario.episodes)
    loops, _ = loops_of(drawn, plant, counterparts=False)
    return loops


def episode_rows(
    controller: Controller, loops: Sequence[Episode], plant: Plant, horizon: int, min_step: float
) -> list[dict[str, Any]]:
    """The metric row of each loop, run by the robust runner (:func:`bench.core.grid.run_loops`, in this
    process)."""
    from bench.core.grid import run_loops

    (runs,) = run_loops([controller], loops, plant=plant, steps=horizon, min_step=min_step)
    return [row for _, row in runs]


def robust_words(scenario: TuneScenario, seed: int, spec: Spec) -> list[str]:
    """The options a stored agent's ``bench run`` gains as the tune's ``bench robust``: its scenario,
    episodes, seed and spec."""
    words = ["--scenario", scenario.arg, "--episodes", str(scenario.episodes), "--seed", str(seed)]
    return [*words, "--spec", spec.text]


def robust_command(arguments: RunArguments, scenario: TuneScenario, seed: int, spec: Spec) -> str:
    """The ``bench robust`` of a stored agent's run (:class:`bench.core.config.RunArguments`): the
    same agent beside pid, place, lqr and mpc on the tune's scenario, episodes and seed, judged on the
    tune's spec."""
    return shlex.join(["bench", "robust", *arguments.words(), *robust_words(scenario, seed, spec)])
