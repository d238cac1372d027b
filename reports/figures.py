"""The report's three figures (error, output, input) drawn from the stored trajectories.

Figures are drawn on :class:`matplotlib.figure.Figure` objects with their own Agg canvas, without
``pyplot``: no backend is selected for the process, no figure is registered globally and no
``rcParams`` are changed, so callers that use matplotlib themselves are not affected.

Only single-input single-output trajectories are drawn (the schema's ``y``, ``e``, ``u`` and
``u_cmd`` columns are scalars); :func:`reports.read_run` has already rejected anything else.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from reports.reading import Run
from reports.schema import LOAD_COLUMN

_SIZE_IN = (8.0, 3.4)
_DPI = 100
_BOUND_COLOR = "0.35"
_BOUND_DASH = (0, (4, 3))
_MARGIN = 0.05
"""Space left beside the data on each side of an axis, as a fraction of its range (matplotlib's own)."""
_HUGE = 1e100
"""Beyond this magnitude an axis is drawn in units of a power of ten (named in its label): matplotlib's
limits and ticks overflow for values near the float maximum (1.8e308)."""
_FLAT = 1e-12
"""Values that differ by less than this fraction of their magnitude are drawn as a flat line."""
_BOUND_RANGE = 1e3
"""The input bounds are drawn, and frame the input figure, only when their range is at most this many
times the extent of the drawn inputs: bounds of +-1e308 around inputs of order 1 would flatten every
curve to a line (and their range overflows)."""
_FLOAT_MAX = float(np.finfo(float).max)


@dataclass(frozen=True)
class FigureFile:
    """One rendered figure."""

    name: str
    """File stem; the figure is stored as ``figures/<name>.png``."""
    caption: str
    """One-sentence caption for the report."""
    png: bytes
    """The PNG image."""

    @property
    def relpath(self) -> str:
        """Path of the image relative to the run directory (POSIX separators)."""
        return f"figures/{self.name}.png"


def draw_figures(run: Run) -> tuple[FigureFile, ...]:
    """The error, output and input figures of ``run``, in that order, and the training curves of its
    learned controllers if the run stored any."""
    output = run.config["plant"]["output_names"][0]
    inputs = run.config["plant"]["input_names"][0]
    training: tuple[FigureFile, ...] = ()
    if run.training is not None and len(run.training):
        caption = "Return per training episode of the learned controllers (the paper's Figs. 2, 4 and 6)."
        training = (FigureFile("training", caption, _training(run, run.training)),)
    return (
        FigureFile("error", f"Tracking error e = r − y of {output} per controller.", _error(run, output)),
        FigureFile(
            "output", f"Output {output} per controller and the reference r (dashed).", _output(run, output)
        ),
        FigureFile("input", *_input(run, inputs)),
        *training,
    )


def _training(run: Run, curves: pd.DataFrame) -> bytes:
    fig, ax = _axes("Training", "episode return")
    ax.set_xlabel("episode")
    xview, yview = _view(_values(curves, "episode")), _view(_values(curves, "return"))
    for name, rows in curves.groupby("controller", sort=False):
        i = run.controllers.index(str(name)) if name in run.controllers else len(run.controllers)
        episodes, returns = xview.draw(_values(rows, "episode")), yview.draw(_values(rows, "return"))
        ax.plot(episodes, returns, color=f"C{i % 10}", label=str(name))
    _frame(ax, xview, yview)
    fig.legend(loc="outside right upper")
    return _png(fig)


def _error(run: Run, output: str) -> bytes:
    fig, ax = _axes("Tracking error", f"error e = r − {output}")
    tview, eview = _view(_column(run, "t")), _view(_column(run, "e"), extra=(0.0,))
    ax.axhline(0.0, color="0.6", linewidth=0.8)
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        t, e = tview.draw(_values(rows, "t")), eview.draw(_values(rows, "e"))
        ax.plot(t, e, color=f"C{i % 10}", linewidth=1.5, label=name)
    _frame(ax, tview, eview)
    fig.legend(loc="outside right upper")
    return _png(fig)


def _output(run: Run, output: str) -> bytes:
    fig, ax = _axes("Output", f"output {output}")
    tview, yview = _view(_column(run, "t")), _view(np.concatenate([_column(run, "y"), _column(run, "r")]))
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        t, y = tview.draw(_values(rows, "t")), yview.draw(_values(rows, "y"))
        ax.plot(t, y, color=f"C{i % 10}", linewidth=1.5, label=name)
    longest = max(run.controllers, key=lambda name: len(run.trajectory(name)))  # one may have stopped
    rows = run.trajectory(longest)
    t, r = tview.draw(_values(rows, "t")), yview.draw(_values(rows, "r"))
    ax.plot(t, r, color="black", linestyle="--", label="reference r")
    _frame(ax, tview, yview)
    fig.legend(loc="outside right upper")
    return _png(fig)


def _input(run: Run, inputs: str) -> tuple[str, bytes]:
    """The caption and image of the input figure."""
    low, high = run.config["plant"]["u_low"][0], run.config["plant"]["u_high"][0]
    load = _load_rows(run)
    loads = _values(load, LOAD_COLUMN) if len(load) else np.empty(0)
    drawn = np.concatenate([_column(run, "u"), _column(run, "u_cmd"), loads])
    bounds = _bounds_drawn(low, high, drawn)
    tview = _view(_column(run, "t"))
    uview = _input_view(low, high, drawn) if bounds else _view(drawn)
    fig, ax = _axes("Input", f"input {inputs}")
    handles: list[Line2D] = []
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        t, color = tview.draw(_values(rows, "t")), f"C{i % 10}"
        handles += ax.plot(t, uview.draw(_values(rows, "u")), color=color, linewidth=1.6, label=name)
        ax.plot(t, uview.draw(_values(rows, "u_cmd")), color=color, linestyle="--", linewidth=0.8)
    handles += [
        Line2D([], [], color="black", linewidth=1.6, label="applied u"),
        Line2D([], [], color="black", linestyle="--", linewidth=0.8, label="commanded u_cmd"),
    ]
    caption = f"Applied input {inputs} (solid) and commanded input (dashed)"
    if len(load):
        t, d = tview.draw(_values(load, "t")), uview.draw(loads)
        handles += ax.plot(t, d, color="black", linestyle=":", linewidth=1.2, label="load d")
        caption += ", the load disturbance d (dotted) added to the applied input"
    if bounds:
        for bound in (low, high):
            ax.axhline(bound / uview.unit, color=_BOUND_COLOR, linestyle=_BOUND_DASH, linewidth=1.0)
        handles.append(
            Line2D([], [], color=_BOUND_COLOR, linestyle=_BOUND_DASH, linewidth=1.0, label="input bounds")
        )
        caption += (
            " and the input bounds. Commands more than one bound range beyond the bounds are cut off at "
            "the frame."
        )
    else:
        caption += (
            f". The input bounds [{low:.3g}, {high:.3g}] lie far outside these values and are not drawn."
        )
    _frame(ax, tview, uview)
    fig.legend(handles=handles, loc="outside right upper")
    return caption, _png(fig)


def _load_rows(run: Run) -> pd.DataFrame:
    """The rows of the load disturbance ``d`` to draw (one controller's: every controller gets the same
    draws), or none where the run has no ``d`` column or no load acted."""
    if LOAD_COLUMN not in run.trajectories:
        return run.trajectories.iloc[:0]
    longest = max(run.controllers, key=lambda name: len(run.trajectory(name)))
    rows = run.trajectory(longest)
    acted = np.nan_to_num(_values(rows, LOAD_COLUMN)) != 0
    return rows if acted.any() else rows.iloc[:0]


def _bounds_drawn(low: float, high: float, drawn: np.ndarray) -> bool:
    """Whether the input bounds fit in one figure with the drawn inputs (see ``_BOUND_RANGE``)."""
    span = high - low  # Python floats: an overflow gives inf, without a warning
    finite = drawn[np.isfinite(drawn)]
    if not math.isfinite(span):
        return False
    if not finite.size:
        return True
    lo, hi = float(finite.min()), float(finite.max())
    extent = max(hi / 2 - lo / 2, abs(lo) / 2, abs(hi) / 2) * 2  # halved first: no overflow
    return extent == 0 or span <= _BOUND_RANGE * extent


def _input_view(low: float, high: float, commands: np.ndarray) -> _View:
    """Vertical limits: the bounds with a margin, widened to the commands up to one range beyond."""
    span = high - low
    finite = commands[np.isfinite(commands)]
    lowest = min(low - 0.1 * span, float(finite.min(initial=low)))
    highest = max(high + 0.1 * span, float(finite.max(initial=high)))
    return _scaled(max(lowest, low - span, -_FLOAT_MAX), min(highest, high + span, _FLOAT_MAX))


@dataclass(frozen=True)
class _View:
    """The limits of one axis and the power of ten its values are drawn in."""

    low: float
    """Lower limit, in data units."""
    high: float
    """Upper limit, in data units."""
    unit: float = 1.0
    """Values are drawn divided by this (1, or a power of ten beyond ``_HUGE``)."""

    def draw(self, values: np.ndarray) -> np.ndarray:
        """``values`` in drawing units, clipped to one frame beyond the frame (where nothing is seen)
        so that matplotlib never transforms a number near the float maximum; NaN stays NaN."""
        low, high = self.low / self.unit, self.high / self.unit
        return np.clip(values / self.unit, low - (high - low), high + (high - low))

    def label(self, text: str) -> str:
        """An axis label naming the unit the values are drawn in."""
        return text if self.unit == 1.0 else f"{text} (× {self.unit:.0e})"


def _view(values: np.ndarray, extra: tuple[float, ...] = ()) -> _View:
    """Limits around the finite ``values`` (and ``extra``) with a margin, safe for any finite data.

    No finite value gives ``[-1, 1]``; a flat signal a band of 5 % of its magnitude (or of 1) around it.
    Every difference is formed from halves, so that ``hi - lo`` cannot overflow.
    """
    finite = np.concatenate([values[np.isfinite(values)], np.asarray(extra, dtype=float)])
    if not finite.size:
        return _View(-1.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    mid, half = lo / 2 + hi / 2, hi / 2 - lo / 2
    if half <= _FLAT * abs(mid):
        half = 0.05 * abs(mid) or 0.05
    pad = (1 + 2 * _MARGIN) * half
    return _scaled(max(mid - pad, -_FLOAT_MAX), min(mid + pad, _FLOAT_MAX))


def _scaled(low: float, high: float) -> _View:
    """The view ``[low, high]``, drawn in a power of ten when it reaches beyond ``_HUGE``."""
    largest = max(abs(low), abs(high))
    unit = 10.0 ** math.floor(math.log10(largest)) if largest > _HUGE else 1.0
    return _View(low, high, unit)


def _frame(ax: Axes, x: _View, y: _View) -> None:
    """Set the limits and unit labels of both axes."""
    ax.set_xlim(x.low / x.unit, x.high / x.unit)
    ax.set_ylim(y.low / y.unit, y.high / y.unit)
    ax.set_xlabel(x.label(ax.get_xlabel()))
    ax.set_ylabel(y.label(ax.get_ylabel()))


def _column(run: Run, column: str) -> np.ndarray:
    """One trajectory column of every controller, as floats with infinities as NaN."""
    return _values(run.trajectories, column)


def _axes(title: str, ylabel: str) -> tuple[Figure, Axes]:
    fig = Figure(figsize=_SIZE_IN, dpi=_DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    return fig, ax


def _values(rows: pd.DataFrame, column: str) -> np.ndarray:
    """A numeric column as floats, infinities as NaN (drawn as gaps rather than breaking the limits)."""
    values = rows[column].to_numpy(dtype=float)
    return np.where(np.isfinite(values), values, np.nan)


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    # "tight" with a small pad keeps the outside legend's frame inside the image.
    fig.savefig(buffer, format="png", metadata={"Software": None}, bbox_inches="tight", pad_inches=0.08)
    return buffer.getvalue()
