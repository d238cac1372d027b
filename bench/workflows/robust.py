"""``bench robust``: every controller on the same episodes of a scenario, judged on a specification.

The design and the truth are two things. Each controller is built once, on the nominal plant
(:meth:`bench.core.config.RunConfig.build_plant`, with the run's ``--set`` overrides), exactly as
``bench run`` builds it; the harness then steps each episode's *truth* (the plant with the
scenario's drawn parameters), from the episode's initial state, toward its reference, under its
measurement noise, load and process noise (:class:`scenarios.episodes.Episode`). The episodes are drawn
once and every controller is given the same objects (common random numbers), so a difference
between two controllers is never a difference of luck.

Each episode is scored with :func:`bench.core.metrics.evaluate` (at the scenario's ``min_step``) and
judged with the specification (:meth:`bench.core.spec.Spec.judge`): a loop that diverges is a failure with
its reason, never a crash and never a number in a median. Unless the scenario is ``nominal`` itself,
every episode is also run once more on the nominal plant without disturbances, from the same initial
state to the same reference: its rows (``scenario = "nominal"``) are the reference of the summary's
``degradation``.

With ``--vary plant.<param>=lo:hi:n`` the episodes are drawn at each value of the parameter, set in
the truth only; the loops can run on several processes (``workers``), bit-identical to one
(:mod:`bench.core.grid`).

Size: one workflow from the validated request to its five files (draw, run, judge, summarise, choose
each controller's worst episode and its replay, record), each step a short function here.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits

from bench.core import provenance
from bench.core.config import RunConfig, resolve, setting_owner
from bench.core.grid import PREFIX, Vary, draw_grid, loops_of, parse_vary, run_loops
from bench.core.harness import Trajectory
from bench.core.runner import build_controllers, trajectory_table
from bench.core.spec import DEFAULT_SPEC, METRICS, Spec, parse_spec
from common import validate
from common.atomic import StagedDirectory, write_json
from common.errors import ConfigError
from common.limits import MAX_EPISODES, MAX_THREADS
from plants import Plant
from scenarios import library
from scenarios.episodes import Episode
from scenarios.model import Scenario

TRAJECTORY_FORMAT = "%.7g"
"""Number format of ``trajectories.csv.gz`` (the metrics are computed at full precision before)."""
NOMINAL = library.NOMINAL
"""The library scenario without any difference from the design, and the ``scenario`` of the
nominal counterparts' rows. The run's scenario is named by its identity
(:func:`scenarios.library.identified`), so its name is this only for the library's content: a user's
file named ``nominal`` with other content gets its counterparts."""
DEFAULT_EPISODES = 20
WORKERS = 2
"""Processes of ``--workers`` by default: the cores here."""
SUMMARY_METRICS = tuple(METRICS)
"""Metrics summarised per controller (the ones a specification may bound)."""


@dataclass(frozen=True)
class RobustConfig:
    """Everything that determines a ``bench robust``; its resolved form is stored with the results."""

    run: RunConfig
    """The design side, resolved as ``bench run``'s: nominal plant, controllers and their settings,
    K, horizon, threads; its ``seed`` is the seed the episodes are drawn from."""
    scenario: Scenario
    """The scenario, resolved for the plant (:meth:`bench.scenario.Scenario.for_plant`)."""
    scenario_arg: str
    """The scenario as the user named it (a library name or a path): the replay commands use it."""
    episodes: int
    """Episodes per controller (per grid value)."""
    spec: Spec
    """The specification every episode is judged on."""
    vary: Vary | None = None
    """The robustness grid, if any."""
    workers: int = 1
    """Processes that run the loops (1: in this process). With ``threads > 1`` it is 1: the
    numerical libraries then parallelise inside the process, and a process forked from one whose
    OpenMP pool has started may hang in it."""
    overrides: tuple[str, ...] = ()
    """The ``--set`` assignments as given (for the replay commands)."""
    preset: str | None = None
    """``--preset`` as given (for the replay commands)."""
    steps_arg: int | None = None
    """``--steps`` as given (for the replay commands)."""

    @property
    def seed(self) -> int:
        """The seed of the episodes."""
        return self.run.seed


def resolve_robust(
    plant: str,
    controllers: str,
    *,
    scenario: str,
    episodes: object = DEFAULT_EPISODES,
    seed: object = None,
    spec: object = DEFAULT_SPEC,
    vary: object = None,
    steps: int | None = None,
    preset: str | None = None,
    overrides: Sequence[str] = (),
    workers: object = 1,
) -> RobustConfig:
    """Validate the inputs of ``bench robust`` (every value through :mod:`common.validate`).

    ``seed`` (``--seed``) and ``--set seed=`` name the same seed (:func:`bench.core.config.resolve`).

    Raises
    ------
    ConfigError
        On any unknown name or bad value; the message says what is valid.
    """
    run = resolve(
        plant, controllers, steps=steps, preset=preset, overrides=overrides, scenario=scenario, seed=seed
    )
    count = validate.integer(episodes, "--episodes", low=1, high=MAX_EPISODES)
    grid = None if vary is None else parse_vary(vary, run.build_plant())
    if grid is not None and count * len(grid.values) > MAX_EPISODES:
        raise ConfigError(
            f"--episodes {count} at {len(grid.values)} grid values is {count * len(grid.values)} episodes "
            f"per controller; at most {MAX_EPISODES}"
        )
    return RobustConfig(
        run=run,
        scenario=run.scenario,
        scenario_arg=scenario,
        episodes=count,
        spec=parse_spec(spec),
        vary=grid,
        workers=1 if run.threads > 1 else validate.integer(workers, "--workers", low=1, high=MAX_THREADS),
        overrides=tuple(overrides),
        preset=preset,
        steps_arg=steps,
    )


@dataclass(frozen=True)
class RobustResult:
    """What a robustness run produced, in memory."""

    config: RobustConfig
    plant: Plant
    """The nominal plant (the design model)."""
    drawn: tuple[Episode, ...]
    """The episodes, grid-value-major."""
    metrics: pd.DataFrame
    """The rows of ``metrics.csv``: every controller on every episode, then the nominal counterparts."""
    trajectories: tuple[tuple[dict[str, Any], Trajectory], ...]
    """Each scenario episode's trajectory with its key columns (controller, scenario, episode, ...)."""
    designs: dict[str, Any]
    """Each controller's resolved design (the nominal one: the truth is never shown to it)."""


def simulate_robust(config: RobustConfig, *, progress: bool = False) -> RobustResult:
    """Draw the episodes, build the controllers on the nominal plant, run and score every loop.

    Raises
    ------
    ConfigError
        If the scenario cannot be drawn for the plant, or a controller cannot be built.
    """
    run = config.run
    with threadpool_limits(limits=run.threads):
        plant = run.build_plant()
        drawn = draw_grid(
            config.scenario, plant, run.steps, seed=config.seed, episodes=config.episodes, vary=config.vary
        )
        controllers = build_controllers(run, plant)
        loops, counterparts = loops_of(drawn, plant, counterparts=config.scenario.name != NOMINAL)
        results = run_loops(
            controllers,
            loops,
            plant=plant,
            steps=run.steps,
            min_step=config.scenario.min_step,
            workers=config.workers,
            progress=progress,
        )
    rows, trajectories = [], []
    for controller, runs in zip(controllers, results, strict=True):
        for d, (traj, row) in zip(drawn, runs[: len(drawn)], strict=True):
            keys = _keys(config, controller.name, config.scenario.name, d.index, d.vary_value)
            rows.append(_row(keys, row))
            trajectories.append((keys, traj))
    for controller, runs in zip(controllers, results, strict=True):
        for loop, episode in counterparts:
            rows.append(_row(_keys(config, controller.name, NOMINAL, episode, None), runs[loop][1]))
    metrics = pd.DataFrame(rows)
    verdicts = config.spec.judge_table(metrics)
    metrics["success"] = verdicts["success"].astype("Int64")
    metrics["failure"] = verdicts["failure"]
    designs = {c.name: c.design for c in controllers}
    return RobustResult(config, plant, tuple(drawn), metrics, tuple(trajectories), designs)


def _keys(
    config: RobustConfig, controller: str, scenario: str, episode: int, vary_value: float | None
) -> dict[str, Any]:
    keys: dict[str, Any] = {"controller": controller, "scenario": scenario, "episode": episode}
    if config.vary is not None:
        keys["vary_value"] = math.nan if vary_value is None else vary_value
    return keys


def _row(keys: dict[str, Any], metrics: dict[str, Any]) -> dict[str, Any]:
    """A ``metrics.csv`` row: plant and controller, the keys, then the metrics."""
    return {"plant": metrics["plant"], **keys, **{k: v for k, v in metrics.items() if k not in keys}}


def scenario_rows(metrics: pd.DataFrame, config: RobustConfig) -> pd.DataFrame:
    """The rows of the scenario's episodes (not the nominal counterparts)."""
    return metrics[metrics["scenario"] == config.scenario.name]


def worst_episodes(result: RobustResult) -> pd.DataFrame:
    """Per controller, its worst episode: a failure before a success (and before one not judged),
    and among equals the largest IAE (a stopped episode, whose IAE is undefined, first).

    Returns
    -------
    DataFrame
        One row per controller: its ``metrics.csv`` row, and ``command``, the ``bench run`` that
        replays the episode.
    """
    rows = scenario_rows(result.metrics, result.config)
    picked = []
    for _, group in rows.groupby("controller", sort=False):
        failed = (group["success"] == 0).fillna(False).astype(int)
        iae = group["IAE"].astype(float).fillna(math.inf)
        order = np.lexsort((-iae.to_numpy(), -failed.to_numpy()))
        worst = group.iloc[int(order[0])].to_dict()
        value = worst.get("vary_value")
        worst["command"] = replay_command(
            result.config, str(worst["controller"]), int(worst["episode"]), value
        )
        picked.append(worst)
    return pd.DataFrame(picked)


def replay_command(config: RobustConfig, controller: str, episode: int, vary_value: float | None) -> str:
    """The ``bench run`` command that replays one episode of one controller, bit for bit."""
    run = config.run
    words = ["bench", "run", "--plant", run.plant, "--controllers", controller]
    words += ["--scenario", config.scenario_arg, "--seed", str(config.seed), "--episode", str(episode)]
    if config.preset is not None:
        words += ["--preset", config.preset]
    if config.steps_arg is not None:
        words += ["--steps", str(config.steps_arg)]
    for assignment in config.overrides:
        # Another controller's settings are refused by a run without it: keep the run's, the plant's
        # and this controller's.
        owner, _ = setting_owner(assignment.partition("=")[0].strip(), run.controllers)
        if owner == controller or owner not in run.controllers:
            words += ["--set", assignment]
    if config.vary is not None and vary_value is not None and not math.isnan(vary_value):
        words += ["--truth", f"{PREFIX}{config.vary.parameter}={float(vary_value)!r}"]
    return shlex.join(words)


def summarise(result: RobustResult) -> pd.DataFrame:
    """``summary.csv``: per controller (and grid value) and metric, the distribution over the
    episodes and its degradation from the nominal counterparts (:func:`summary_table`)."""
    config = result.config
    return summary_table(
        result.metrics, scenario=config.scenario.name, grid=config.vary is not None, seed=config.seed
    )


def summary_table(metrics: pd.DataFrame, *, scenario: str, grid: bool, seed: int) -> pd.DataFrame:
    """``summary.csv`` of the rows of ``metrics.csv`` (:func:`bench.core.stats.summarise_episodes`): the
    rows of ``scenario`` per controller (and ``vary_value`` for a ``grid``), against the nominal
    counterparts unless the scenario is :data:`NOMINAL`; ``seed`` is the seed of the bootstrap."""
    from bench.core.stats import summarise_episodes

    nominal = metrics[metrics["scenario"] == NOMINAL] if scenario != NOMINAL else None
    by = ("controller", "vary_value") if grid else ("controller",)
    scored = metrics[metrics["scenario"] == scenario].astype({"success": float})
    if nominal is not None:  # one counterpart per episode, for every grid value: matched on controller
        nominal = nominal.drop(columns=["vary_value"], errors="ignore").astype({"success": float})
    return summarise_episodes(scored, nominal, SUMMARY_METRICS, by, seed=seed)


def episodes_table(result: RobustResult) -> pd.DataFrame:
    """``episodes.csv``: per drawn episode its seed, [grid value], truth parameters ``p_<param>``,
    initial state ``x0_<state>``, reference ``r`` (``r_<output>`` with several outputs) and, with a
    step, impulse, ramp or sequence load, its time and sizes (:meth:`scenarios.loads.DrawnLoad.columns`:
    ``load_time``, ``load_<input>``)."""
    plant, rows = result.plant, []
    for e in result.drawn:
        row: dict[str, Any] = {"episode": e.index, "seed": e.seed}
        if result.config.vary is not None:
            row["vary_value"] = e.vary_value
        row |= {f"p_{k}": v for k, v in e.truth.params.items()}
        row |= {f"x0_{n}": float(v) for n, v in zip(plant.state_names, e.x0, strict=True)}
        if plant.n_y == 1:
            row["r"] = float(e.reference[0])
        else:
            row |= {f"r_{n}": float(v) for n, v in zip(plant.output_names, e.reference, strict=True)}
        if e.load is not None:
            row |= e.load.columns(plant.input_names)
        rows.append(row)
    return pd.DataFrame(rows)


def config_record(result: RobustResult, worst: pd.DataFrame, *, command: str) -> dict[str, Any]:
    """``config.json`` of a robustness folder (the schema of the team brief, and ``worst_episodes``)."""
    config = result.config
    run = config.run.to_dict()
    for key in ("target", "scenario", "episode", "truth_overrides"):
        run.pop(key)
    drawn = [
        d.describe() | ({} if config.vary is None else {"vary_value": d.vary_value}) for d in result.drawn
    ]
    return {
        "kind": "robust",
        "plant": result.plant.describe(),
        **run,
        "scenario": config.scenario.to_dict(),
        "scenario_arg": config.scenario_arg,
        "spec": config.spec.to_dict(),
        "target": dataclasses.asdict(config.run.target),
        "episodes": config.episodes,
        "vary": None if config.vary is None else config.vary.to_dict(),
        "workers": config.workers,
        "designs": result.designs,
        "episodes_drawn": drawn,
        "worst_episodes": {
            str(w["controller"]): {
                "episode": int(w["episode"]),
                "vary_value": None if pd.isna(w.get("vary_value", math.nan)) else float(w["vary_value"]),
                "success": None if pd.isna(w["success"]) else int(w["success"]),
                "failure": str(w["failure"]),
                "IAE": None if pd.isna(w["IAE"]) else float(w["IAE"]),
                "command": str(w["command"]),
            }
            for w in worst.to_dict("records")
        },
        "provenance": provenance.collect(seed=config.seed, threads=config.run.threads, command=command),
    }


def write_robust(result: RobustResult, out: Path, *, command: str) -> Path:
    """Write a robustness folder at ``out`` atomically (:class:`common.atomic.StagedDirectory`);
    returns where it was published (``out``, or ``out-N`` if another process took ``out`` meanwhile).

    Files: ``config.json``, ``episodes.csv``, ``metrics.csv``, ``trajectories.csv.gz`` (the
    scenario's episodes, to :data:`TRAJECTORY_FORMAT`), ``summary.csv``, and the reports
    (:func:`reports.render_robust`).
    """
    import reports

    worst = worst_episodes(result)
    with StagedDirectory(out) as stage:
        tmp = stage.path
        write_json(tmp / "config.json", config_record(result, worst, command=command))
        episodes_table(result).to_csv(tmp / "episodes.csv", index=False)
        result.metrics.to_csv(tmp / "metrics.csv", index=False)
        keys = [k for k, _ in result.trajectories]
        table = trajectory_table(result.plant, [t for _, t in result.trajectories], keys)
        # Seven significant digits (float32's precision): the file feeds the envelopes of the report;
        # full precision would double it (100 episodes of 5 controllers are 15 MB), and the exact
        # trajectory of any episode is one `bench run --episode` away (the replay command).
        table.to_csv(
            tmp / "trajectories.csv.gz",
            index=False,
            float_format=TRAJECTORY_FORMAT,
            compression={"method": "gzip", "compresslevel": 6, "mtime": 0},
        )
        summarise(result).to_csv(tmp / "summary.csv", index=False)
        reports.render_robust(tmp)
    assert stage.published is not None
    return stage.published


def robust(
    config: RobustConfig, out: Path | None = None, *, command: str = "", progress: bool = False
) -> tuple[RobustResult, Path | None]:
    """Run ``config`` and, if ``out`` is given, write its folder; returns the result and where it went."""
    result = simulate_robust(config, progress=progress)
    return result, (None if out is None else write_robust(result, out, command=command))


def format_robust(result: RobustResult) -> str:
    """The short table ``bench robust`` prints: per controller the success rate over the judged
    episodes, the medians of IAE and Ts over the finite ones, and its worst episode, with why and the
    command that replays it."""
    config = result.config
    rows = scenario_rows(result.metrics, config)
    worst = worst_episodes(result).set_index("controller")
    lines, replays = [], []
    for name, group in rows.groupby("controller", sort=False):
        judged = group["success"].dropna()
        w = worst.loc[name]
        value = w.get("vary_value", math.nan)
        at = "" if config.vary is None or pd.isna(value) else f" ({config.vary.parameter} = {value:.4g})"
        lines.append(
            {
                "controller": name,
                "success": f"{float(judged.mean()):.0%} of {len(judged)}" if len(judged) else "not judged",
                "IAE median": _median(group["IAE"]),
                "Ts median [s]": _median(group["Ts"]),
                "worst": f"{int(w['episode'])}{at}",
            }
        )
        why = str(w["failure"]) or f"IAE = {w['IAE']:.4g}"
        replays.append(f"  {name}, episode {int(w['episode'])}{at}: {why}\n    {w['command']}")
    table = pd.DataFrame(lines).to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—")
    grid = "" if config.vary is None else f" at {len(config.vary.values)} values of {config.vary.parameter}"
    head = (
        f"scenario {config.scenario.name} on {result.plant.name}: {config.episodes} episodes{grid}, "
        f"seed {config.seed}, {config.run.steps} steps of {result.plant.dt:g} s; success: "
        f"{config.spec.text}, settled within the horizon, not diverged"
    )
    return f"{head}\n{table}\nworst episodes (replay with the command):\n" + "\n".join(replays)


def _median(values: pd.Series) -> float:
    finite = values.astype(float).to_numpy()
    finite = finite[np.isfinite(finite)]
    return float(np.median(finite)) if finite.size else math.nan
