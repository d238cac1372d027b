"""Render a tune folder (``bench tune``) to figures, ``report.md`` and a self-contained ``report.html``.

Like :func:`reports.render`, this reads only the stored files (:mod:`reports.tune_reading`) and
recomputes nothing they hold: the metrics, margins, violations, the verdict and the importances are
the files'. What the report adds is presentation: the running minimum of the history, the
non-dominated feasible candidates in (Tr, CE_abs), the figures and the sortable trials table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common.atomic import write_atomic
from reports.context import Item, _text
from reports.figures import FigureFile
from reports.reading import Run, default_name
from reports.render import HTML_FILE, MARKDOWN_FILE, _environment
from reports.schema import METRICS, TARGET_KEY, Metric, metrics_of
from reports.table import MISSING, MetricRow, metric_rows, sort_key
from reports.tune_figures import draw_tune_figures, history, pareto_front
from reports.tune_reading import AGENT, PARAMETERS, Tune, is_tune, read_tune

__all__ = ["history", "is_tune", "pareto_front", "render_tune"]

_SHOWN_METRICS = ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE", "sat_frac")
"""The metric columns of the trials table (trials.csv holds them all)."""
_FORMATS = {m.column: m.fmt for m in METRICS}
_SCENARIO_COLUMNS = ("success_fraction", "episodes_judged")
"""The columns of a scenario tune's trials.csv shown in the table (after the metrics)."""
_NOMINAL = "evaluated once on the nominal plant at the tune's test condition."
_SEEDS_MET, _SEEDS_SD = "seeds_met", "CE_abs_sd"
"""The spread columns of a tune of several seeds shown in the table (``seeds_met`` as "k of n")."""


def _evaluation(identity: dict[str, Any]) -> tuple[str, Item]:
    """The sentence on how candidates were evaluated, and the summary's evaluation item."""
    evaluation = identity.get("evaluation", {})
    start = f"{_text(evaluation.get('horizon'))} samples"
    scenario = evaluation.get("scenario")
    seeds = identity.get("seeds")
    if not isinstance(scenario, dict):
        item = Item("evaluation", f"{start} from x0 = {_text(evaluation.get('x0'))}")
        if not isinstance(seeds, list):
            return _NOMINAL, item
        sentence = (
            f"evaluated, on each of its {len(seeds)} training seeds {_text(seeds)}, once on the nominal "
            "plant at the tune's test condition; the spec must hold on at least "
            f"{_text(identity.get('fraction'))} of the seeds. Its metrics are the means over the seeds, "
            "its margins the quantiles of the seeds' margins at that fraction."
        )
        return sentence, item
    seed = identity.get("agent", {}).get("seed")
    runs = "judged episodes" if not isinstance(seeds, list) else f"judged runs of its {len(seeds)} seeds"
    said = (
        f"{_text(evaluation.get('episodes'))} episodes of the scenario {_text(scenario.get('name'))} "
        f"(drawn from seed {_text(seed)} as bench robust draws them, the same for every candidate), "
        f"{start} each; the spec must hold on at least {_text(evaluation.get('fraction'))} of the "
        f"{runs}"
    )
    pooled = "" if not isinstance(seeds, list) else " of every seed's agent, pooled"
    sentence = (
        f"evaluated on {said}. Its metrics are the means over the judged episodes{pooled}, its margins "
        "the quantiles of the episodes' margins at that fraction."
    )
    return sentence, Item("evaluation", said)


def _training(identity: dict[str, Any]) -> Item:
    """The summary's item on a candidate's training: its steps and seed, or seeds."""
    agent, seeds = identity["agent"], identity.get("seeds")
    said = f"seed {_text(agent.get('seed'))}" if not isinstance(seeds, list) else f"seeds {_text(seeds)}"
    return Item("training per candidate", f"{_text(agent.get('total_steps'))} steps, {said}")


def _seeds_verdict(best: dict[str, Any]) -> tuple[Item, ...]:
    """The verdict's items of a tune of several seeds: how many seeds' agents meet the spec alone, and
    each seed's verdict and effort (best.json's ``per_seed``); none for one seed."""
    seeds = best.get("seeds")
    if not isinstance(seeds, list):
        return ()
    shown = []
    for r in best.get("per_seed", []):
        ce = r.get("metrics", {}).get("CE_abs")
        effort = "CE_abs undefined" if ce is None else f"CE_abs = {format(float(ce), _FORMATS['CE_abs'])}"
        shown.append(f"seed {_text(r['seed'])}: {'met' if r['met'] else 'not met'}, {effort}")
    return (
        Item("seeds", f"{_text(best.get('seeds_met'))} of {len(seeds)} agents meet the spec alone"),
        Item("per seed", "; ".join(shown)),
        Item("agents", ", ".join(best.get("labels") or ["not stored"])),
    )


@dataclass(frozen=True)
class Cell:
    """One printed value and its exact sort key (``""`` for text or a missing number)."""

    text: str
    sort_key: str


@dataclass(frozen=True)
class Table:
    """A table as printed: headers, which columns are numeric, rows of cells."""

    headers: tuple[str, ...]
    numeric: tuple[bool, ...]
    rows: tuple[tuple[Cell, ...], ...]


@dataclass(frozen=True)
class TuneReport:
    """Everything the templates print."""

    title: str
    evaluated: str
    """How the candidates were evaluated: the nominal test condition, or a scenario's episodes."""
    summary: tuple[Item, ...]
    space: tuple[Item, ...]
    met: bool | None
    """best.json's verdict (``None``: no candidate completed)."""
    verdict: tuple[Item, ...]
    run_command: str
    front: tuple[int, ...]
    """Trial numbers of the Pareto front, by Tr."""
    front_table: Table
    importances_reason: str
    figures: dict[str, FigureFile]
    """By name (``history``, ``front``, ``importances``, ``best-output``, ``best-input``)."""
    best_metrics: tuple[MetricRow, ...]
    """``best-run/``'s metrics, the classical controllers named as defaults (``pid, default (from K =
    6.58)``)."""
    beside: str
    """What ``best-run/`` sets the agent beside (the heading of its section)."""
    robust: tuple[Item, ...]
    """A scenario tune's ``best-robust/``: per controller its success on the episodes (none otherwise)."""
    metrics: tuple[Metric, ...]
    trials: Table


def _number(value: Any, fmt: str = ".4g") -> Cell:
    value = float(value)
    text = MISSING if math.isnan(value) else format(value, fmt)
    return Cell(text, sort_key(value))


def _trials_table(tune: Tune, numbers: tuple[int, ...] | None = None) -> Table:
    rows = tune.trials.sort_values("number", kind="stable")
    if numbers is not None:
        rows = rows.set_index("number", drop=False).loc[list(numbers)]
    shown = (*_SHOWN_METRICS, *_SCENARIO_COLUMNS) if _SCENARIO_COLUMNS[0] in rows else _SHOWN_METRICS
    seeds = tune.identity.get("seeds")
    n_seeds = len(seeds) if isinstance(seeds, list) else 1
    spread = (_SEEDS_MET, _SEEDS_SD) if n_seeds > 1 and _SEEDS_MET in rows else ()
    headers = ("trial", "state", *PARAMETERS, *shown, *spread, "violation", "feasible", "label", "notes")
    numeric = tuple(h not in ("state", "feasible", "label", "notes") for h in headers)
    table = []
    for r in rows.to_dict("records"):
        cells = [Cell(str(int(r["number"])), str(int(r["number"]))), Cell(r["state"], "")]
        cells += [_number(r[p], ".4g") for p in PARAMETERS]
        cells += [_number(r[m], _FORMATS.get(m, ".4g")) for m in shown]
        if spread:
            met = float(r[_SEEDS_MET])
            text = MISSING if math.isnan(met) else f"{int(met)} of {n_seeds}"
            cells += [Cell(text, sort_key(met)), _number(r[_SEEDS_SD], _FORMATS.get("CE_abs", ".4g"))]
        cells.append(_number(r["violation"], ".3g"))
        done = r["state"] == "COMPLETE"
        cells.append(Cell(("yes" if r["feasible"] else "no") if done else "", ""))
        cells += [Cell(r["label"], ""), Cell(r["notes"].strip(), "")]
        table.append(tuple(cells))
    return Table(headers, numeric, tuple(table))


def _space(identity: dict[str, Any]) -> tuple[Item, ...]:
    space = identity["space"]
    items = []
    for name, p in space.get("searched", {}).items():
        scale = "log" if p.get("log") else "linear"
        off = f"; below {_text(p['off_below'])} it is 0" if p.get("off_below") is not None else ""
        items.append(Item(name, f"{_text(p['low'])} to {_text(p['high'])} ({scale}){off}"))
    items += [Item(name, f"pinned at {_text(v)}") for name, v in space.get("pinned", {}).items()]
    return tuple(items)


def _scenario_verdict(best: dict[str, Any]) -> tuple[Item, ...]:
    """The verdict's items of a scenario tune (best.json's scenario, success, robust command)."""
    if best.get("scenario") is None:
        return ()
    success = best.get("success")
    share = "none judged" if success is None else f"{float(success):.0%}"
    return (
        Item(
            "scenario",
            f"{_text(best['scenario'])}: {_text(best.get('episodes'))} episodes, seed "
            f"{_text(best.get('episodes_seed'))}, required fraction {_text(best.get('fraction'))}",
        ),
        Item("success", f"{share} of {_text(best.get('episodes_judged'))} judged episodes meet the spec"),
        Item("beside the others on the episodes", _text(best.get("robust_command") or "not stored")),
    )


def _robust_success(tune: Tune) -> tuple[Item, ...]:
    """Per controller of ``best-robust/``, its success on the scenario's episodes (``summary.csv``'s
    success row: the share of the judged episodes and its 95 % interval, by the method the file names)."""
    if tune.best_robust is None:
        return ()
    robust = tune.best_robust
    rows = robust.summary[robust.summary["metric"] == "success"]
    method = robust.interval_method(rates=True)
    K = float(tune.best["weights"]["K"]) if tune.best is not None else math.nan
    items = []
    for r in rows.to_dict("records"):
        controller = str(r["controller"])
        name = robust.shown.get(controller, controller)
        if name == controller and not controller.startswith(AGENT):
            name = default_name(controller, K)  # run with its defaults at the agent's K, as in best-run/
        if not r["n"] or math.isnan(float(r["mean"])):
            items.append(Item(name, "no episode judged"))
            continue
        items.append(
            Item(
                name,
                f"{float(r['mean']):.0%} of {int(r['n'])} judged episodes meet the spec "
                f"({method} 95 % interval {float(r['mean_low']):.0%} to {float(r['mean_high']):.0%})",
            )
        )
    return tuple(items)


def _beside(run: Run | None) -> str:
    """The heading of the best-run section: the agent beside the classical defaults at its K."""
    if run is None:
        return "Best agent beside the classical defaults"
    return f"Best agent beside the classical defaults (from K = {float(run.config[TARGET_KEY]['K']):g})"


def build_tune_report(tune: Tune, figures: tuple[FigureFile, ...], title: str | None) -> TuneReport:
    """Gather the printable content of ``tune``."""
    identity, best = tune.identity, tune.best
    completed = tune.completed()
    evaluated, evaluation = _evaluation(identity)
    summary = (
        Item("plant", tune.plant),
        Item("specification", tune.spec),
        Item("objective", f"minimise {identity.get('objective', 'CE_abs')} among the feasible candidates"),
        Item("candidates", f"{len(completed)} completed of {len(tune.trials)} trials"),
        Item("feasible", str(int(completed["feasible"].sum()))),
        _training(identity),
        evaluation,
        Item("storage", _text(tune.record.get("storage") or "study.db in this folder")),
    )
    verdict: tuple[Item, ...] = ()
    command = ""
    if best is not None:
        metrics = best["metrics"]
        verdict = (
            Item("verdict", _text(best.get("verdict", "met" if best["met"] else "not met"))),
            Item("trial", _text(best["trial"])),
            Item("weights", ", ".join(f"{k} = {_text(v)}" for k, v in best["weights"].items())),
            Item(
                "metrics",
                ", ".join(
                    f"{k} = {format(float(v), _FORMATS.get(k, '.4g'))}"
                    for k, v in metrics.items()
                    if isinstance(v, int | float) and not isinstance(v, bool)
                ),
            ),
            Item("agent", _text(best.get("label") or "not stored")),
            *_scenario_verdict(best),
            *_seeds_verdict(best),
        )
        command = str(best.get("run_command") or "")
    front = pareto_front(tune)
    shown = tune.best_run_shown()
    return TuneReport(
        title=title if title is not None else f"Tune report: {tune.plant}, {tune.spec}",
        evaluated=evaluated,
        summary=summary,
        space=_space(identity),
        met=None if best is None else bool(best["met"]),
        verdict=verdict,
        run_command=command,
        front=front,
        front_table=_trials_table(tune, front),
        importances_reason=tune.importances_reason,
        figures={f.name: f for f in figures},
        best_metrics=metric_rows(shown.metrics) if shown is not None else (),
        beside=_beside(shown),
        robust=_robust_success(tune),
        metrics=metrics_of(shown.metrics) if shown is not None else METRICS,
        trials=_trials_table(tune),
    )


def render_tune(folder: str | Path, title: str | None = None) -> list[Path]:
    """Write the figures and the Markdown and HTML reports of one tune folder, inside it.

    Parameters
    ----------
    folder : str or Path
        A folder written by ``bench tune`` (``tune.json``, ``trials.csv``, ``best.json``, and where the
        study holds its budget ``importances.csv`` or ``importances.txt`` and ``best-run/``).
    title : str, optional
        Report title; by default ``"Tune report: <plant>, <spec>"``.

    Returns
    -------
    list of Path
        ``figures/history.png``, ``figures/front.png``, ``figures/importances.png`` (where stored),
        ``figures/best-output.png`` and ``figures/best-input.png`` (where ``best-run/`` is), then
        ``report.md`` and ``report.html``.

    Raises
    ------
    ReportError
        If the folder's files are missing or damaged (:func:`reports.tune_reading.read_tune`); nothing
        is written then.
    """
    tune = read_tune(folder)
    figures = draw_tune_figures(tune)
    report = build_tune_report(tune, figures, title)
    environment = _environment()
    markdown = environment.get_template("tune.md.j2").render(report=report)
    html = environment.get_template("tune.html.j2").render(report=report)
    written = [write_atomic(tune.path / figure.relpath, figure.png) for figure in figures]
    written.append(write_atomic(tune.path / MARKDOWN_FILE, markdown.encode("utf-8")))
    written.append(write_atomic(tune.path / HTML_FILE, html.encode("utf-8")))
    return written
