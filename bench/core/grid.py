"""The episodes of ``bench robust`` and the loops that run them: the robustness grid, the drawn
episodes, their nominal counterparts, and every controller on every loop, on one or several processes.

The grid (``--vary plant.<param>=lo:hi:n``) changes the simulated plant (the truth) only: the
controllers are still designed on the nominal plant. At each of the ``n`` values
(``numpy.linspace(lo, hi, n)``) the scenario's episodes are drawn as without the grid, and the
parameter is then set to the value (:func:`bench.scenario.draw_episodes`'s ``truth_overrides``), so
every value sees the same initial states, references and disturbances (common random numbers across
the grid as across controllers).

The loops can run on several processes (:func:`run_loops`); their results are bit-identical to one
process, since every loop starts from a reset controller and its own pre-drawn inputs.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from bench.core.harness import Trajectory, simulate
from bench.core.metrics import evaluate
from common import validate
from common.errors import ConfigError
from common.limits import MAX_GRID
from common.signals import worker_pool
from controllers import Controller
from plants import Plant
from scenarios.disturbances import NO_DISTURBANCES
from scenarios.episodes import Episode, draw_episodes
from scenarios.library import check_fixed_truth
from scenarios.model import Scenario

PREFIX = "plant."
"""The grid varies a plant parameter, named as ``--set`` names it: ``plant.<parameter>``."""
MAX_VALUES = MAX_GRID
"""Most values of one grid (:data:`common.limits.MAX_GRID`)."""


@dataclass(frozen=True)
class Vary:
    """One truth parameter over a range of values."""

    parameter: str
    """A named parameter of the plant (a key of :attr:`plants.Plant.params`), e.g. ``"zeta"``."""
    values: tuple[float, ...]
    """The values, increasing, at least two."""

    def to_dict(self) -> dict[str, Any]:
        """JSON form, as ``config.json`` records it: ``{"parameter": ..., "values": [...]}``."""
        return {"parameter": self.parameter, "values": list(self.values)}


def parse_vary(text: object, plant: Plant, key: str = "--vary") -> Vary:
    """``"plant.zeta=0.1:1.0:10"`` -> ten values of ``zeta`` from 0.1 to 1.0 (``numpy.linspace``).

    Parameters
    ----------
    text : str or sequence of str
        ``plant.<parameter>=<lo>:<hi>:<n>``, or every value of a repeated option (exactly one is
        taken: a second one is refused, not dropped).
    plant : Plant
        The nominal plant: the parameter must be one of its named parameters.
    key : str
        What names the value in error messages.

    Raises
    ------
    ConfigError
        On another form, an unknown parameter (the message lists the plant's), bounds that are not
        finite or not ``lo < hi``, or ``n`` outside ``[2, MAX_VALUES]``.
    """
    form = f"{key} takes {PREFIX}<parameter>=<lo>:<hi>:<n>, e.g. {PREFIX}zeta=0.1:1.0:10"
    if isinstance(text, list | tuple):  # the option as given, every time (argparse's "append")
        if len(text) != 1:
            given = ", ".join(map(str, text)) or "none"
            raise ConfigError(f"{key} is given {len(text)} times ({given}); a grid varies one parameter once")
        text = text[0]
    name, sep, grid = validate.text(text, key).partition("=")
    name = name.strip()
    if not sep or not name.startswith(PREFIX):
        raise ConfigError(f"{form}; got {text!r}")
    parameter = name.removeprefix(PREFIX)
    if parameter not in plant.params:
        valid = ", ".join(PREFIX + p for p in plant.params) or "none (the plant has no named parameters)"
        raise ConfigError(f"{key}: {plant.name!r} has no parameter {parameter!r}; valid: {valid}")
    parts = grid.split(":")
    if len(parts) != 3:
        raise ConfigError(f"{form}; got {text!r}")
    lo = validate.number(parts[0], f"{key} lo ({name})")
    hi = validate.number(parts[1], f"{key} hi ({name})")
    n = validate.integer(parts[2], f"{key} n ({name})", low=2, high=MAX_VALUES)
    if not lo < hi:
        raise ConfigError(f"{key}: the range of {name} must have lo < hi, got {lo:g}:{hi:g}")
    values = np.linspace(lo, hi, n)
    if not np.all(np.diff(values) > 0):  # lo and hi a few ulps apart: not n distinct values
        raise ConfigError(f"{key}: {lo!r}:{hi!r} is too narrow for {n} distinct values")
    for value in values:  # each value on its own, before a scenario's draw is blamed for it
        check_fixed_truth(plant, {parameter: float(value)}, f"{key} {name}={grid.strip()}: the value")
    return Vary(parameter, tuple(float(v) for v in values))


def draw_grid(
    scenario: Scenario,
    nominal: Plant,
    steps: int,
    *,
    seed: int,
    episodes: int,
    vary: Vary | None = None,
) -> list[Episode]:
    """Episodes ``0 .. episodes-1`` of ``scenario`` at every grid value (value-major, each with its
    :attr:`~scenarios.episodes.Episode.vary_value`), or once without a grid.

    Raises
    ------
    ConfigError
        If the scenario cannot be drawn for the plant (:func:`bench.scenario.draw_episodes`), or a
        grid value makes an impossible truth.
    """
    indices = range(episodes)
    if vary is None:
        return draw_episodes(scenario, nominal, steps, seed=seed, episodes=indices)
    drawn = []
    for value in vary.values:
        chosen = draw_episodes(
            scenario, nominal, steps, seed=seed, episodes=indices, truth_overrides={vary.parameter: value}
        )
        drawn += [dataclasses.replace(e, vary_value=value) for e in chosen]
    return drawn


def loops_of(
    drawn: Sequence[Episode], nominal: Plant, *, counterparts: bool
) -> tuple[list[Episode], list[tuple[int, int]]]:
    """The loops to run: the drawn episodes (in order), then their nominal counterparts.

    A counterpart is the episode's initial state and reference on the nominal plant, without
    disturbances. It does not depend on a grid value (which changes the truth only), so the
    episodes of one index share one counterpart unless their starts or references differ.

    Returns
    -------
    loops : list of Episode
        ``len(drawn)`` scenario episodes, then the counterparts.
    counterparts : list of (int, int)
        Per counterpart: its index in ``loops`` and the episode index it stands for.
    """
    loops = list(drawn)
    if not counterparts:
        return loops, []
    seen: dict[tuple[int, bytes, bytes], int] = {}
    for e in drawn:
        key = (e.index, e.x0.tobytes(), e.reference.tobytes())
        if key not in seen:
            seen[key] = len(loops)
            loops.append(
                dataclasses.replace(
                    e, truth=nominal, disturbances=NO_DISTURBANCES, load=None, vary_value=None
                )
            )
    return loops, [(i, key[0]) for key, i in seen.items()]


_SHARED: dict[str, Any] = {}
"""What the loops need, set before the worker processes are forked (they inherit it, so the
controllers are built once, not once per process, and never pickled)."""


def _run_task(task: tuple[int, tuple[int, ...]]) -> tuple[int, list[tuple[int, Trajectory, dict[str, Any]]]]:
    """Controller ``c`` on the loops ``indices``: each trajectory and its metric row."""
    c, indices = task
    controller: Controller = _SHARED["controllers"][c]
    loops: list[Episode] = _SHARED["loops"]
    steps, name, angle, min_step = _SHARED["steps"], _SHARED["plant"], _SHARED["angle"], _SHARED["min_step"]
    out = []
    for i in indices:
        loop = loops[i]
        traj = simulate(
            loop.truth,
            controller,
            steps,
            x0=loop.x0,
            reference=loop.reference,
            disturbances=loop.disturbances,
        )
        row = dataclasses.asdict(evaluate(traj, name, angle=angle, min_step=min_step))
        out.append((i, traj, row))
    return c, out


def _tasks(n_controllers: int, n_loops: int, workers: int) -> list[tuple[int, tuple[int, ...]]]:
    """Per controller, its loops in chunks: one chunk in one process, several to balance processes
    (a slow controller, MPC or TD3, would otherwise set the wall time alone)."""
    chunks = 1 if workers == 1 else max(1, min(n_loops, 4 * workers // max(1, n_controllers) + 1))
    size = math.ceil(n_loops / chunks)
    return [
        (c, tuple(range(start, min(start + size, n_loops))))
        for c in range(n_controllers)
        for start in range(0, n_loops, size)
    ]


def run_loops(
    controllers: Sequence[Controller],
    loops: Sequence[Episode],
    *,
    plant: Plant,
    steps: int,
    min_step: float,
    workers: int = 1,
    progress: bool = False,
) -> list[list[tuple[Trajectory, dict[str, Any]]]]:
    """Every controller on every loop: per controller, per loop, the trajectory and its metric row.

    With ``workers > 1`` the loops run on forked processes (:func:`common.signals.worker_pool`, as
    ``bench sweep``); an interrupt terminates them.
    """
    _SHARED.update(
        controllers=list(controllers),
        loops=list(loops),
        steps=steps,
        plant=plant.name,
        angle=plant.angle_outputs[0],
        min_step=min_step,
    )
    results: list[list[Any]] = [[None] * len(loops) for _ in controllers]
    bar = tqdm(
        total=len(controllers) * len(loops),
        unit="episode",
        desc="episodes",
        disable=not progress,
        file=sys.stderr,
    )
    try:
        for c, done in _results(_tasks(len(controllers), len(loops), workers), workers):
            for i, traj, row in done:
                results[c][i] = (traj, row)
            bar.update(len(done))
    finally:
        bar.close()
        _SHARED.clear()
    return results


def _results(
    tasks: list[tuple[int, tuple[int, ...]]], workers: int
) -> Iterator[tuple[int, list[tuple[int, Trajectory, dict[str, Any]]]]]:
    if workers == 1:
        yield from map(_run_task, tasks)
        return
    # fork: the workers inherit the built controllers (a TD3 policy, a CasADi solver) from _SHARED
    with worker_pool(min(workers, len(tasks)), start_method="fork") as pool:
        yield from pool.imap_unordered(_run_task, tasks)
