"""Run a configuration end to end: build, simulate, score, and write the results atomically.

A run directory holds ``config.json`` (the resolved configuration and provenance), ``metrics.csv``
(one row per controller), ``trajectories.csv`` (long format, one row per controller and step) and the
reports rendered from those files. Everything is written into a hidden temporary folder beside the
destination and renamed into place at the end (:class:`common.atomic.StagedDirectory`), so an
interrupted or failed run leaves nothing behind.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits
from tqdm import tqdm

import reports
from bench import provenance
from bench.config import RunConfig
from bench.harness import Trajectory, simulate
from bench.metrics import evaluate
from common.atomic import StagedDirectory, write_json
from controllers import Learned, make_controller
from plants import Plant


@dataclass(frozen=True)
class RunResult:
    """What a run produced, in memory and on disk."""

    config: RunConfig
    plant: Plant
    metrics: pd.DataFrame
    """One row per controller, the columns of :class:`bench.metrics.Metrics`."""
    trajectories: tuple[Trajectory, ...]
    designs: Mapping[str, Mapping[str, Any]]
    """Each controller's resolved design (:attr:`controllers.Controller.design`)."""
    training: pd.DataFrame
    """Return per training episode of the learned controllers (may be empty)."""
    out: Path | None
    """The run directory, or ``None`` if nothing was written."""


def simulate_all(
    config: RunConfig, *, progress: bool = False
) -> tuple[Plant, list[Trajectory], dict[str, Mapping[str, Any]], list[dict[str, Any]]]:
    """Build the plant and each controller and run every closed loop.

    Returns the plant, one trajectory per controller, each controller's resolved design, and the
    training curves of the learned controllers (rows of ``training_curves.csv``). A loop that diverges,
    or a controller that returns a non-finite command, ends only its own episode (the harness records
    why in :attr:`bench.harness.Trajectory.stop`): the other controllers still run.
    """
    plant = config.build_plant()
    controllers = [make_controller(n, plant, config.settings[n], config.spec) for n in config.controllers]
    if "torch" in sys.modules:  # a learned controller loaded torch: its thread count changes its bits
        import torch

        torch.set_num_threads(config.threads)
    trajectories, designs, curves = [], {}, []
    for controller in tqdm(controllers, desc="controllers", disable=not progress, file=sys.stderr):
        name = controller.name
        trajectories.append(simulate(plant, controller, config.steps))
        designs[name] = controller.design
        if isinstance(controller, Learned):
            curves += [{"controller": name, **row} for row in controller.training_curve()]
    return plant, trajectories, designs, curves


def trajectory_table(plant: Plant, trajectories: list[Trajectory]) -> pd.DataFrame:
    """Long-format table: one row per controller and step (the schema of ``trajectories.csv``)."""

    def channel(name: str, arr: np.ndarray, names: tuple[str, ...]) -> dict[str, object]:
        if arr.shape[1] == 1:
            return {name: arr[:, 0]}
        return {f"{name}_{n}": arr[:, i] for i, n in enumerate(names)}

    frames = []
    for tr in trajectories:
        cols: dict[str, object] = {"controller": tr.controller, "k": range(len(tr.t)), "t": tr.t}
        cols.update({f"x_{n}": tr.x[:, i] for i, n in enumerate(plant.state_names)})
        cols.update(channel("y", tr.y, plant.output_names))
        cols.update(channel("r", tr.r, plant.output_names))
        cols.update(channel("e", tr.e, plant.output_names))
        cols.update(channel("u_cmd", tr.u_cmd, plant.input_names))
        cols.update(channel("u", tr.u, plant.input_names))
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
        plant, trajectories, designs, curves = simulate_all(config, progress=progress)
    angle = plant.angle_outputs[0]
    rows = [dataclasses.asdict(evaluate(tr, plant.name, angle=angle)) for tr in trajectories]
    training = pd.DataFrame(curves, columns=["controller", "episode", "steps", "return"])
    result = RunResult(config, plant, pd.DataFrame(rows), tuple(trajectories), designs, training, out)
    if out is not None:
        result = dataclasses.replace(result, out=write_run(result, out, command=command))
    return result
