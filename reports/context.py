"""What both templates show, gathered once from a :class:`~reports.reading.Run` as printable text."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from reports.figures import FigureFile
from reports.reading import Run
from reports.schema import TARGET_KEY, Metric, metrics_of
from reports.table import MetricRow, metric_rows


@dataclass(frozen=True)
class Item:
    """One labelled line of the summary, settings or provenance section."""

    label: str
    """What the value is."""
    value: str
    """The value as printed."""


@dataclass(frozen=True)
class Report:
    """Everything the Markdown and HTML templates print; nothing in it is computed from the data."""

    title: str
    """Report title."""
    summary: tuple[Item, ...]
    """The run's plant and test condition."""
    metrics: tuple[Metric, ...]
    """Metric columns, for the table header and the glossary."""
    rows: tuple[MetricRow, ...]
    """One formatted row per controller."""
    figures: tuple[FigureFile, ...]
    """The figures, in report order."""
    settings: tuple[Item, ...]
    """One line of settings per controller."""
    designs: tuple[Item, ...]
    """One line of resolved design per controller that recorded one (gains, poles, solver)."""
    provenance: tuple[Item, ...]
    """Where and how the results were made (without the command and the package versions)."""
    command: str
    """The command line that made the results."""
    packages: tuple[Item, ...]
    """Package versions, by package name."""


def build_report(run: Run, figures: tuple[FigureFile, ...], title: str | None) -> Report:
    """Gather the printable content of ``run``; ``title`` ``None`` gives a title naming the plant."""
    config = run.config
    provenance = config["provenance"]
    fields = ("created", "git_revision", "python", "platform", "threads", "seed")
    return Report(
        title=title if title is not None else f"Benchmark report: {config['plant']['name']}",
        summary=_summary(config) + _episode(run),
        metrics=metrics_of(run.metrics),
        rows=metric_rows(run.metrics),
        figures=figures,
        settings=tuple(Item(name, _settings(config["controllers"][name])) for name in run.controllers),
        designs=tuple(
            Item(name, _settings(config["designs"][name]))
            for name in run.controllers
            if name in config.get("designs", {})
        ),
        provenance=tuple(Item(key, _text(provenance[key])) for key in fields),
        command=provenance["command"],
        packages=tuple(
            Item(name, _text(provenance["packages"][name])) for name in sorted(provenance["packages"])
        ),
    )


def _summary(config: dict[str, Any]) -> tuple[Item, ...]:
    plant = config["plant"]
    dt, steps = float(plant["dt"]), int(config["steps"])  # the duration is only printed, rounded
    bounds = zip(plant["u_low"], plant["input_names"], plant["u_high"], strict=True)
    return (
        Item("plant", plant["name"]),
        Item("update rule", plant["update"]),
        Item("specification K", f"{_text(config[TARGET_KEY]['K'])} 1/s"),
        Item("steps", f"{steps} ({format(steps * dt, '.6g')} s)"),
        Item("sample time dt", f"{_text(plant['dt'])} s"),
        Item("initial state x0", _assignments(plant["state_names"], plant["x0"])),
        Item("reference y_ref", _assignments(plant["output_names"], plant["y_ref"])),
        Item("input bounds", ", ".join(f"{_text(lo)} ≤ {name} ≤ {_text(hi)}" for lo, name, hi in bounds)),
        Item("parameters", _assignments(list(plant["params"]), list(plant["params"].values())) or "none"),
    )


def _episode(run: Run) -> tuple[Item, ...]:
    """The scenario and episode a run replayed, where its files record them (newer runs): the
    ``scenario`` and ``episode`` columns of ``metrics.csv`` and ``config.json``'s ``episode_drawn``
    (the simulated plant's parameters, initial state, reference and load of that episode)."""
    items = []
    for column, label in (("scenario", "scenario"), ("episode", "episode")):
        if column in run.metrics:
            values = dict.fromkeys(_text(_plain(v)) for v in run.metrics[column])
            items.append(Item(label, ", ".join(values)))
    drawn = run.config.get("episode_drawn")
    if isinstance(drawn, dict):
        labels = {"seed": "episode seed", "params": "simulated plant (truth)", "x0": "episode x0"}
        labels |= {"reference": "episode reference", "load": "episode load"}
        for key, label in labels.items():
            if key in drawn:
                value = drawn[key]
                items.append(Item(label, _settings(value) if isinstance(value, dict) else _text(value)))
    return tuple(items)


def _plain(value: Any) -> Any:
    """A table cell as a JSON-like value: a whole float as an int (an episode index), NaN as None."""
    if isinstance(value, float):
        if value != value:
            return None
        return int(value) if value.is_integer() else value
    return value


def _assignments(names: Sequence[str], values: Sequence[Any]) -> str:
    return ", ".join(f"{name} = {_text(value)}" for name, value in zip(names, values, strict=True))


def _settings(settings: Any) -> str:
    if not isinstance(settings, dict) or not settings:
        return _text(settings) if settings else "defaults"
    return "; ".join(f"{key} = {_text(value)}" for key, value in settings.items())


def _text(value: Any) -> str:
    """A JSON value as the command line writes it (``none``, ``true``, comma-separated lists).

    Numbers print exactly (the shortest text that reads back as the stored float), so a setting in
    the report can be pasted back into ``--set``.
    """
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list) and any(isinstance(v, list) for v in value):
        return json.dumps(value)  # a matrix: keep its rows apart
    if isinstance(value, list):
        return ",".join(_text(v) for v in value)
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, ensure_ascii=False)
    return str(value)
