"""What the robust report's templates show, gathered once from a :class:`~reports.robust_reading.Robust`.

Every number printed is a stored one (``summary.csv``, ``metrics.csv``, ``episodes.csv``,
``config.json``), formatted; the report only counts (failures per controller, episodes without a
value). It chooses nothing: each controller's worst episode and the command that replays it are
``bench robust``'s (``config.json``'s ``worst_episodes``, :func:`bench.workflows.robust.worst_episodes`).

Size: one documented dataclass per section the templates show (their fields are the templates'
vocabulary) and the functions that fill them.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from reports.context import Item, _settings, _text
from reports.errors import ReportError
from reports.figures import FigureFile
from reports.robust_reading import Robust, drawn_columns
from reports.schema import (
    CONFIG_FILE,
    METRICS_FILE,
    SUCCESS,
    SUMMARY_PROVENANCE,
    SUMMARY_TEXT,
    TARGET_KEY,
    VARY_COLUMN,
)
from reports.table import MISSING, format_value, sort_key

_SCENARIO_TEXT = ("name", "description", "plants")
"""Keys of the scenario printed apart (name and description) or not at all (other plants' parts)."""
REQUIRES = "not diverged and settled within the horizon"
"""What success requires besides the constraints, where ``config.json`` does not say (the brief's rule)."""
_SCENARIO_ORDER = ("truth", "initial", "reference", "noise", "load", "process", "min_step", "source")
"""The scenario's parts in the order of its TOML schema; any other key follows, sorted."""
_NUMBER = re.compile(r"\s*=\s*[-+]?(?:\d[\d.]*(?:[eE][-+]?\d+)?|inf|nan)", re.IGNORECASE)


@dataclass(frozen=True)
class Cell:
    """One printed value of a table and its exact sort key (``""`` where missing or text)."""

    text: str
    """The value as printed."""
    sort_key: str
    """The stored number for sorting the HTML table (see :func:`reports.table.sort_key`)."""


@dataclass(frozen=True)
class SuccessRow:
    """One controller's (and grid value's) line of the success-rate table."""

    controller: str
    """Controller name."""
    shown: str
    """The name shown (:func:`~reports.robust_reading.shown_names`: a TD3 agent's says what it was
    trained on)."""
    vary: str
    """The grid value (``""`` without a grid)."""
    cells: tuple[Cell, ...]
    """Rate, its interval, judged episodes, failures, not judged, Δ rate vs nominal, median IAE and
    its Δ vs nominal, in the order of :data:`SUCCESS_HEADERS`."""
    reason: str
    """The most common failure reason with its count, and an example of its full text."""


SUCCESS_HEADERS: tuple[str, ...] = (
    "success rate [%]",
    "{method} 95 % interval [%]",
    "judged",
    "failures",
    "not judged",
    "Δ rate vs nominal [pp]",
    "median IAE [e·s]",
    "Δ IAE vs nominal",
)
"""The numeric columns of the success-rate table; ``{method}`` is the name of the method of the stored
rate intervals (:meth:`~reports.robust_reading.Robust.interval_method`: ``Wilson``)."""


@dataclass(frozen=True)
class WorstRow:
    """The worst episode of one controller and how to replay it."""

    controller: str
    """Controller name."""
    shown: str
    """The name shown, as in :class:`SuccessRow`."""
    episode: int
    """Episode index."""
    seed: int
    """The episode's seed (``episodes.csv``)."""
    vary: str
    """The grid value, ``""`` without a grid."""
    iae: str
    """Its IAE as printed, or :data:`~reports.table.MISSING`."""
    why: str
    """Why it failed (``failure``), or its notes, or ``""``."""
    drawn: str
    """What was drawn for the episode (truth parameters, initial state, reference)."""
    command: str
    """The ``bench run`` command line that replays it."""


@dataclass(frozen=True)
class SummaryTable:
    """``summary.csv`` as printed, every row in file order."""

    headers: tuple[str, ...]
    """Column names."""
    numeric: tuple[bool, ...]
    """Per column, whether it is numeric (sorts by value)."""
    rows: tuple[tuple[Cell, ...], ...]
    """The rows."""


@dataclass(frozen=True)
class RobustReport:
    """Everything the robust Markdown and HTML templates print."""

    title: str
    """Report title."""
    summary: tuple[Item, ...]
    """The plant, the episodes and the grid."""
    scenario: tuple[Item, ...]
    """The scenario: name, description and its resolved parts."""
    spec: str
    """The success specification as written (``"SSE<=2"``)."""
    requires: str
    """What success requires besides the constraints, as ``config.json`` states it (``spec.requires``),
    or :data:`REQUIRES`."""
    grid: bool
    """Whether the folder is a robustness grid (the tables get a grid-value column)."""
    parameter: str
    """The varied parameter, ``""`` without a grid."""
    success_headers: tuple[str, ...]
    """:data:`SUCCESS_HEADERS`, with the method of the rate intervals."""
    rate_interval: str
    """The method of the success rates' intervals as ``summary.csv`` names it (``Wilson``)."""
    metric_interval: str
    """The method of the metrics' intervals as ``summary.csv`` names it (``percentile bootstrap``)."""
    success: tuple[SuccessRow, ...]
    """The success-rate table."""
    worst: tuple[WorstRow, ...]
    """The worst episode of each controller that ``config.json`` records one of."""
    worst_missing: tuple[str, ...]
    """The controllers (as shown) whose worst episode ``config.json`` does not record."""
    metric_figures: tuple[FigureFile, ...]
    """One box plot per metric."""
    envelope_figures: tuple[FigureFile, ...]
    """One envelope per controller."""
    grid_figures: tuple[FigureFile, ...]
    """The robustness-grid figure, if any."""
    table: SummaryTable
    """``summary.csv``."""
    settings: tuple[Item, ...]
    """One line of settings per controller."""
    designs: tuple[Item, ...]
    """One line of resolved (nominal) design per controller that recorded one."""
    provenance: tuple[Item, ...]
    """Where and how the results were made."""
    command: str
    """The command line that made the results."""
    packages: tuple[Item, ...]
    """Package versions."""


def build_robust_report(robust: Robust, figures: tuple[FigureFile, ...], title: str | None) -> RobustReport:
    """Gather the printable content of ``robust``; ``title`` ``None`` names the plant and scenario."""
    config = robust.config
    provenance = config["provenance"]
    fields = ("created", "git_revision", "python", "platform", "threads", "seed")
    vary = robust.vary
    return RobustReport(
        title=title
        if title is not None
        else f"Robustness report: {config['plant']['name']}, {robust.scenario}",
        summary=_summary(robust),
        scenario=_scenario(config["scenario"]),
        spec=str(config["spec"]["text"]),
        requires=str(config["spec"].get("requires") or REQUIRES),
        grid=VARY_COLUMN in robust.keys,
        parameter=str(vary["parameter"]) if vary is not None else "",
        success_headers=tuple(h.format(method=robust.interval_method(rates=True)) for h in SUCCESS_HEADERS),
        rate_interval=robust.interval_method(rates=True),
        metric_interval=robust.interval_method(rates=False),
        success=success_rows(robust),
        worst=tuple(row for name in robust.controllers if (row := worst_row(robust, name)) is not None),
        worst_missing=tuple(robust.shown[name] for name in robust.controllers if name not in robust.worst),
        metric_figures=tuple(f for f in figures if f.name.startswith("metric-")),
        envelope_figures=tuple(f for f in figures if f.name.startswith("envelope-")),
        grid_figures=tuple(f for f in figures if f.name == "grid"),
        table=_summary_table(robust.summary),
        settings=tuple(Item(name, _settings(config["controllers"][name])) for name in robust.controllers),
        designs=tuple(
            Item(name, _settings(config["designs"][name]))
            for name in robust.controllers
            if name in (config.get("designs") or {})
        ),
        provenance=(*(Item(key, _text(provenance[key])) for key in fields), *_resummarised(config)),
        command=str(provenance["command"]),
        packages=tuple(Item(n, _text(provenance["packages"][n])) for n in sorted(provenance["packages"])),
    )


def _resummarised(config: dict[str, Any]) -> tuple[Item, ...]:
    """The line that says when and how ``summary.csv`` was computed again, where ``config.json`` says so."""
    record = config.get(SUMMARY_PROVENANCE)
    if not isinstance(record, dict):
        return ()
    when = ", ".join(f"{key} {_text(record.get(key))}" for key in ("created", "git_revision"))
    return (Item("summary.csv", f"computed again from metrics.csv ({when}): {_text(record.get('command'))}"),)


def _summary(robust: Robust) -> tuple[Item, ...]:
    config, plant = robust.config, robust.config["plant"]
    dt, steps = float(plant["dt"]), int(config["steps"])
    bounds = zip(plant["u_low"], plant["input_names"], plant["u_high"], strict=True)
    items = [
        Item("plant", plant["name"]),
        Item("update rule", plant["update"]),
        Item(
            "nominal parameters", ", ".join(f"{k} = {_text(v)}" for k, v in plant["params"].items()) or "none"
        ),
        Item("input bounds", ", ".join(f"{_text(lo)} ≤ {name} ≤ {_text(hi)}" for lo, name, hi in bounds)),
        Item("steps", f"{steps} ({format(steps * dt, '.6g')} s, dt = {_text(plant['dt'])} s)"),
        Item("episodes per controller", _text(config["episodes"])),
        Item("seed", _text(config["seed"])),
        Item("controllers", ", ".join(robust.shown.values())),
        *_agents(robust),
    ]
    k = _target_k(config)
    if k is not None:
        items.append(Item("specification K", f"{_text(k)} 1/s"))
    if robust.vary is not None:
        values = ", ".join(_text(v) for v in robust.vary["values"])
        items.append(Item("robustness grid", f"truth {robust.vary['parameter']} ∈ {{{values}}}"))
    return tuple(items)


def _agents(robust: Robust) -> list[Item]:
    """One line per controller shown under another name (a TD3 agent): its name, agent label and hash."""
    designs = robust.config.get("designs") or {}
    items = []
    for name, shown in robust.shown.items():
        if shown != name:
            design = designs[name]
            agent = f"agent {design.get('label')}, hash {str(design.get('agent_hash'))[:12]}"
            items.append(Item(shown, f"{name}: {agent}, {design.get('training_steps')} steps"))
    return items


def _target_k(config: dict[str, Any]) -> Any:
    """The decay target's K where the folder records it (``target``, :data:`~reports.schema.TARGET_KEY`),
    or None."""
    target = config.get(TARGET_KEY)
    return target.get("K") if isinstance(target, dict) else None


def _scenario(scenario: dict[str, Any]) -> tuple[Item, ...]:
    items = [Item("name", str(scenario["name"]))]
    if scenario.get("description"):
        items.append(Item("description", str(scenario["description"])))
    keys = [k for k in _SCENARIO_ORDER if k in scenario]
    keys += sorted(k for k in scenario if k not in (*_SCENARIO_ORDER, *_SCENARIO_TEXT))
    items += [Item(key, _part(scenario[key])) for key in keys]
    return tuple(items)


def _part(value: Any) -> str:
    """A scenario part: ``off`` where empty, else its settings (nested ones as JSON)."""
    if value is None or value == {} or value == []:
        return "off"
    return _settings(value) if isinstance(value, dict) else _text(value)


def success_rows(robust: Robust) -> tuple[SuccessRow, ...]:
    """The success-rate table: ``summary.csv``'s ``success`` rows, in its order, with the failures of
    ``metrics.csv`` counted per row."""
    summary = robust.summary
    episodes = robust.scenario_metrics()
    rows = []
    for record in summary[summary["metric"] == SUCCESS].to_dict("records"):
        name = str(record["controller"])
        mine = episodes[episodes["controller"] == name]
        iae = summary[(summary["metric"] == "IAE") & (summary["controller"] == name)]
        if VARY_COLUMN in summary:
            value = record[VARY_COLUMN]
            iae = iae[iae[VARY_COLUMN].isna()] if pd.isna(value) else iae[iae[VARY_COLUMN] == value]
            if pd.notna(value) and VARY_COLUMN in mine:
                mine = mine[mine[VARY_COLUMN] == value]
        failed = mine[mine["success"] == 0]
        cells = (
            _cell(record["mean"], ".1f", 100),
            Cell(_interval(record["mean_low"], record["mean_high"]), sort_key(record["mean_low"])),
            _cell(record["n"], ".0f"),
            _cell(len(failed), "d"),
            _cell(int(mine["success"].isna().sum()), "d"),
            _cell(record["degradation"], "+.1f", 100),
            _cell(iae["median"].iloc[0] if len(iae) else np.nan, ".4g"),
            _cell(iae["degradation"].iloc[0] if len(iae) else np.nan, "+.4g"),
        )
        vary = (
            _text(_whole(record[VARY_COLUMN]))
            if VARY_COLUMN in summary and pd.notna(record[VARY_COLUMN])
            else ""
        )
        rows.append(SuccessRow(name, robust.shown[name], vary, cells, _reason(list(failed["failure"]))))
    return tuple(rows)


def _reason(failures: list[str]) -> str:
    """The most common kind of failure (its numbers dropped: ``SSE > 2``) with its count and an example."""
    texts = [text.strip() for text in failures if text.strip()]
    if not texts:
        return ""
    kinds = Counter(_kind(text) for text in texts)
    kind, count = kinds.most_common(1)[0]
    example = next(text for text in texts if _kind(text) == kind)
    return (
        f"{kind} ({count} of {len(texts)}), e.g. “{example}”"
        if example != kind
        else f"{kind} ({count} of {len(texts)})"
    )


def _kind(text: str) -> str:
    first = text.split(";")[0].split(":")[0].strip()
    return _NUMBER.sub("", first).strip() or first


def worst_episode(robust: Robust, controller: str) -> pd.Series | None:
    """The row of ``metrics.csv`` that ``config.json``'s ``worst_episodes`` names for ``controller``,
    or ``None`` where the folder records no choice (one written before ``bench robust`` recorded it).

    Raises
    ------
    ReportError
        If the named episode is not among the controller's rows.
    """
    stored = robust.worst.get(controller)
    if stored is None:
        return None
    rows = robust.scenario_metrics()
    rows = rows[rows["controller"] == controller]
    chosen = rows["episode"] == stored["episode"]
    if VARY_COLUMN in robust.keys:
        value = stored.get(VARY_COLUMN)
        chosen &= rows[VARY_COLUMN].isna() if value is None else rows[VARY_COLUMN] == value
    if not chosen.any():
        raise ReportError(
            f"{robust.path / CONFIG_FILE}: worst_episodes names episode {stored['episode']} of "
            f"{controller}, which {METRICS_FILE} does not hold"
        )
    return rows[chosen.to_numpy()].iloc[0]


def worst_row(robust: Robust, controller: str) -> WorstRow | None:
    """The printed :class:`WorstRow` of ``controller``'s recorded worst episode (``None``: not recorded)."""
    row = worst_episode(robust, controller)
    if row is None:
        return None
    drawn = _drawn(robust, _key(robust, row))
    value = row[VARY_COLUMN] if VARY_COLUMN in robust.keys else np.nan
    return WorstRow(
        controller=controller,
        shown=robust.shown[controller],
        episode=int(row["episode"]),
        seed=int(drawn["seed"]) if drawn is not None else int(robust.config["seed"]),
        vary="" if pd.isna(value) else _text(_whole(value)),
        iae=format_value(row["IAE"], ".4g"),
        why=str(row["failure"]).strip() or str(row["notes"]).strip(),
        drawn=_drawn_text(robust, drawn),
        command=str(robust.worst[controller]["command"]),
    )


def _key(robust: Robust, row: pd.Series) -> tuple[float, ...]:
    return tuple(float(row[column]) for column in robust.keys)


def _drawn(robust: Robust, key: tuple[float, ...]) -> pd.Series | None:
    rows = robust.episodes
    for column, value in zip(robust.keys, key, strict=True):
        if column in rows:
            rows = rows[rows[column] == value]
    return rows.iloc[0] if len(rows) else None


def _drawn_text(robust: Robust, drawn: pd.Series | None) -> str:
    if drawn is None:
        return "not in episodes.csv"
    columns = drawn_columns(robust.episodes)
    return ", ".join(f"{c} = {float(drawn[c]):.6g}" for c in columns) or "nothing drawn"


def _summary_table(summary: pd.DataFrame) -> SummaryTable:
    headers = tuple(str(c) for c in summary.columns)
    numeric = tuple(c not in SUMMARY_TEXT for c in headers)
    rows = []
    for record in summary.to_dict("records"):
        rows.append(
            tuple(
                _cell(record[c], ".4g") if is_number else Cell(str(record[c]), "")
                for c, is_number in zip(headers, numeric, strict=True)
            )
        )
    return SummaryTable(headers, numeric, tuple(rows))


def _cell(value: Any, fmt: str, scale: float = 1.0) -> Cell:
    """``value`` printed (times ``scale``: a rate as a percentage) and sorted by its stored value."""
    value = float(value)
    if fmt == "d":
        return Cell(str(int(value)), sort_key(value))
    return Cell(format_value(value * scale, fmt), sort_key(value))


def _interval(low: float, high: float) -> str:
    """A rate's interval in percent, ``[low, high]``."""
    if np.isnan(low) or np.isnan(high):
        return MISSING
    return f"[{low * 100:.1f}, {high * 100:.1f}]"


def _whole(value: Any) -> Any:
    """A float that is whole as an int (``1.0`` prints ``1``), else unchanged."""
    if isinstance(value, float | np.floating) and float(value).is_integer():
        return int(value)
    return float(value) if isinstance(value, np.floating) else value
