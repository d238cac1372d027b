"""The figures of a robust report: metric distributions, episode envelopes and the robustness grid.

Each figure is built in two steps: the data it shows is gathered from the stored tables into a small
record (:class:`Samples`, :class:`Envelope`, :class:`GridPanel`), then drawn by a function that takes
only that record. Nothing is recomputed that a file holds: the percentile bands of the envelopes and
the quartiles of the box plots are drawing choices over the stored per-episode values, and the grid
curves are ``summary.csv``'s statistics as stored. As in :mod:`reports.figures`, figures are drawn
without ``pyplot``.
"""

from __future__ import annotations

import re
import textwrap
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from reports.figures import FigureFile, _frame, _png, _view
from reports.robust_reading import Robust
from reports.schema import METRICS, SUCCESS, VARY_COLUMN, Metric

PLOTTED_METRICS: tuple[str, ...] = ("Tr", "Ts", "O", "SSE", "IAE", "CE_abs")
"""The metrics drawn as a box plot per controller, in report order."""
BAND = (10.0, 50.0, 90.0)
"""The percentiles of an envelope: its band and its median line."""
GRID_STATISTICS: tuple[tuple[str, str, str], ...] = (
    (SUCCESS, "mean", "success rate"),
    ("IAE", "median", "median IAE [e·s]"),
    ("Ts", "median", "median Ts [s]"),
)
"""The robustness-grid panels: ``summary.csv`` metric, its statistic column, the axis label."""
TICK_WIDTH = 13
"""Characters per line of a box plot's controller label: a longer name (``td3 (trained: combined)``)
is wrapped onto lines of at most this width, so that neighbouring labels do not overlap."""
_INTERVALS = {"mean": ("mean_low", "mean_high"), "median": ("median_low", "median_high")}


@dataclass(frozen=True, eq=False)
class Samples:
    """One metric's per-episode values by controller, as a box plot draws them."""

    metric: Metric
    """The metric (column, unit, format)."""
    controllers: tuple[str, ...]
    """Controller names, in report order."""
    values: tuple[np.ndarray, ...]
    """The finite values of each controller's episodes, shape (n_c,), in ``metrics.csv`` order."""
    undefined: tuple[int, ...]
    """How many episodes of each controller have no value (NaN: diverged, or undefined)."""
    shown: tuple[str, ...] = ()
    """The names shown on the axis (:attr:`~reports.robust_reading.Robust.shown`); ``()``: the
    controller names."""


@dataclass(frozen=True, eq=False)
class Envelope:
    """The episodes of one controller over time: percentiles :data:`BAND` of y, u and r per sample."""

    controller: str
    """Controller name."""
    t: np.ndarray
    """Sample times in s, shape (n,)."""
    y: np.ndarray
    """Output percentiles, shape (3, n): 10th, median, 90th, over the episodes that reached each sample."""
    u: np.ndarray
    """Applied-input percentiles, shape (3, n), as ``y``."""
    r: np.ndarray
    """Reference percentiles, shape (3, n), as ``y``."""
    episodes: int
    """Number of episodes."""
    stopped: int
    """Of them, how many the harness stopped before the horizon (their samples end there)."""
    shown: str = ""
    """The name shown in the title; ``""``: the controller name."""


@dataclass(frozen=True, eq=False)
class GridPanel:
    """One metric of ``summary.csv`` against the varied truth parameter, one curve per controller."""

    metric: str
    """``summary.csv`` metric (``"success"``, ``"IAE"``, ...)."""
    statistic: str
    """The statistic column shown (``"mean"``: the rate of ``success``; ``"median"``)."""
    label: str
    """Axis label."""
    curves: tuple[tuple[str, np.ndarray, np.ndarray], ...]
    """Per controller: its name, the parameter values, shape (m,), and ``(estimate, low, high)``,
    shape (3, m), sorted by parameter value."""


def metric_samples(robust: Robust, column: str) -> Samples:
    """The values of ``column`` over the scenario's episodes (every grid value pooled) by controller."""
    metric = next(m for m in METRICS if m.column == column)
    rows = robust.scenario_metrics()
    values, undefined = [], []
    for name in robust.controllers:
        stored = rows.loc[rows["controller"] == name, column].to_numpy(dtype=float)
        values.append(stored[np.isfinite(stored)])
        undefined.append(int(np.count_nonzero(~np.isfinite(stored))))
    shown = tuple(robust.shown[name] for name in robust.controllers)
    return Samples(metric, robust.controllers, tuple(values), tuple(undefined), shown)


def envelope(robust: Robust, controller: str) -> Envelope:
    """The :class:`Envelope` of ``controller``'s episodes in ``trajectories.csv.gz``."""
    rows = robust.controller_trajectories(controller)
    keys = list(robust.keys)
    wide = {c: rows.pivot(index="k", columns=keys, values=c).sort_index() for c in ("t", "y", "u", "r")}
    stopped = rows.groupby(keys)["status"].agg(lambda s: s.str.startswith("stopped").any())
    times = wide["t"].to_numpy(dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN samples (every episode stopped): NaN
        t = np.nanmax(times, axis=1)
        bands = {c: np.nanpercentile(_finite(wide[c]), BAND, axis=1) for c in ("y", "u", "r")}
    count, shown = wide["y"].shape[1], robust.shown[controller]
    return Envelope(controller, t, bands["y"], bands["u"], bands["r"], count, int(stopped.sum()), shown)


def grid_panels(robust: Robust) -> tuple[GridPanel, ...]:
    """The panels of the robustness grid from ``summary.csv``'s rows per grid value (none without one)."""
    summary = robust.summary
    if robust.vary is None or VARY_COLUMN not in summary:
        return ()
    summary = summary[np.isfinite(summary[VARY_COLUMN].to_numpy(dtype=float))]
    panels = []
    for metric, statistic, label in GRID_STATISTICS:
        curves = []
        for name in robust.controllers:
            rows = summary[(summary["metric"] == metric) & (summary["controller"] == name)]
            rows = rows.sort_values(VARY_COLUMN, kind="stable")
            if len(rows):
                stats = rows[[statistic, *_INTERVALS[statistic]]].to_numpy(dtype=float).T
                curves.append((name, rows[VARY_COLUMN].to_numpy(dtype=float), stats))
        if curves:
            panels.append(GridPanel(metric, statistic, label, tuple(curves)))
    return tuple(panels)


def draw_robust_figures(robust: Robust) -> tuple[FigureFile, ...]:
    """Every figure of the robust report, in report order: one box plot per metric of
    :data:`PLOTTED_METRICS`, one envelope per controller, and the robustness grid if there is one."""
    output = robust.config["plant"]["output_names"][0]
    inputs = robust.config["plant"]["input_names"][0]
    pooled = " (every grid value pooled)" if robust.vary is not None else ""
    figures = []
    for column in PLOTTED_METRICS:
        samples = metric_samples(robust, column)
        caption = f"{samples.metric.header} per episode by controller{pooled}. {_undefined_text(samples)}"
        figures.append(FigureFile(f"metric-{column}", caption, draw_metric(samples)))
    for i, name in enumerate(robust.controllers):
        env = envelope(robust, name)
        stopped = f" {env.stopped} of them stopped early (their samples end there)." if env.stopped else ""
        caption = (
            f"{env.shown or name}: median (line) and 10–90 % band of the output {output} (top) and the "
            f"applied input {inputs} (bottom) over the {env.episodes} episodes{pooled}; the reference r "
            f"dashed, with its band where it varies.{stopped}"
        )
        figures.append(FigureFile(f"envelope-{i + 1}-{_slug(name)}", caption, draw_envelope(env, i)))
    panels = grid_panels(robust)
    if panels:
        assert robust.vary is not None  # grid_panels is empty without one
        parameter = str(robust.vary["parameter"])
        caption = (
            f"Robustness grid: {', '.join(p.label for p in panels)} against the truth's {parameter} "
            "(the controllers keep their nominal design), one line per controller, from summary.csv; the "
            f"bands are the 95 % intervals ({robust.interval_method(rates=True)} for the success rate, "
            f"{robust.interval_method(rates=False)} for the medians)."
        )
        figures.append(
            FigureFile("grid", caption, draw_grid(panels, parameter, robust.controllers, robust.shown))
        )
    return tuple(figures)


def draw_metric(samples: Samples) -> bytes:
    """A box plot with every value as a dot, one column per controller; NaN counts in the labels."""
    fig = _figure((max(6.4, 0.8 + 0.9 * len(samples.controllers)), 3.0))
    ax = fig.add_subplot()
    ax.set_title(samples.metric.column)
    ax.set_ylabel(samples.metric.header)
    ax.grid(True, axis="y", alpha=0.3)
    view = _view(np.concatenate([*samples.values, np.empty(0)]))
    positions = np.arange(1, len(samples.controllers) + 1)
    drawn = [view.draw(v) for v in samples.values]
    ax.boxplot(drawn, positions=positions, widths=0.55, showfliers=False, medianprops={"color": "black"})
    for i, values in enumerate(drawn):
        # Evenly spread offsets, not random jitter: the figure is the same on every render.
        offsets = np.linspace(-0.18, 0.18, len(values)) if len(values) > 1 else np.zeros(len(values))
        ax.plot(positions[i] + offsets, values, "o", color=f"C{i % 10}", markersize=3, alpha=0.6)
    labels = [
        f"{textwrap.fill(name, TICK_WIDTH)}\n({n} undefined)" if n else textwrap.fill(name, TICK_WIDTH)
        for name, n in zip(samples.shown or samples.controllers, samples.undefined, strict=True)
    ]
    ax.set_xticks(positions, labels, fontsize="small" if max(map(len, labels)) > TICK_WIDTH else None)
    ax.set_xlim(0.4, len(positions) + 0.6)
    ax.set_ylim(view.low / view.unit, view.high / view.unit)
    ax.set_ylabel(view.label(ax.get_ylabel()))
    return _png(fig)


def draw_envelope(env: Envelope, index: int) -> bytes:
    """The output (top) and input (bottom) envelopes of one controller, in its colour ``C<index>``."""
    fig = _figure((8.0, 4.6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    color = f"C{index % 10}"
    tview = _view(env.t)
    t = tview.draw(env.t)
    yview = _view(np.concatenate([env.y.ravel(), env.r.ravel()]))
    if not np.allclose(env.r[0], env.r[2], equal_nan=True):
        top.fill_between(t, yview.draw(env.r[0]), yview.draw(env.r[2]), color="0.5", alpha=0.15, linewidth=0)
    top.plot(t, yview.draw(env.r[1]), color="black", linestyle="--", linewidth=1.0, label="reference r")
    _band(top, t, yview.draw(env.y), color, "output y")
    uview = _view(env.u.ravel())
    _band(bottom, t, uview.draw(env.u), color, "applied input u")
    top.set_title(f"{env.shown or env.controller}: {env.episodes} episodes")
    top.set_ylabel("output y")
    bottom.set_ylabel("input u")
    bottom.set_xlabel("time t [s]")
    _frame(top, tview, yview)
    _frame(bottom, tview, uview)
    top.legend(loc="best", fontsize="small")
    return _png(fig)


def draw_grid(
    panels: tuple[GridPanel, ...],
    parameter: str,
    controllers: tuple[str, ...],
    shown: dict[str, str] | None = None,
) -> bytes:
    """One panel per :class:`GridPanel`, the statistic against ``parameter`` with its interval as a
    band; the legend names each controller as ``shown`` does (default: its name)."""
    fig = _figure((4.0 * len(panels), 3.4))
    axes = np.atleast_1d(fig.subplots(1, len(panels)))
    for ax, panel in zip(axes, panels, strict=True):
        ax.set_title(panel.label)
        ax.set_xlabel(f"truth {parameter}")
        ax.grid(True, alpha=0.3)
        for name, x, (estimate, low, high) in panel.curves:
            color = f"C{controllers.index(name) % 10}"
            ax.fill_between(x, low, high, color=color, alpha=0.15, linewidth=0)
            ax.plot(x, estimate, color=color, marker="o", markersize=3)
        if panel.metric == SUCCESS:
            ax.set_ylim(-0.05, 1.05)
    names = [(shown or {}).get(name, name) for name in controllers]
    handles = [axes[0].plot([], [], color=f"C{i % 10}", label=name)[0] for i, name in enumerate(names)]
    fig.legend(handles=handles, loc="outside right upper", fontsize="small")
    return _png(fig)


def _band(ax: Axes, t: np.ndarray, bands: np.ndarray, color: str, label: str) -> None:
    ax.fill_between(t, bands[0], bands[2], color=color, alpha=0.25, linewidth=0, label=f"{label}: 10–90 %")
    ax.plot(t, bands[1], color=color, linewidth=1.5, label=f"{label}: median")
    ax.grid(True, alpha=0.3)


def _finite(wide: pd.DataFrame) -> np.ndarray:
    """A wide table (samples x episodes) as floats, infinities as NaN (drawn as gaps)."""
    values = wide.to_numpy(dtype=float)
    return np.where(np.isfinite(values), values, np.nan)


def _undefined_text(samples: Samples) -> str:
    names = samples.shown or samples.controllers
    counts = [f"{n} of {name}" for name, n in zip(names, samples.undefined, strict=True) if n]
    if not counts:
        return "Every episode has a value."
    return "Without a value (diverged, or undefined), counted, not drawn: " + ", ".join(counts) + "."


def _slug(name: str) -> str:
    """``name`` as a file-name part: letters, digits, ``-``, ``_`` and ``.`` kept, others ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)[:40] or "controller"


def _figure(size: tuple[float, float]) -> Figure:
    fig = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig
