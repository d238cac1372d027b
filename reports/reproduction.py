"""Render a reproduction folder (``bench reproduce``) to figures, ``report.md`` and ``report.html``.

Like :func:`reports.render` for a run, this reads only the stored files (``reproduction.json``,
``comparison.csv``, ``metrics.csv``, ``trajectories.csv.gz``, ``training_curves.csv``) and recomputes
no metric: the verdicts and intervals are the ones ``bench reproduce`` stored. The only choices made
here are of presentation: which TD3 seed a trajectory figure shows (the one whose Tr is the median
of the entry's seeds, the lowest seed on a tie, so the figure shows a typical agent rather than
seed 0) and the percentile band of the training curves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from common import stored
from common.atomic import write_atomic
from common.errors import StoredFileError
from reports.context import Item, _text
from reports.errors import ReportError
from reports.figures import FigureFile, _axes, _png, _values
from reports.schema import METRIC_TABLE_COLUMNS
from reports.table import format_value, sort_key

MARKER_FILE = "reproduction.json"
TRAJECTORIES_FILE = "trajectories.csv.gz"
_TABLE_FIGURES = {
    "I": ("2", "3"),
    "II": ("4", "5"),
    "III": ("6", "8"),
}
"""The paper's figure numbers of each table's training curves and error trajectories."""


@dataclass(frozen=True)
class ComparisonRow:
    """One published metric of one entry, as printed."""

    preset: str
    metric: str
    paper: str
    ours: str
    """Median and its 95 % interval across seeds."""
    seed_range: str
    diff: str
    tolerance: str
    verdict: str
    reason: str
    classical: tuple[str, ...]
    """The classical controllers' values of the same metric, in the order of ``Reproduction.classical``."""
    sort_keys: tuple[str, ...]
    """Numeric sort keys of paper, ours, diff (for the sortable HTML table)."""


@dataclass(frozen=True)
class TableSection:
    """One of the paper's tables."""

    name: str
    rows: tuple[ComparisonRow, ...]
    matched: int
    judged: int
    figures: tuple[FigureFile, ...]


@dataclass(frozen=True)
class Reproduction:
    """Everything the reproduction templates print."""

    title: str
    seeds: str
    trainer: str
    classical: tuple[str, ...]
    tables: tuple[TableSection, ...]
    tolerances: tuple[Item, ...]
    unstated: tuple[str, ...]
    provenance: tuple[Item, ...]
    command: str
    packages: tuple[Item, ...]


def is_reproduction(folder: str | Path) -> bool:
    """Whether ``folder`` holds a reproduction (its marker file)."""
    return (Path(folder) / MARKER_FILE).is_file()


def render_reproduction(folder: str | Path, *, title: str | None = None) -> list[Path]:
    """Write ``figures/*.png``, ``report.md`` and ``report.html`` of a reproduction folder.

    Raises
    ------
    ReportError
        If a stored file is missing or unreadable; nothing is written then.
    """
    from reports.render import _environment

    path = Path(folder)
    meta, comparison, metrics, trajectories, curves = _read(path)
    classical = _classical(path, meta, comparison)
    sections = []
    for table in sorted(comparison["table"].unique(), key=lambda t: ("I", "II", "III").index(t)):
        rows = comparison[comparison["table"] == table]
        figures = _figures(str(table), rows, metrics, trajectories, curves)
        judged = rows[rows["verdict"].isin(["match", "differs", "not matched"])]
        values = rows[list(classical)].to_numpy(dtype=float)
        sections.append(
            TableSection(
                str(table),
                tuple(_row(r, v) for r, v in zip(rows.itertuples(index=False), values, strict=True)),
                int((judged["verdict"] == "match").sum()),
                len(judged),
                figures,
            )
        )
    plan, provenance = meta["plan"], meta["provenance"]
    report = Reproduction(
        title=title or _title([s.name for s in sections]),
        seeds=", ".join(str(s) for s in plan["seeds"]),
        trainer=str(plan["trainer"]),
        classical=classical,
        tables=tuple(sections),
        tolerances=tuple(
            Item(f"{cls} plants: {metric}", spec["text"])
            for cls, table in meta["tolerances"].items()
            for metric, spec in table.items()
        ),
        unstated=tuple(meta["unstated"]),
        provenance=tuple(
            Item(key, _text(provenance[key]))
            for key in ("created", "git_revision", "python", "platform", "threads", "seed")
        ),
        command=provenance["command"],
        packages=tuple(Item(n, _text(provenance["packages"][n])) for n in sorted(provenance["packages"])),
    )
    env = _environment()
    markdown = env.get_template("reproduction.md.j2").render(report=report)
    html = env.get_template("reproduction.html.j2").render(report=report)
    written = [write_atomic(path / f.relpath, f.png) for s in sections for f in s.figures]
    written.append(write_atomic(path / "report.md", markdown.encode("utf-8")))
    written.append(write_atomic(path / "report.html", html.encode("utf-8")))
    return written


def _title(tables: list[str]) -> str:
    if len(tables) == 1:
        return f"Reproduction of the paper's Table {tables[0]}"
    return "Reproduction of the paper's Tables " + ", ".join(tables)


_COMPARISON_TEXT = ("table", "preset", "plant", "metric", "ours_column", "reason", "tolerance", "verdict")
"""Text columns of ``comparison.csv``."""
_COMPARISON_NUMBERS = ("paper", "median", "low", "high", "seed_min", "seed_max", "n", "diff")
"""Numeric columns ``comparison.csv`` must have (every column that is not text is checked)."""
_METRIC_TEXT = ("plant", "controller", "notes")
_TRAJECTORY_TEXT = ("preset", "controller", "status")


def _read(path: Path) -> tuple[dict[str, Any], pd.DataFrame, pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    try:
        meta = stored.read_json(path / MARKER_FILE)
        comparison = stored.read_csv(
            path / "comparison.csv",
            required=_COMPARISON_TEXT + _COMPARISON_NUMBERS,
            text=_COMPARISON_TEXT,
            numeric="others",
        )
        metric_numbers = (
            "seed",
            *(m for m in METRIC_TABLE_COLUMNS if m not in _METRIC_TEXT),
        )
        metrics = stored.read_csv(
            path / "metrics.csv",
            required=("preset", "plant", "controller", *metric_numbers, "notes"),
            text=("preset", "plant", "controller", "notes"),
        )
        trajectories = stored.read_csv(
            path / TRAJECTORIES_FILE,
            required=("preset", "controller", "k", "t"),
            text=_TRAJECTORY_TEXT,
            numeric="others",
        )
        curves_file = path / "training_curves.csv"
        has_curves = bool(stored.read_text(curves_file).strip())
        curve_columns = ("preset", "seed", "controller", "episode", "steps", "return")
        curves = (
            stored.read_csv(curves_file, required=curve_columns, text=("preset", "controller"))
            if has_curves
            else pd.DataFrame()
        )
    except StoredFileError as exc:
        raise ReportError(f"{path} is not a readable reproduction folder: {exc}") from None
    for name in ("plan", "tolerances", "unstated", "provenance"):
        if name not in meta:
            raise ReportError(f"{path / MARKER_FILE} lacks {name!r}")
    for column in ("reason", "tolerance", "verdict"):
        comparison[column] = comparison[column].fillna("").astype(str)
    return meta, comparison, metrics, trajectories, curves


def _number(value: float) -> str:
    return format_value(value, ".4g")


def _classical(path: Path, meta: dict[str, Any], comparison: pd.DataFrame) -> tuple[str, ...]:
    """The classical controllers of the stored plan (every controller but TD3), in its order; each
    has a column of ``comparison.csv``."""
    plan = meta["plan"]
    controllers = plan.get("controllers") if isinstance(plan, dict) else None
    if not isinstance(controllers, list) or not all(isinstance(c, str) for c in controllers):
        raise ReportError(f"{path / MARKER_FILE}: plan.controllers must be a list of names")
    classical = tuple(c for c in controllers if c != "td3")
    missing = [c for c in classical if c not in comparison.columns]
    if missing:
        raise ReportError(
            f"{path / 'comparison.csv'} lacks the column(s) {', '.join(missing)} of the plan's "
            f"controllers {', '.join(controllers)}"
        )
    return classical


def _row(r: Any, classical: np.ndarray) -> ComparisonRow:
    ours = _number(r.median)
    if math.isfinite(r.median) and r.n > 1:
        ours += f" [{_number(r.low)}, {_number(r.high)}]"
    # Counts are read as floats, as every number of a stored table: shown as the integers they are.
    seed_range = f"{_number(r.seed_min)}–{_number(r.seed_max)} ({r.n:.0f}/{r.seeds:.0f})"
    return ComparisonRow(
        preset=r.preset,
        metric=r.metric if r.metric != "CE" else "CE (ours: CE_abs)",
        paper=_number(r.paper),
        ours=ours,
        seed_range=seed_range,
        diff=_number(r.diff),
        tolerance=r.tolerance,
        verdict=r.verdict,
        reason=r.reason,
        classical=tuple(_number(float(v)) for v in classical),
        sort_keys=(sort_key(r.paper), sort_key(r.median), sort_key(r.diff)),
    )


def typical_seed(metrics: pd.DataFrame, preset: str) -> int | None:
    """The TD3 seed of ``preset`` whose Tr is the median of its seeds (lowest seed on a tie)."""
    rows = metrics[(metrics["preset"] == preset) & (metrics["controller"] == "td3")]
    rows = rows[np.isfinite(rows["Tr"].to_numpy(dtype=float))]
    if not len(rows):
        return None
    ordered = rows.sort_values(["Tr", "seed"], kind="stable")
    return int(ordered["seed"].iloc[(len(ordered) - 1) // 2])


def _figures(
    table: str, rows: pd.DataFrame, metrics: pd.DataFrame, trajectories: pd.DataFrame, curves: pd.DataFrame
) -> tuple[FigureFile, ...]:
    presets = list(dict.fromkeys(rows["preset"]))
    fig_train, fig_error = _TABLE_FIGURES.get(table, ("?", "?"))
    out = []
    if len(curves) and curves["preset"].isin(presets).any():
        out.append(
            FigureFile(
                f"table{table}-training",
                f"Table {table}: median return per training episode across seeds, band from the 25th to "
                f"the 75th percentile{_smoothing_note(curves, presets)} (the paper's Fig. {fig_train}).",
                _training(curves[curves["preset"].isin(presets)], presets),
            )
        )
    chosen = {p: typical_seed(metrics, p) for p in presets}
    out.append(
        FigureFile(
            f"table{table}-error",
            f"Table {table}: tracking error of the TD3 agent of each entry, the seed with the median Tr "
            f"(the paper's Fig. {fig_error}); the seed is in the legend.",
            _trajectories(trajectories, chosen, "e", "error e = r − y"),
        )
    )
    if rows["plant"].iloc[0] == "pendulum":
        out.append(
            FigureFile(
                f"table{table}-response",
                f"Table {table}: pendulum angle from 0 (upright) to the reference π (dashed; −π, dotted, is "
                "the same angle), the same agents (the paper's Fig. 7).",
                _trajectories(trajectories, chosen, "y", "angle θ [rad]", reference=True),
            )
        )
    return tuple(out)


def _training(curves: pd.DataFrame, presets: list[str]) -> bytes:
    fig, ax = _axes("Training", "episode return")
    ax.set_xlabel("episode")
    for i, name in enumerate(presets):
        wide = curves[curves["preset"] == name].pivot_table(index="episode", columns="seed", values="return")
        if wide.empty:
            continue
        q = np.nanpercentile(wide.to_numpy(dtype=float), [25, 50, 75], axis=1)
        window = _smoothing(len(wide))
        if window > 1:  # episodes from random initial states: a moving median shows the trend
            q = pd.DataFrame(q.T).rolling(window, center=True, min_periods=1).median().to_numpy().T
        episodes = wide.index.to_numpy(dtype=float)
        ax.plot(episodes, q[1], color=f"C{i % 10}", label=name)
        ax.fill_between(episodes, q[0], q[2], color=f"C{i % 10}", alpha=0.2, linewidth=0)
    ax.set_yscale("symlog")
    _legend(fig)
    return _png(fig)


def _smoothing_note(curves: pd.DataFrame, presets: list[str]) -> str:
    episodes = int(curves.loc[curves["preset"].isin(presets), "episode"].max())
    window = _smoothing(episodes)
    return f", moving median over {window} episodes" if window > 1 else ""


def _smoothing(episodes: int) -> int:
    """Moving-median window of the training figure: 1 % of the episodes (1 for 150 episodes)."""
    return max(1, episodes // 100)


def _trajectories(
    trajectories: pd.DataFrame,
    chosen: dict[str, int | None],
    column: str,
    ylabel: str,
    reference: bool = False,
) -> bytes:
    fig, ax = _axes("TD3 per entry", ylabel)
    td3 = trajectories[trajectories["controller"] == "td3"]
    horizon, view = 0.0, 0.0
    for i, (name, seed) in enumerate(chosen.items()):
        rows = td3[(td3["preset"] == name) & (td3["seed"] == (seed if seed is not None else 0))]
        if not len(rows):
            continue
        horizon = max(horizon, float(rows["t"].max()))
        view = max(view, _active_until(rows, column))
        label = f"{name} (seed {seed})" if seed is not None else f"{name} (seed 0, Tr undefined)"
        ax.plot(_values(rows, "t"), _values(rows, column), color=f"C{i % 10}", linewidth=1.3, label=label)
        if reference and i == 0:
            t, r = _values(rows, "t"), _values(rows, "r")
            ax.plot(t, r, color="black", linestyle="--", label="reference π")
            ax.plot(t, r - 2 * np.pi, color="0.4", linestyle=":", label="−π (the same angle)")
    if not reference:
        ax.axhline(0.0, color="0.6", linewidth=0.8)
    if horizon > 0:
        # Show the transients, not 50 s of flat line: up to 1.5 times the last time any curve moved.
        ax.set_xlim(0.0, min(horizon, max(1.5 * view, 0.1 * horizon)))
    _legend(fig)
    return _png(fig)


def _active_until(rows: pd.DataFrame, column: str) -> float:
    """The last time ``column`` is more than 2 % of its range away from its final value."""
    t, v = _values(rows, "t"), _values(rows, column)
    span = float(np.nanmax(v) - np.nanmin(v))
    away = np.flatnonzero(np.abs(v - v[-1]) > 0.02 * span) if span > 0 else np.array([], dtype=int)
    return float(t[away[-1]]) if len(away) else 0.0


def _legend(fig: Figure) -> None:
    fig.legend(loc="outside right upper", fontsize="small")
