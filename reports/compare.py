"""Render a comparison folder (``bench tune --controllers``) to figures, ``report.md`` and a
self-contained ``report.html``.

Like the other reports, this reads only the stored files (:mod:`reports.compare_reading`) and
recomputes nothing they hold: the verdicts, held-out checks, metrics and costs are ``verdicts.csv``'s
and ``comparison.json``'s. What the report adds is presentation: one verdict table with each tuned
winner beside its untuned default, the winners' responses overlaid, and per controller the feasible
region and the Pareto front of its trials.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.atomic import write_atomic
from reports.compare_figures import Front, draw_comparison_figures, fronts, names
from reports.compare_reading import AGENT, Comparison, is_comparison, read_comparison
from reports.context import Item, _text
from reports.figures import FigureFile
from reports.render import HTML_FILE, MARKDOWN_FILE, _environment
from reports.schema import METRICS
from reports.table import MISSING, sort_key

__all__ = ["is_comparison", "render_comparison"]

_FORMATS = {m.column: m.fmt for m in METRICS}
_HEADERS = {m.column: m.header for m in METRICS}
_SHOWN_METRICS = ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE", "sat_frac")
"""The metric columns of the verdict table (those of ``verdicts.csv``)."""
HEADERS = (
    "design",
    "parameters",
    "met on the tuning data",
    "met on held-out data (k of n)",
    *(_HEADERS[m] + (" (effort)" if m == "CE_abs" else "") for m in _SHOWN_METRICS),
    "trials",
    "feasible",
    "tuning wall [s]",
    "tuning CPU [s]",
)
"""The verdict table's columns."""
_NUMERIC = tuple(i >= 4 for i in range(len(HEADERS)))


@dataclass(frozen=True)
class Cell:
    """One printed value and its exact stored value (``""`` for text or a missing number)."""

    text: str
    value: str


@dataclass(frozen=True)
class Row:
    """One design of the verdict table: a tuned winner or an untuned default."""

    controller: str
    kind: str
    """``"tuned"`` or ``"default"``."""
    cells: tuple[Cell, ...]


@dataclass(frozen=True)
class CompareReport:
    """Everything the templates print."""

    title: str
    lead: str
    """What was compared, in one paragraph."""
    summary: tuple[Item, ...]
    headers: tuple[str, ...]
    numeric: tuple[bool, ...]
    rows: tuple[Row, ...]
    metrics_note: str
    """What the table's metrics are (one nominal run, or the means over a scenario's episodes)."""
    heldout: tuple[Item, ...]
    """Per controller what its held-out check did."""
    fronts: tuple[Item, ...]
    """Per controller its Pareto front's trials."""
    figures: dict[str, FigureFile]
    provenance: tuple[Item, ...]
    command: str
    packages: tuple[Item, ...]


def _number(value: Any, fmt: str = ".4g") -> Cell:
    if value is None:
        return Cell(MISSING, "")
    value = float(value)
    return Cell(MISSING if math.isnan(value) else format(value, fmt), sort_key(value))


def _count(value: Any) -> Cell:
    if value is None or math.isnan(float(value)):
        return Cell(MISSING, "")
    return Cell(str(int(value)), sort_key(float(value)))


def _flag(value: bool | None, missing: str) -> Cell:
    return Cell(missing if value is None else ("yes" if value else "no"), "")


def _heldout(verdict: Mapping[str, Any]) -> Cell:
    """``verdicts.csv``'s held-out text, after its verdict where there is one."""
    met = verdict["heldout_met"]
    text = str(verdict["heldout"])
    return Cell(text if met is None else f"{'met' if met else 'not met'}: {text}", "")


def _tuned_row(comparison: Comparison, name: str, shown: str) -> Row:
    verdict = comparison.verdict(name)
    best = comparison.records(name)["best"]
    label = shown
    if best.get("is_default") or (
        name == AGENT and (comparison.records(name).get("default") or {}).get("number") == best["trial"]
    ):
        label += ": its default"
    cells = [
        Cell(label, ""),
        Cell(str(verdict["parameters"]), ""),
        _flag(verdict["met_tuning"], MISSING),
        _heldout(verdict),
        *(_number(verdict[m], _FORMATS[m]) for m in _SHOWN_METRICS),
        _count(verdict["trials"]),
        _count(verdict["feasible"]),
        _number(verdict["tune_wall_s"], ".3g"),
        _number(verdict["tune_cpu_s"], ".3g"),
    ]
    return Row(name, "tuned", tuple(cells))


def _default_row(comparison: Comparison, name: str, shown: str) -> Row:
    """The untuned default: its verdict and effort from ``verdicts.csv``, its other metrics and its
    point from its trial's row in ``comparison.json`` (its cost is part of the tune's)."""
    verdict = comparison.verdict(name)
    default = comparison.records(name).get("default")
    if not isinstance(default, dict):
        blank = [Cell(MISSING, "")] * (len(HEADERS) - 4)
        return Row(
            name,
            "default",
            (Cell(shown, ""), Cell("outside the search space", ""), *[Cell(MISSING, "")] * 2, *blank),
        )
    best = comparison.records(name)["best"]
    searched = best["weights"] if name == AGENT else best["point"]
    keys = [c for c in comparison.trials[name].columns if c in searched]  # in trials.csv's order
    parameters = ", ".join(f"{k}={_value(default.get(k))}" for k in keys)
    metrics = [
        _number(verdict["default_CE_abs"] if m == "CE_abs" else default.get(m), _FORMATS[m])
        for m in _SHOWN_METRICS
    ]
    cells = [
        Cell(shown, ""),
        Cell(f"trial {_text(default.get('number'))}: {parameters}", ""),
        _flag(verdict["default_met"], MISSING),
        Cell("not checked", ""),
        *metrics,
        *[Cell(MISSING, "")] * 4,
    ]
    return Row(name, "default", tuple(cells))


def _value(value: Any) -> str:
    """A stored number short but exact to 12 digits (as ``bench run --set`` words write it)."""
    return f"{value:.12g}" if isinstance(value, float) else _text(value)


def _judge(comparison: Comparison) -> tuple[str, Item]:
    """The sentence and the summary item on how every candidate was judged."""
    evaluation = comparison.record["evaluation"]
    plant = comparison.record["plant"]
    horizon = int(evaluation["horizon"])
    length = f"{horizon} samples ({horizon * float(plant['dt']):g} s)"
    start = f"from x0 = {_text(evaluation.get('x0'))} to y_ref = {_text(plant.get('y_ref'))}"
    scenario = evaluation.get("scenario")
    if not isinstance(scenario, dict):
        said = f"one run of {length} on the nominal plant {start}"
        return said, Item("judge", said)
    seed = comparison.data["provenance"].get("seed")
    fraction = float(evaluation["fraction"])
    said = (
        f"{_text(evaluation.get('episodes'))} episodes of the scenario {_text(scenario.get('name'))} "
        f"({_text(scenario.get('description'))}), drawn from seed {_text(seed)}, the same for every "
        f"candidate, {length} each {start}; the spec must hold on at least {fraction:.0%} of the judged "
        "episodes"
    )
    return said, Item("judge", said)


def _budget(comparison: Comparison) -> str:
    """The budget and batch, as comparison.json records them, and the trials each study holds."""
    trials = sorted({int(t) for t in comparison.verdicts["trials"]})
    held = (
        f"each study holds {trials[0]} completed trials"
        if len(trials) == 1
        else "the studies hold different numbers of completed trials: "
        + ", ".join(
            f"{n} {int(t)}"
            for n, t in zip(comparison.controllers, comparison.verdicts["trials"], strict=True)
        )
    )
    budget, batch = comparison.data.get("budget"), comparison.data.get("batch")
    if budget is None:
        return f"{held} (budget and batch not recorded in comparison.json)"
    return f"{_text(budget)} trials per controller, asked in batches of {_text(batch)}; {held}"


def _lead(comparison: Comparison, judged: str) -> str:
    data = comparison.data
    budget, batch = data.get("budget"), data.get("batch")
    if budget is not None:
        spent = f"{_text(budget)} trials asked in batches of {_text(batch)}"
    else:
        spent = "trials: " + ", ".join(
            f"{n} {int(t)}"
            for n, t in zip(comparison.controllers, comparison.verdicts["trials"], strict=True)
        )
    return (
        f"Compared: {_listed(comparison.controllers)}, each tuned to the specification {data['spec']} on "
        f"the plant {data['plant']} in its own study with the same budget ({spent}, from the same sampler, "
        f"its default design first) and the same judge: {judged}. Each controller's winner is the design "
        "of least control effort CE_abs among those that meet the spec (the one that violates it least "
        "where none does), checked again on held-out seeds or episodes, and shown beside its untuned "
        f"default: the classical families' defaults are made for K = {comparison.default_k:g} 1/s (the "
        "slowest decay e' + K e = 0 that meets the spec's bounds on Tr and Ts)"
        + (", TD3's is its plant's paper preset." if AGENT in comparison.controllers else ".")
    )


def _listed(names: tuple[str, ...]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def _summary(comparison: Comparison, judge: Item) -> tuple[Item, ...]:
    plant = comparison.record["plant"]
    params = ", ".join(f"{k} = {_text(v)}" for k, v in plant.get("params", {}).items()) or "none"
    limits = zip(plant["u_low"], plant["input_names"], plant["u_high"], strict=True)
    best = next(iter(comparison.data["controllers_records"].values()))["best"]
    return (
        Item("controllers", ", ".join(comparison.controllers)),
        Item(
            "plant", f"{comparison.data['plant']} ({params}; dt = {_text(plant['dt'])} s; {plant['update']})"
        ),
        Item("input limits", ", ".join(f"{_text(lo)} ≤ {n} ≤ {_text(hi)}" for lo, n, hi in limits)),
        Item("specification", str(comparison.data["spec"])),
        Item("objective", _text(best.get("objective", "minimise CE_abs among the feasible"))),
        Item("budget", _budget(comparison)),
        judge,
        Item(
            "defaults made for",
            f"K = {comparison.default_k:g} 1/s"
            + (" (TD3: its paper preset's K)" if AGENT in comparison.controllers else ""),
        ),
        Item("storage", comparison.storage or "study.db in this folder"),
    )


def _heldout_items(comparison: Comparison) -> tuple[Item, ...]:
    items = []
    for name in comparison.controllers:
        check = comparison.records(name)["heldout"]
        kind = check.get("kind")
        if kind == "seeds":
            seeds = ", ".join(_text(s) for s in check.get("seeds", []))
            results = [
                f"{'met' if r.get('met') else 'not met'} (Tr {_number(r['metrics'].get('Tr'), '.3f').text}, "
                f"CE_abs {_number(r['metrics'].get('CE_abs')).text})"
                for r in check.get("per_seed", [])
            ]
            said = (
                f"{check['k']} of {check['n']} seeds meet the spec: the winner's configuration retrained on "
                f"fresh seeds {seeds} (tuned on seed {_text(check.get('tuning_seeds'))}): "
                + "; ".join(results)
            )
        elif kind == "episodes":
            said = (
                f"{check['k']} of {check['n']} judged episodes meet the spec, on episodes drawn from seed "
                f"{_text(check.get('episode_seed'))} (tuned on those of seed "
                f"{_text(check.get('tuning_episode_seed'))}); verdict: "
                + ("met" if check.get("met") else "not met")
            )
        else:
            said = f"none: {_text(check.get('why', 'not recorded'))}"
        if kind == "seeds" and check.get("episode_seed") is not None:
            said += f"; each judged on the episodes of seed {_text(check['episode_seed'])}"
        items.append(Item(name, said))
    return tuple(items)


def _front_items(panels: tuple[Front, ...]) -> tuple[Item, ...]:
    items = []
    for panel in panels:
        if not panel.front:
            items.append(Item(panel.controller, "none (no feasible trial with a rise time and an effort)"))
            continue
        by_number = panel.drawn.set_index("number")
        points = "; ".join(
            f"{n} (Tr {float(by_number.at[n, 'Tr']):.3f}, CE_abs {float(by_number.at[n, 'CE_abs']):.4g})"
            for n in panel.front
        )
        items.append(Item(panel.controller, f"trials {points}"))
    return tuple(items)


def build_comparison_report(
    comparison: Comparison, figures: tuple[FigureFile, ...], title: str | None
) -> CompareReport:
    """Gather the printable content of ``comparison``."""
    judged, judge = _judge(comparison)
    legend = names(comparison)
    rows = []
    for name in comparison.controllers:
        tuned, default = legend[name]
        rows += [_tuned_row(comparison, name, tuned), _default_row(comparison, name, default)]
    provenance = comparison.data["provenance"]
    fields = ("created", "git_revision", "python", "platform", "threads", "seed")
    packages = provenance.get("packages", {})
    return CompareReport(
        title=title
        if title is not None
        else f"Comparison: {comparison.data['plant']}, {comparison.data['spec']}",
        lead=_lead(comparison, judged),
        summary=_summary(comparison, judge),
        headers=HEADERS,
        numeric=_NUMERIC,
        rows=tuple(rows),
        metrics_note=(
            "The metrics are the means over the scenario's judged episodes of the tuning data."
            if isinstance(comparison.record["evaluation"].get("scenario"), dict)
            else "The metrics are those of the one run on the nominal plant."
        ),
        heldout=_heldout_items(comparison),
        fronts=_front_items(fronts(comparison)),
        figures={f.name: f for f in figures},
        provenance=tuple(Item(k, _text(provenance.get(k))) for k in fields),
        command=str(provenance.get("command", "")),
        packages=tuple(Item(k, _text(packages[k])) for k in sorted(packages)),
    )


def render_comparison(folder: str | Path, title: str | None = None) -> list[Path]:
    """Write the figures and the Markdown and HTML reports of one comparison folder, inside it.

    Parameters
    ----------
    folder : str or Path
        A folder written by ``bench tune --controllers`` once every study holds its budget
        (``tune.json``, ``verdicts.csv``, ``comparison.json``, ``<controller>/trials.csv``,
        ``best-run/``, ``default-run/``; :mod:`reports.compare_reading`).
    title : str, optional
        Report title; by default ``"Comparison: <plant>, <spec>"``.

    Returns
    -------
    list of Path
        ``figures/response-output.png`` and ``figures/response-input.png`` (where ``best-run/`` is),
        ``figures/fronts.png``, then ``report.md`` and ``report.html``.

    Raises
    ------
    ReportError
        If a file is missing or damaged (:func:`reports.compare_reading.read_comparison`), naming it;
        nothing is written then.
    """
    comparison = read_comparison(folder)
    figures = draw_comparison_figures(comparison)
    report = build_comparison_report(comparison, figures, title)
    environment = _environment()
    markdown = environment.get_template("compare.md.j2").render(report=report)
    html = environment.get_template("compare.html.j2").render(report=report)
    written = [write_atomic(comparison.path / figure.relpath, figure.png) for figure in figures]
    written.append(write_atomic(comparison.path / MARKDOWN_FILE, markdown.encode("utf-8")))
    written.append(write_atomic(comparison.path / HTML_FILE, html.encode("utf-8")))
    return written
