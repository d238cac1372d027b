"""Read a run directory into a :class:`Run` record, checking it against :mod:`reports.schema`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from common import paths, stored
from common.errors import PathError, StoredFileError
from reports.errors import ReportError
from reports.schema import (
    CONFIG_FILE,
    CONFIG_TYPES,
    LOAD_COLUMN,
    METRIC_TABLE_COLUMNS,
    METRICS_FILE,
    RUN_METRIC_OPTIONAL,
    TARGET_KEY,
    TRAINING_COLUMNS,
    TRAINING_FILE,
    TRAJECTORIES_FILE,
    TRAJECTORY_COLUMNS,
    TRAJECTORY_TEXT,
    measured_columns,
    state_columns,
)

_METRIC_TEXT = ("plant", "controller", "notes", "scenario")
_FILES = f"{CONFIG_FILE}, {METRICS_FILE} and {TRAJECTORIES_FILE}"
_MISSING = object()


@dataclass(frozen=True, eq=False)
class Run:
    """The stored results of one run, parsed and checked: the whole input of the renderer.

    The tables are read-only by convention; the renderer never changes or recomputes them.
    """

    path: Path
    """The run directory."""
    config: dict[str, Any]
    """``config.json`` as parsed (keys and types as in :mod:`reports.schema`)."""
    metrics: pd.DataFrame
    """``metrics.csv``: one row per controller; metric columns float, NaN where not computed;
    ``plant``, ``controller`` and ``notes`` text (``notes`` ``""`` where empty); ``scenario`` (text)
    and ``episode`` (float) where the file has them."""
    trajectories: pd.DataFrame
    """``trajectories.csv`` in long format; ``controller`` and ``status`` text, the rest numeric; the
    optional ``xm_<state>`` and ``d`` columns where the file has them."""
    training: pd.DataFrame | None = None
    """``training_curves.csv`` (return per training episode of learned controllers), if present."""

    @property
    def controllers(self) -> tuple[str, ...]:
        """Controller names in the order of ``metrics.csv``."""
        return tuple(self.metrics["controller"])

    def trajectory(self, controller: str) -> pd.DataFrame:
        """The rows of one controller's trajectory, ordered by step index ``k``."""
        rows = self.trajectories[self.trajectories["controller"] == controller]
        return rows.sort_values("k", kind="stable")


def default_name(controller: str, K: float) -> str:
    """The name of ``controller``'s untuned default design, made for ``e' + K e = 0``, wherever it is
    shown beside tuned results: ``"pid, default (from K = 6.58)"``, never the bare family name."""
    return f"{controller}, default (from K = {K:g})"


def relabel(run: Run, names: Mapping[str, str]) -> Run:
    """``run`` with its controllers shown under ``names`` (controller: shown name; others keep theirs)
    in every table, so that the figures' legends and the metric table say what each one is."""
    if not names:
        return run

    def renamed(frame: pd.DataFrame) -> pd.DataFrame:
        copy = frame.copy()
        copy["controller"] = copy["controller"].map(lambda name: names.get(name, name))
        return copy

    training = None if run.training is None else renamed(run.training)
    return Run(run.path, run.config, renamed(run.metrics), renamed(run.trajectories), training)


def read_run(run_dir: str | Path) -> Run:
    """Read and check the result files of one run.

    Parameters
    ----------
    run_dir : str or Path
        Directory holding ``config.json``, ``metrics.csv`` and ``trajectories.csv``.

    Returns
    -------
    Run
        The parsed configuration and tables.

    Raises
    ------
    ReportError
        If a file is missing or unreadable, lacks keys or columns of the schema, holds a non-number
        in a numeric column, describes a plant with more than one input or output, or the files
        disagree on the plant or on the controllers.
    """
    path = Path(run_dir)
    try:
        paths.require(path, "run folder", kind="folder")
    except PathError as exc:
        raise ReportError(str(exc)) from None
    config = read_config(path / CONFIG_FILE)
    metrics = read_table(path / METRICS_FILE, METRIC_TABLE_COLUMNS, _METRIC_TEXT, RUN_METRIC_OPTIONAL)
    names = config["plant"]["state_names"]
    trajectories = read_table(
        path / TRAJECTORIES_FILE,
        TRAJECTORY_COLUMNS + state_columns(names),
        TRAJECTORY_TEXT,
        (*measured_columns(names), LOAD_COLUMN),
    )
    _check_agreement(path, config, metrics, trajectories)
    training = None
    if (path / TRAINING_FILE).exists():
        training = read_table(path / TRAINING_FILE, TRAINING_COLUMNS, ("controller",))
    return Run(path=path, config=config, metrics=metrics, trajectories=trajectories, training=training)


def read_config(
    file: Path, types: Mapping[str, tuple[type, ...]] = CONFIG_TYPES, files: str = _FILES
) -> dict[str, Any]:
    """``config.json`` checked against ``types`` (dotted key -> JSON types) and for a SISO plant.

    ``files`` names what the folder holds, for the message when the file is missing.
    """
    if not file.is_file():
        raise ReportError(f"{file}: file missing; the folder holds {files}")
    try:
        config: dict[str, Any] = _with_target(stored.read_json(file))
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    problems = _config_key_problems(config, types) or _plant_problems(config["plant"])
    if problems:
        raise ReportError(f"{file}: " + "; ".join(problems))
    return config


def _with_target(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` with the decay target under ``target`` (:data:`~reports.schema.TARGET_KEY`): files
    written before it was renamed hold it as ``spec`` (``{"K": ...}``, a run folder) or ``spec_K`` (a
    robust folder, whose ``spec`` is the success specification). The one place that reads them."""
    if not isinstance(config, dict) or TARGET_KEY in config:
        return config
    legacy = config.get("spec_K")
    spec = config.get("spec")
    if legacy is None and isinstance(spec, dict) and "K" in spec and "text" not in spec:
        legacy = spec
    if isinstance(legacy, int | float) and not isinstance(legacy, bool):
        legacy = {"K": legacy}
    return config if legacy is None else config | {TARGET_KEY: legacy}


def _config_key_problems(config: dict[str, Any], types_of: Mapping[str, tuple[type, ...]]) -> list[str]:
    missing: list[str] = []
    wrong: list[str] = []
    failed: set[str] = set()
    for key, types in types_of.items():
        if key.rpartition(".")[0] in failed:
            failed.add(key)
            continue
        node = _lookup(config, key)
        if node is _MISSING:
            missing.append(key)
        elif not isinstance(node, types) or (isinstance(node, bool) and bool not in types):
            expected = " or ".join(t.__name__ for t in types)
            wrong.append(f"{key} (expected {expected}, got {type(node).__name__})")
        else:
            continue
        failed.add(key)
    problems = [f"missing key(s) {', '.join(missing)}"] if missing else []
    return problems + ([f"wrong type of {', '.join(wrong)}"] if wrong else [])


def _lookup(config: dict[str, Any], key: str) -> Any:
    """The value at a dotted ``key``; its parents are known to be objects (checked first)."""
    node: Any = config
    for part in key.split("."):
        node = node.get(part, _MISSING)
        if node is _MISSING:
            break
    return node


def _plant_problems(plant: dict[str, Any]) -> list[str]:
    problems = [
        f"plant.{key} must be a non-empty list of names"
        for key in ("state_names", "input_names", "output_names")
        if not plant[key] or not all(isinstance(name, str) for name in plant[key])
    ]
    if problems:
        return problems
    sizes = {"u_low": "input_names", "u_high": "input_names", "x0": "state_names", "y_ref": "output_names"}
    for key, names in sizes.items():
        values = plant[key]
        numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
        if not numbers or len(values) != len(plant[names]):
            problems.append(f"plant.{key} must hold {len(plant[names])} number(s), one per {names}")
    if len(plant["input_names"]) != 1 or len(plant["output_names"]) != 1:
        problems.append(
            "the trajectory schema holds one input and one output (SISO), but the plant has inputs "
            f"{plant['input_names']} and outputs {plant['output_names']}"
        )
    return problems


def read_table(
    file: Path,
    required: tuple[str, ...],
    text: tuple[str, ...],
    optional: tuple[str, ...] = (),
    files: str = _FILES,
) -> pd.DataFrame:
    """The ``required`` columns of a CSV file and those of ``optional`` that it has, checked.

    Columns in ``text`` are text (``""`` where empty), every other one kept must hold numbers (NaN
    where empty). Columns of neither list are dropped: a newer writer may add some.
    """
    if not file.is_file():
        raise ReportError(f"{file}: file missing; the folder holds {files}")
    try:
        frame = stored.read_csv(file, required=required, text=text)
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None
    present = [column for column in optional if column in frame.columns and column not in required]
    # The checked reader converted the required numbers; an optional column is a number column only
    # if pandas could parse every cell of it as one (empty cells are NaN).
    wrong = [c for c in present if c not in text and not pd.api.types.is_numeric_dtype(frame[c])]
    if wrong:
        raise ReportError(f"{file}: not a number in column(s) {', '.join(wrong)}")
    kept = frame.loc[:, [*required, *present]].copy()
    for column in present:
        if column not in text:
            kept[column] = kept[column].astype(float)
    return kept


def _check_agreement(path: Path, config: dict[str, Any], metrics: pd.DataFrame, traj: pd.DataFrame) -> None:
    names = list(metrics["controller"])
    if not names:
        raise ReportError(f"{path / METRICS_FILE}: no controller rows")
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise ReportError(f"{path / METRICS_FILE}: more than one row for controller(s) {', '.join(repeated)}")
    plant = config["plant"]["name"]
    others = sorted(set(metrics["plant"]) - {plant})
    if others:
        raise ReportError(
            f"{path / METRICS_FILE}: rows for plant(s) {', '.join(others)}, "
            f"but {CONFIG_FILE} is for {plant!r}"
        )
    found = {
        METRICS_FILE: sorted(names),
        TRAJECTORIES_FILE: sorted(set(traj["controller"])),
        CONFIG_FILE: sorted(config["controllers"]),
    }
    if len({tuple(v) for v in found.values()}) > 1:
        listing = "; ".join(f"{file} has {', '.join(v) or 'none'}" for file, v in found.items())
        raise ReportError(f"{path}: the files name different controllers: {listing}")
