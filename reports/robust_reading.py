"""Read a robust folder (``bench robust``) into a :class:`Robust` record, checked against the schema.

The schema is documented in :mod:`reports.schema`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from common import paths, stored
from common.errors import PathError, StoredFileError
from reports.errors import ReportError
from reports.reading import read_config, read_table
from reports.schema import (
    CONFIG_FILE,
    EPISODE_COLUMNS,
    EPISODES_FILE,
    INTERVAL_COLUMN,
    INTERVAL_METHODS,
    LOAD_COLUMN,
    METRICS_FILE,
    ROBUST_CONFIG_TYPES,
    ROBUST_KIND,
    ROBUST_METRIC_COLUMNS,
    ROBUST_METRIC_TEXT,
    ROBUST_TRAJECTORIES_FILE,
    ROBUST_TRAJECTORY_COLUMNS,
    ROBUST_TRAJECTORY_TEXT,
    SUCCESS,
    SUMMARY_COLUMNS,
    SUMMARY_FILE,
    SUMMARY_OPTIONAL,
    SUMMARY_TEXT,
    UNNAMED_INTERVAL,
    VARY_COLUMN,
    measured_columns,
    state_columns,
)

ROBUST_FILES = (
    f"{CONFIG_FILE}, {EPISODES_FILE}, {METRICS_FILE}, {ROBUST_TRAJECTORIES_FILE} and {SUMMARY_FILE}"
)
"""The files of a robust folder, as the messages name them."""
_DRAWN_PREFIXES = ("p_", "x0_", "r", "load")
"""The drawn columns of ``episodes.csv``: truth parameters, initial state, reference, load (its time
and sizes: ``load_time``, ``load_<input>``; a sequence's ``load<j>_time``, ``load<j>_<input>``)."""


@dataclass(frozen=True, eq=False)
class Robust:
    """The stored results of one ``bench robust`` folder, parsed and checked.

    The tables are read-only by convention; the renderer never changes or recomputes them.
    """

    path: Path
    """The folder."""
    config: dict[str, Any]
    """``config.json`` as parsed (keys and types as in :data:`~reports.schema.ROBUST_CONFIG_TYPES`)."""
    episodes: pd.DataFrame
    """``episodes.csv``: one row per episode (and grid value), every column numeric."""
    metrics: pd.DataFrame
    """``metrics.csv``, every row (the nominal re-runs too); ``episode``, ``success`` and the metrics
    float, ``plant``, ``controller``, ``scenario``, ``notes``, ``failure`` text."""
    trajectories: pd.DataFrame
    """``trajectories.csv.gz`` in long format (the scenario's episodes)."""
    summary: pd.DataFrame
    """``summary.csv``: the statistics per controller (and grid value) and metric."""

    @property
    def controllers(self) -> tuple[str, ...]:
        """Controller names in the order they ran: of their first rows in ``metrics.csv`` (the keys
        of ``config.json`` are sorted)."""
        return tuple(dict.fromkeys(self.scenario_metrics()["controller"]))

    @property
    def shown(self) -> dict[str, str]:
        """Each controller's name as the report shows it (see :func:`shown_names`)."""
        return shown_names(self.config, self.controllers)

    @property
    def worst(self) -> dict[str, dict[str, Any]]:
        """``config.json``'s ``worst_episodes`` (controller -> ``{"episode", "vary_value", "command",
        ...}``: ``bench robust``'s choice of each controller's worst episode), or ``{}``."""
        worst: dict[str, dict[str, Any]] = self.config.get("worst_episodes") or {}
        return worst

    @property
    def scenario(self) -> str:
        """The scenario's name."""
        return str(self.config["scenario"]["name"])

    @property
    def vary(self) -> dict[str, Any] | None:
        """The robustness grid (``{"parameter": str, "values": [float]}``), or ``None``."""
        vary: dict[str, Any] | None = self.config["vary"]
        return vary

    @property
    def keys(self) -> tuple[str, ...]:
        """The columns naming one episode of one controller: ``episode``, and ``vary_value`` in a grid."""
        return ("episode", VARY_COLUMN) if VARY_COLUMN in self.metrics else ("episode",)

    def interval_method(self, *, rates: bool) -> str:
        """The name of the method of the stored intervals (:data:`~reports.schema.INTERVAL_METHODS`) of
        the success rows (``rates``) or of the metric rows, as ``summary.csv`` records it; the methods
        joined with ``" / "`` where its rows differ, ``"unnamed"`` for a row that names none."""
        rows = self.summary[(self.summary["metric"] == SUCCESS) == rates]
        stored = rows[INTERVAL_COLUMN] if INTERVAL_COLUMN in rows else [UNNAMED_INTERVAL] * len(rows)
        methods = dict.fromkeys(INTERVAL_METHODS.get(m, m) if m else "unnamed" for m in stored)
        return " / ".join(methods) or INTERVAL_METHODS[UNNAMED_INTERVAL]

    def scenario_metrics(self) -> pd.DataFrame:
        """The rows of ``metrics.csv`` of the scenario's own episodes (not the nominal re-runs)."""
        return self.metrics[self.metrics["scenario"] == self.scenario]

    def controller_trajectories(self, controller: str) -> pd.DataFrame:
        """The trajectory rows of the scenario's episodes of one controller."""
        rows = self.trajectories
        return rows[(rows["controller"] == controller) & (rows["scenario"] == self.scenario)]

    def trajectory(self, controller: str, key: tuple[float, ...]) -> pd.DataFrame:
        """The rows of one episode (values of :attr:`keys`) of one controller, ordered by ``k``."""
        rows = self.controller_trajectories(controller)
        for column, value in zip(self.keys, key, strict=True):
            rows = rows[rows[column] == value]
        return rows.sort_values("k", kind="stable")


def shown_names(config: dict[str, Any], controllers: tuple[str, ...]) -> dict[str, str]:
    """The name the report shows for each controller: a learned agent's says what it was trained on.

    Parameters
    ----------
    config : dict
        ``config.json`` of the folder; its ``designs`` are read.
    controllers : tuple of str
        The controller names, as ``metrics.csv`` holds them (``td3``, ``td3@<agent>``, ``pid``).

    Returns
    -------
    dict
        Controller name -> shown name. A controller whose design records ``training_scenario`` (a
        TD3 agent: the scenario's identity, :func:`scenarios.library.scenario_identity`, so a user's
        file named like a library scenario with other content is ``<name>-<digest>``; null for the
        nominal plant) shows as ``<controller> (trained: <scenario>|nominal)``, its name before any
        ``@<variant>``, with the agent's observation where the design records one (``td3 (trained:
        load-random, increment)``); where two shown names would be equal, the design's trainer and
        seed are added (``td3 (trained: nominal, sb3 seed 0)``), and where they are still equal, the
        controller's full name is kept. Every other
        controller shows its own name, as does an agent recorded before designs named their training
        scenario.
    """
    designs = config.get("designs") or {}
    trained = {
        name: designs[name]
        for name in controllers
        if isinstance(designs.get(name), dict) and "training_scenario" in designs[name]
    }

    def shown(name: str, detail: bool) -> str:
        design = trained[name]
        text = f"trained: {design['training_scenario'] or 'nominal'}"
        if design.get("observation", "paper") != "paper":  # integral, increment
            text += f", {design['observation']}"
        if detail:
            text += f", {design.get('trainer')} seed {design.get('seed')}"
        return f"{name.split('@', 1)[0]} ({text})"

    names = {name: shown(name, False) if name in trained else name for name in controllers}
    for detail in (True, None):
        counts = Counter(names.values())
        for name in trained:
            if counts[names[name]] > 1:
                names[name] = name if detail is None else shown(name, True)
    return names


def is_robust(folder: str | Path) -> bool:
    """Whether ``folder`` holds a robust folder: its ``config.json`` says ``"kind": "robust"``.

    An unreadable or missing ``config.json`` is not a robust folder (the run reader then says what is
    wrong with it).
    """
    try:
        config = stored.read_json(Path(folder) / CONFIG_FILE)
    except StoredFileError:
        return False
    return bool(config.get("kind") == ROBUST_KIND)


def read_robust(folder: str | Path) -> Robust:
    """Read and check the result files of one robust folder.

    Parameters
    ----------
    folder : str or Path
        Directory written by ``bench robust`` (the files of :mod:`reports.schema`).

    Returns
    -------
    Robust
        The parsed configuration and tables.

    Raises
    ------
    ReportError
        If a file is missing or unreadable, lacks keys or columns of the schema, holds a non-number in
        a numeric column, describes a plant with more than one input or output, or the files disagree
        on the plant, the controllers or the episodes.
    """
    path = Path(folder)
    try:
        paths.require(path, "robust folder", kind="folder")
    except PathError as exc:
        raise ReportError(str(exc)) from None
    config = read_config(path / CONFIG_FILE, ROBUST_CONFIG_TYPES, ROBUST_FILES)
    _check_config(path / CONFIG_FILE, config)
    names = config["plant"]["state_names"]
    optional = (VARY_COLUMN,)
    episodes = _read_episodes(path / EPISODES_FILE)
    metrics = read_table(
        path / METRICS_FILE, ROBUST_METRIC_COLUMNS, ROBUST_METRIC_TEXT, optional, ROBUST_FILES
    )
    trajectories = read_table(
        path / ROBUST_TRAJECTORIES_FILE,
        ROBUST_TRAJECTORY_COLUMNS + state_columns(names),
        ROBUST_TRAJECTORY_TEXT,
        (*optional, *measured_columns(names), LOAD_COLUMN),
        ROBUST_FILES,
    )
    summary = read_table(
        path / SUMMARY_FILE,
        SUMMARY_COLUMNS,
        SUMMARY_TEXT,
        (*optional, *SUMMARY_OPTIONAL, INTERVAL_COLUMN),
        ROBUST_FILES,
    )
    robust = Robust(path, config, episodes, metrics, trajectories, summary)
    _check_agreement(robust)
    return robust


def _check_config(file: Path, config: dict[str, Any]) -> None:
    if config["kind"] != ROBUST_KIND:
        raise ReportError(f"{file}: kind is {config['kind']!r}; a robust folder has kind {ROBUST_KIND!r}")
    vary = config["vary"]
    if vary is not None:
        values = vary.get("values")
        if not isinstance(vary.get("parameter"), str) or not values or not _numbers(values):
            expected = '{"parameter": <name>, "values": [<number>, ...]}'
            raise ReportError(f"{file}: vary must be null or {expected}, got {vary!r}")
    worst = config.get("worst_episodes", {})
    entries = worst.values() if isinstance(worst, dict) else [None]
    for entry in entries:
        if not (
            isinstance(entry, dict)
            and _numbers([entry.get("episode")])
            and isinstance(entry.get("command"), str)
            and (entry.get("vary_value") is None or _numbers([entry["vary_value"]]))
        ):
            raise ReportError(
                f'{file}: worst_episodes must map each controller to {{"episode": <int>, "vary_value": '
                f'<number or null>, "command": <str>, ...}}, got {entry!r}'
            )


def _numbers(values: Any) -> bool:
    """Whether ``values`` is a list of JSON numbers (not booleans)."""
    return isinstance(values, list) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in values
    )


def _read_episodes(file: Path) -> pd.DataFrame:
    if not file.is_file():
        raise ReportError(f"{file}: file missing; the folder holds {ROBUST_FILES}")
    try:
        return stored.read_csv(file, required=EPISODE_COLUMNS, numeric="others")
    except StoredFileError as exc:
        raise ReportError(str(exc)) from None


def drawn_columns(episodes: pd.DataFrame) -> tuple[str, ...]:
    """The columns of ``episodes.csv`` that hold drawn values (``p_*``, ``x0_*``, ``r``, ``r_*``,
    ``load*``)."""
    return tuple(str(c) for c in episodes.columns if str(c).startswith(_DRAWN_PREFIXES))


def _check_agreement(robust: Robust) -> None:
    path, config = robust.path, robust.config
    plant = config["plant"]["name"]
    others = sorted(set(robust.metrics["plant"]) - {plant})
    if others:
        raise ReportError(
            f"{path / METRICS_FILE}: rows for plant(s) {', '.join(others)}, "
            f"but {CONFIG_FILE} is for {plant!r}"
        )
    rows = robust.scenario_metrics()
    if not len(rows):
        raise ReportError(f"{path / METRICS_FILE}: no rows of the scenario {robust.scenario!r}")
    if "vary_value" in robust.keys and config["vary"] is None:
        raise ReportError(f"{path / METRICS_FILE}: has {VARY_COLUMN} but {CONFIG_FILE} has no vary")
    keys = ["controller", "scenario", *robust.keys]
    repeated = robust.metrics.duplicated(keys)
    if repeated.any():
        first = robust.metrics.loc[:, keys].iloc[repeated.to_numpy().argmax()]
        where = ", ".join(f"{k} {_plain(v)}" for k, v in first.items())
        raise ReportError(f"{path / METRICS_FILE}: more than one row for {where}")
    found = {
        CONFIG_FILE: sorted(config["controllers"]),
        METRICS_FILE: sorted(set(rows["controller"])),
        ROBUST_TRAJECTORIES_FILE: sorted(set(robust.trajectories["controller"])),
    }
    if len({tuple(v) for v in found.values()}) > 1:
        listing = "; ".join(f"{file} has {', '.join(v) or 'none'}" for file, v in found.items())
        raise ReportError(f"{path}: the files name different controllers: {listing}")
    if VARY_COLUMN in robust.keys and VARY_COLUMN not in robust.trajectories:
        raise ReportError(
            f"{path / ROBUST_TRAJECTORIES_FILE}: missing column {VARY_COLUMN} (metrics.csv has it)"
        )
    columns = ["controller", "scenario", *robust.keys, "k"]
    samples = robust.trajectories.duplicated(columns)
    if samples.any():
        first = robust.trajectories.loc[:, columns].iloc[samples.to_numpy().argmax()]
        where = ", ".join(f"{k} {_plain(v)}" for k, v in first.items())
        raise ReportError(f"{path / ROBUST_TRAJECTORIES_FILE}: more than one row for {where}")
    unknown = sorted(set(robust.summary["controller"]) - set(robust.controllers))
    if unknown:
        raise ReportError(f"{path / SUMMARY_FILE}: rows for controller(s) {', '.join(unknown)} not run")
    _check_summary(robust)


def _check_summary(robust: Robust) -> None:
    """``summary.csv`` against what the folder records it holds: one row per controller of
    ``config.json`` (per grid value of its ``vary``) and metric, every block the same metrics, the
    success rate among them. A file cut at a line boundary passes the reader's line checks; its last
    block then lacks rows (at least ``success``, written last), and it is refused here rather than
    shown with a controller missing."""
    file, summary = robust.path / SUMMARY_FILE, robust.summary
    vary = robust.config["vary"]
    values = len(vary["values"]) if vary is not None else 1
    keys = ["controller", "metric", *([VARY_COLUMN] if vary is not None else [])]
    if vary is not None and VARY_COLUMN not in summary.columns:
        raise ReportError(f"{file}: missing column {VARY_COLUMN} ({CONFIG_FILE} has a vary)")
    repeated = summary.duplicated(keys)
    if repeated.any():
        first = summary.loc[:, keys].iloc[repeated.to_numpy().argmax()]
        raise ReportError(
            f"{file}: more than one row for {', '.join(f'{k} {_plain(v)}' for k, v in first.items())}"
        )
    metrics = sorted(set(summary["metric"]))
    if SUCCESS not in metrics:
        raise ReportError(f"{file}: no {SUCCESS!r} rows: the file is cut or damaged")
    counts = summary.groupby("controller").size().to_dict()
    short = [c for c in robust.controllers if counts.get(c, 0) != values * len(metrics)]
    if short:
        found = ", ".join(f"{c} {counts.get(c, 0)}" for c in short)
        raise ReportError(
            f"{file}: expected {values * len(metrics)} rows per controller of {CONFIG_FILE} ({len(metrics)} "
            f"metrics x {values} grid value(s)), found {found}: the file is cut or damaged"
        )


def _plain(value: Any) -> Any:
    """A key cell as printed: whole floats (episode indices) as ints."""
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    return value
