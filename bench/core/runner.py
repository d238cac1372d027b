"""Run a configuration end to end: build, simulate, score, and write the results atomically.

The controllers are built on the nominal plant; the loop runs one episode of the configuration's
scenario (:class:`bench.scenario.Episode`: its truth, initial state, reference and disturbances),
by default the nominal scenario's episode 0, which is the nominal plant from its ``x0`` to its
``y_ref`` without disturbances.

A run directory holds ``config.json`` (the resolved configuration, the drawn episode and
provenance), ``metrics.csv`` (one row per controller, keyed by ``scenario`` and ``episode``),
``trajectories.csv`` (long format, one row per controller and step) and the reports rendered from
those files. Everything is written into a hidden temporary folder beside the
destination and renamed into place at the end (:class:`common.atomic.StagedDirectory`), so an
interrupted or failed run leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits
from tqdm import tqdm

import reports
from bench.core import provenance
from bench.core.config import RunConfig
from bench.core.harness import Trajectory, simulate
from bench.core.metrics import evaluate
from common.atomic import StagedDirectory, write_json
from controllers import Controller, Learned, make_controller
from plants import Plant
from scenarios.episodes import Episode, draw_episodes


@dataclass(frozen=True)
class RunResult:
    """What a run produced, in memory and on disk."""

    config: RunConfig
    plant: Plant
    metrics: pd.DataFrame
    """One row per controller, the columns of :class:`bench.core.metrics.Metrics`."""
    trajectories: tuple[Trajectory, ...]
    designs: Mapping[str, Mapping[str, Any]]
    """Each controller's resolved design (:attr:`controllers.Controller.design`)."""
    training: pd.DataFrame
    """Return per training episode of the learned controllers (may be empty)."""
    out: Path | None
    """The run directory, or ``None`` if nothing was written."""
    episode: Episode | None = None
    """The episode that ran (its truth, start, reference and disturbances)."""


def build_controllers(config: RunConfig, plant: Plant) -> list[Controller]:
    """Each controller of ``config``, built on ``plant`` (the nominal one), in order.

    A learned controller loads torch, whose thread count changes its bits: it is set to the run's.
    """
    controllers = [make_controller(n, plant, config.settings[n], config.target) for n in config.controllers]
    if "torch" in sys.modules:
        import torch

        torch.set_num_threads(config.threads)
    return controllers


def draw_episode(config: RunConfig, plant: Plant) -> Episode:
    """The episode of ``config`` (its scenario, seed, index and truth overrides) on the nominal ``plant``."""
    (episode,) = draw_episodes(
        config.scenario,
        plant,
        config.steps,
        seed=config.seed,
        episodes=[config.episode],
        truth_overrides=config.truth,
    )
    return episode


def simulate_all(
    config: RunConfig, *, progress: bool = False
) -> tuple[Plant, Episode, list[Trajectory], dict[str, Mapping[str, Any]], list[dict[str, Any]]]:
    """Build the nominal plant and each controller on it, and run every closed loop on the episode.

    Returns the nominal plant, the episode, one trajectory per controller, each controller's
    resolved design, and the training curves of the learned controllers (rows of
    ``training_curves.csv``). A loop that diverges, or a controller that returns a non-finite
    command, ends only its own episode (the harness records why in
    :attr:`bench.core.harness.Trajectory.stop`): the other controllers still run.
    """
    plant = config.build_plant()
    episode = draw_episode(config, plant)
    controllers = build_controllers(config, plant)
    trajectories, designs, curves = [], {}, []
    for controller in tqdm(controllers, desc="controllers", disable=not progress, file=sys.stderr):
        name = controller.name
        trajectories.append(
            simulate(
                episode.truth,
                controller,
                config.steps,
                x0=episode.x0,
                reference=episode.reference,
                disturbances=episode.disturbances,
            )
        )
        designs[name] = controller.design
        if isinstance(controller, Learned):
            curves += [{"controller": name, **row} for row in controller.training_curve()]
    return plant, episode, trajectories, designs, curves


def trajectory_table(
    plant: Plant, trajectories: list[Trajectory], keys: Sequence[Mapping[str, Any]] | None = None
) -> pd.DataFrame:
    """Long-format table: one row per controller and step (the schema of ``trajectories.csv``).

    Columns: the ``keys`` of each trajectory if given (else its ``controller``), ``k``, ``t``,
    ``x_<state>``, ``xm_<state>`` (the state the controller was given), ``y``, ``r``, ``e``,
    ``u_cmd``, ``u``, ``d`` (the load added to ``u``), ``status``, ``step_ms``; a channel of several
    components is one column per component (``y_<output>``, ``u_<input>``, ...).
    """

    def channel(name: str, arr: np.ndarray, names: tuple[str, ...]) -> dict[str, object]:
        if arr.shape[1] == 1:
            return {name: arr[:, 0]}
        return {f"{name}_{n}": arr[:, i] for i, n in enumerate(names)}

    frames = []
    for j, tr in enumerate(trajectories):
        cols: dict[str, object] = dict(keys[j]) if keys is not None else {"controller": tr.controller}
        cols |= {"k": range(len(tr.t)), "t": tr.t}
        cols.update({f"x_{n}": tr.x[:, i] for i, n in enumerate(plant.state_names)})
        cols.update({f"xm_{n}": tr.measured[:, i] for i, n in enumerate(plant.state_names)})
        cols.update(channel("y", tr.y, plant.output_names))
        cols.update(channel("r", tr.r, plant.output_names))
        cols.update(channel("e", tr.e, plant.output_names))
        cols.update(channel("u_cmd", tr.u_cmd, plant.input_names))
        cols.update(channel("u", tr.u, plant.input_names))
        cols.update(channel("d", tr.load, plant.input_names))
        cols.update({"status": tr.status, "step_ms": tr.step_s * 1e3})
        frames.append(pd.DataFrame(cols))
    return pd.concat(frames, ignore_index=True)


def default_out_dir(name: str, root: Path = Path("runs")) -> Path:
    """``runs/<UTC time>-<name>``, with a counter if that exists already.

    Two commands started in the same second may pick the same name; the second to finish is then
    published under the next free one (:class:`common.atomic.StagedDirectory`), so neither is lost.
    """
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    out = root / f"{stamp}-{name}"
    n = 2
    while out.exists():
        out, n = root / f"{stamp}-{name}-{n}", n + 1
    return out


def write_run(result: RunResult, out: Path, *, command: str) -> Path:
    """Write a run directory at ``out`` atomically (:class:`common.atomic.StagedDirectory`);
    returns where it was published (``out``, or ``out-N`` if another process took ``out`` meanwhile)."""
    with StagedDirectory(out) as stage:
        tmp = stage.path
        config = {
            "plant": result.plant.describe(),
            **result.config.to_dict(),
            "episode_drawn": None if result.episode is None else result.episode.describe(),
            "designs": result.designs,
            "provenance": provenance.collect(
                seed=result.config.seed, threads=result.config.threads, command=command
            ),
        }
        write_json(tmp / "config.json", config)
        result.metrics.to_csv(tmp / "metrics.csv", index=False)
        trajectory_table(result.plant, list(result.trajectories)).to_csv(
            tmp / "trajectories.csv", index=False
        )
        if len(result.training):
            result.training.to_csv(tmp / "training_curves.csv", index=False)
        reports.render(tmp)
    assert stage.published is not None
    return stage.published


def run(
    config: RunConfig, out: Path | None = None, *, command: str = "", progress: bool = False
) -> RunResult:
    """Simulate every controller of ``config``, score it, and (if ``out`` is given) write the results.

    Parameters
    ----------
    config : RunConfig
    out : Path, optional
        Run directory to create; nothing is written when ``None``.
    command : str
        The command line, recorded in the provenance.
    progress : bool
        Show a progress bar on stderr.
    """
    with threadpool_limits(limits=config.threads):
        plant, episode, trajectories, designs, curves = simulate_all(config, progress=progress)
    angle, min_step = plant.angle_outputs[0], config.scenario.min_step
    keys = {"scenario": config.scenario.name, "episode": config.episode}
    rows = [
        _keyed(dataclasses.asdict(evaluate(tr, plant.name, angle=angle, min_step=min_step)), keys)
        for tr in trajectories
    ]
    training = pd.DataFrame(curves, columns=["controller", "episode", "steps", "return"])
    result = RunResult(
        config, plant, pd.DataFrame(rows), tuple(trajectories), designs, training, out, episode
    )
    if out is not None:
        result = dataclasses.replace(result, out=write_run(result, out, command=command))
    return result


def _keyed(row: dict[str, Any], keys: Mapping[str, Any]) -> dict[str, Any]:
    """A metric row with the key columns ``keys`` after ``plant`` and ``controller``."""
    head = {k: row[k] for k in ("plant", "controller")}
    return {**head, **keys, **{k: v for k, v in row.items() if k not in head}}
