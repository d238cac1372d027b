"""The figures of a comparison report: the tuned winners' responses overlaid (output and input, the
defaults dashed), and per controller its trials' feasible region and Pareto front.

What a figure shows is gathered first (:func:`fronts`, :func:`response_span`) from the stored tables:
choices over stored values (the non-dominated feasible trials, the trials that can be drawn), no
metric recomputed. Drawn without ``pyplot``, as in :mod:`reports.figures`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.axis import Axis
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter

from reports.compare_reading import COMPLETE, Comparison
from reports.figures import FigureFile, _bounds_drawn, _frame, _input_view, _png, _values, _view
from reports.reading import Run, default_name
from reports.tune_figures import bounds, non_dominated
from reports.tune_figures import response_span as run_span

_WIDTH_IN, _PANEL_IN, _DPI = 8.0, 2.9, 100
_FEASIBLE, _INFEASIBLE, _FRONT, _WINNER, _BOUND = "C2", "C3", "C0", "black", "0.35"
_BOUND_DASH = (0, (4, 3))
_DEFAULT_DASH = (0, (5, 2))


@dataclass(frozen=True)
class Front:
    """One controller's trials as its panel draws them."""

    controller: str
    drawn: pd.DataFrame
    """The completed, not refused trials with a finite Tr and CE_abs: ``number``, ``Tr``, ``CE_abs``,
    ``feasible``."""
    front: tuple[int, ...]
    """The trial numbers of the Pareto front of the feasible drawn trials, by Tr."""
    winner: int
    """The tuned winner's trial number (``comparison.json``)."""
    completed: int
    feasible: int
    refused: int
    """Completed trials whose point the family refused (no design): left out."""
    undrawn: int
    """Other completed trials without a finite Tr or CE_abs (never rose, say): left out."""


def fronts(comparison: Comparison) -> tuple[Front, ...]:
    """Per compared controller, in order, its trials as its front panel draws them."""
    found = []
    for name in comparison.controllers:
        trials = comparison.trials[name]
        done = trials[trials["state"] == COMPLETE]
        refused = done["refused"].str.strip() != ""
        kept = done.loc[~refused, ["number", "Tr", "CE_abs", "feasible"]]
        finite = np.isfinite(kept["Tr"].to_numpy(dtype=float)) & np.isfinite(
            kept["CE_abs"].to_numpy(dtype=float)
        )
        drawn = kept[finite]
        found.append(
            Front(
                name,
                drawn,
                non_dominated(drawn[drawn["feasible"]]),
                int(comparison.records(name)["best"]["trial"]),
                len(done),
                int(done["feasible"].sum()),
                int(refused.sum()),
                int((~finite).sum()),
            )
        )
    return tuple(found)


def response_span(comparison: Comparison) -> float:
    """The time the response figures show: the longest of the runs' spans
    (:func:`reports.tune_figures.response_span`: three times the longest stored settling time)."""
    runs = [r for r in (comparison.best_run, comparison.default_run) if r is not None]
    return max(run_span(run) for run in runs)


def draw_comparison_figures(comparison: Comparison) -> tuple[FigureFile, ...]:
    """The responses' output and input (where ``best-run/`` is) and the fronts figure."""
    figures = []
    if comparison.best_run is not None:
        span = response_span(comparison)
        defaults = comparison.default_run is not None
        K = comparison.default_k
        dashed = (
            f"; the classical families' untuned defaults, made for K = {K:g}, dashed (default-run/)"
            if defaults
            else ""
        )
        common = (
            f"the tuned winners (solid, best-run/){dashed}; over the first {span:g} s (three times the "
            "longest stored settling time Ts; the whole runs: best-run/report.html"
            + (", default-run/report.html)" if defaults else ")")
        )
        if isinstance(comparison.record["evaluation"].get("scenario"), dict):
            common += (
                "; one run each at the nominal test condition, whereas the tune judged them on the "
                "scenario's episodes"
            )
        output = comparison.best_run.config["plant"]["output_names"][0]
        inputs = comparison.best_run.config["plant"]["input_names"][0]
        figures.append(
            FigureFile(
                "response-output",
                f"Output {output} of {common}, and the reference r (dotted).",
                _response(comparison, span, "y"),
            )
        )
        caption, png = _input_caption(comparison, span, inputs, common)
        figures.append(FigureFile("response-input", caption, png))
    figures.append(
        FigureFile(
            "fronts",
            "Feasible region and Pareto front per controller: rise time Tr against control effort CE_abs "
            "of every completed trial of its tune (feasible: green dots, infeasible: red crosses; log "
            "axes where the values span more than a decade); the step line is the Pareto front of the "
            "feasible trials (the least effort for each rise time), the star the tuned winner, the dashed "
            "line the spec's bound on Tr. Refused points (no design) and trials without a Tr or CE_abs "
            "are not drawn; each panel's title counts them.",
            _fronts(comparison),
        )
    )
    return tuple(figures)


def names(comparison: Comparison) -> dict[str, tuple[str, str]]:
    """Per controller the legend names of its tuned winner and of its default (the default's K: the
    comparison's, TD3's its own preset's)."""
    shown = {}
    for name in comparison.controllers:
        records = comparison.records(name)
        trial = records["best"]["trial"]
        tuned = f"{name}, tuned (trial {trial})"
        default = records.get("default")
        K = comparison.default_k
        if name == "td3" and isinstance(default, dict) and default.get("K") is not None:
            K = float(default["K"])
        shown[name] = (tuned, default_name(name, K))
    return shown


def _axes(title: str, ylabel: str) -> tuple[Figure, Axes]:
    fig = Figure(figsize=(_WIDTH_IN, 3.6), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _shown(run: Run, span: float) -> list[tuple[str, pd.DataFrame]]:
    return [(name, (rows := run.trajectory(name))[rows["t"] <= span]) for name in run.controllers]


def _lines(comparison: Comparison, span: float) -> list[tuple[str, str, pd.DataFrame, bool]]:
    """(controller, legend name, rows up to ``span``, dashed) of every line: the tuned winners, then
    the defaults."""
    legend = names(comparison)
    lines = []
    for run, dashed in ((comparison.best_run, False), (comparison.default_run, True)):
        if run is None:
            continue
        for name, rows in _shown(run, span):
            lines.append((name, legend[name][1 if dashed else 0], rows, dashed))
    return lines


def _color(comparison: Comparison, controller: str) -> str:
    return f"C{comparison.controllers.index(controller) % 10}"


def _response(comparison: Comparison, span: float, column: str) -> bytes:
    run = comparison.best_run
    assert run is not None
    output = run.config["plant"]["output_names"][0]
    fig, ax = _axes("Tuned winners (solid) and defaults (dashed): output", f"output {output}")
    lines = _lines(comparison, span)
    everything = np.concatenate([_values(rows, c) for _, _, rows, _ in lines for c in (column, "r")])
    tview, yview = _view(np.array([0.0, span])), _view(everything)
    for name, label, rows, dashed in lines:
        style = {"linestyle": _DEFAULT_DASH, "linewidth": 1.2} if dashed else {"linewidth": 1.8}
        ax.plot(
            tview.draw(_values(rows, "t")),
            yview.draw(_values(rows, column)),
            color=_color(comparison, name),
            label=label,
            **style,
        )
    longest = max((rows for _, _, rows, _ in lines), key=len)
    ax.plot(
        tview.draw(_values(longest, "t")),
        yview.draw(_values(longest, "r")),
        color="black",
        linestyle=":",
        label="reference r",
    )
    _frame(ax, tview, yview)
    fig.legend(loc="outside right upper", fontsize="small")
    return _png(fig)


def _input_caption(comparison: Comparison, span: float, inputs: str, common: str) -> tuple[str, bytes]:
    run = comparison.best_run
    assert run is not None
    low, high = run.config["plant"]["u_low"][0], run.config["plant"]["u_high"][0]
    lines = _lines(comparison, span)
    drawn = np.concatenate([_values(rows, "u") for _, _, rows, _ in lines])
    shown = _bounds_drawn(low, high, drawn)
    tview = _view(np.array([0.0, span]))
    uview = _input_view(low, high, drawn) if shown else _view(drawn)
    fig, ax = _axes("Tuned winners (solid) and defaults (dashed): applied input", f"input {inputs}")
    handles: list[Line2D] = []
    for name, label, rows, dashed in lines:
        style = {"linestyle": _DEFAULT_DASH, "linewidth": 1.2} if dashed else {"linewidth": 1.8}
        handles += ax.plot(
            tview.draw(_values(rows, "t")),
            uview.draw(_values(rows, "u")),
            color=_color(comparison, name),
            label=label,
            **style,
        )
    caption = f"Applied (saturated) input {inputs} of {common}"
    if shown:
        for bound in (low, high):
            ax.axhline(bound / uview.unit, color=_BOUND, linestyle=(0, (1, 2)), linewidth=1.2)
        handles.append(
            Line2D([], [], color=_BOUND, linestyle=(0, (1, 2)), linewidth=1.2, label="input limits")
        )
        caption += f", and the input limits {low:g} and {high:g} (grey dotted)."
    else:
        caption += (
            f". The input limits [{low:.3g}, {high:.3g}] lie far outside these values and are not drawn."
        )
    _frame(ax, tview, uview)
    fig.legend(handles=handles, loc="outside right upper", fontsize="small")
    return caption, _png(fig)


def _fronts(comparison: Comparison) -> bytes:
    panels = fronts(comparison)
    columns = 1 if len(panels) == 1 else 2
    rows = math.ceil(len(panels) / columns)
    fig = Figure(figsize=(_WIDTH_IN, _PANEL_IN * rows + 0.6), dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    bound = bounds(str(comparison.data["spec"])).get("Tr")
    for i, panel in enumerate(panels):
        _panel(fig.add_subplot(rows, columns, i + 1), panel, bound)
    handles = [
        Line2D([], [], color=_FEASIBLE, marker="o", linestyle="none", label="feasible"),
        Line2D([], [], color=_INFEASIBLE, marker="x", linestyle="none", label="infeasible"),
        Line2D([], [], color=_FRONT, linewidth=1.4, label="Pareto front (feasible)"),
        Line2D([], [], color=_WINNER, marker="*", markersize=11, linestyle="none", label="tuned winner"),
    ]
    if bound is not None:
        handles.append(
            Line2D([], [], color=_BOUND, linestyle=_BOUND_DASH, label=f"spec Tr {bound[0]} {bound[1]:g}")
        )
    fig.legend(handles=handles, loc="outside upper center", ncols=len(handles), fontsize="small")
    return _png(fig)


def _panel(ax: Axes, panel: Front, bound: tuple[str, float] | None) -> None:
    ax.grid(True, alpha=0.3)
    data = panel.drawn
    for feasible, color, marker in ((False, _INFEASIBLE, "x"), (True, _FEASIBLE, "o")):
        part = data[data["feasible"] == feasible]
        ax.scatter(part["Tr"], part["CE_abs"], color=color, marker=marker, s=20, zorder=2)
    if panel.front:
        points = data.set_index("number").loc[list(panel.front), ["Tr", "CE_abs"]]
        ax.step(points["Tr"], points["CE_abs"], where="post", color=_FRONT, linewidth=1.4, zorder=3)
    winner = data[data["number"] == panel.winner]
    ax.scatter(
        winner["Tr"], winner["CE_abs"], marker="*", s=160, facecolor="none", edgecolor=_WINNER, zorder=4
    )
    if bound is not None:
        ax.axvline(bound[1], color=_BOUND, linestyle=_BOUND_DASH, linewidth=1.0)
    for values, scale, axis in (
        (data["Tr"], ax.set_xscale, ax.xaxis),
        (data["CE_abs"], ax.set_yscale, ax.yaxis),
    ):
        finite = values.to_numpy(dtype=float)
        if finite.size and finite.min() > 0 and finite.max() > 10 * finite.min():
            scale("log")  # trials far from the spec would squash the feasible corner
            _plain_log(axis, float(finite.min()), float(finite.max()))
    left_out = [
        f"{n} {what}" for n, what in ((panel.refused, "refused"), (panel.undrawn, "without Tr/CE")) if n
    ]
    title = f"{panel.controller}: {panel.completed} trials, {panel.feasible} feasible"
    if left_out:
        title += f"\n({', '.join(left_out)}: not drawn)"
    if winner.empty:
        title += "\n(winner not drawn: no finite Tr or CE_abs)"
    ax.set_title(title, fontsize="medium")
    ax.set_xlabel("rise time Tr [s]")
    ax.set_ylabel("effort CE_abs")
    if data.empty:
        ax.text(0.5, 0.5, "no trial to draw", transform=ax.transAxes, ha="center", va="center")


def _plain_log(axis: Axis, low: float, high: float) -> None:
    """Label a log axis in plain numbers (0.2, 6; not 2 x 10^-1), as the tables print them: the decades,
    and within at most two decades also the 2s and 5s between them."""
    few = math.log10(high / low) <= 2

    def minor(value: float, _: object) -> str:
        mantissa = round(value / 10 ** math.floor(math.log10(value)), 6)
        return f"{value:g}" if few and mantissa in (2.0, 5.0) else ""

    axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
    axis.set_minor_formatter(FuncFormatter(minor))
