"""The report's three figures (error, output, input) drawn from the stored trajectories.

Figures are drawn on :class:`matplotlib.figure.Figure` objects with their own Agg canvas, without
``pyplot``: no backend is selected for the process, no figure is registered globally and no
``rcParams`` are changed, so callers that use matplotlib themselves are not affected.

Only single-input single-output trajectories are drawn (the schema's ``y``, ``e``, ``u`` and
``u_cmd`` columns are scalars); :func:`reports.read_run` has already rejected anything else.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from reports.reading import Run

_SIZE_IN = (8.0, 3.4)
_DPI = 100
_BOUND_COLOR = "0.35"
_BOUND_DASH = (0, (4, 3))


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
        FigureFile(
            "input",
            f"Applied input {inputs} (solid), commanded input (dashed) and the input bounds. Commands "
            "more than one bound range beyond the bounds are cut off at the frame.",
            _input(run, inputs),
        ),
        *training,
    )


def _training(run: Run, curves: pd.DataFrame) -> bytes:
    fig, ax = _axes("Training", "episode return")
    ax.set_xlabel("episode")
    for name, rows in curves.groupby("controller", sort=False):
        i = run.controllers.index(str(name)) if name in run.controllers else len(run.controllers)
        ax.plot(_values(rows, "episode"), _values(rows, "return"), color=f"C{i % 10}", label=str(name))
    fig.legend(loc="outside right upper")
    return _png(fig)


def _error(run: Run, output: str) -> bytes:
    fig, ax = _axes("Tracking error", f"error e = r − {output}")
    ax.axhline(0.0, color="0.6", linewidth=0.8)
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        ax.plot(_values(rows, "t"), _values(rows, "e"), color=f"C{i % 10}", linewidth=1.5, label=name)
    fig.legend(loc="outside right upper")
    return _png(fig)


def _output(run: Run, output: str) -> bytes:
    fig, ax = _axes("Output", f"output {output}")
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        ax.plot(_values(rows, "t"), _values(rows, "y"), color=f"C{i % 10}", linewidth=1.5, label=name)
    first = run.trajectory(run.controllers[0])
    ax.plot(_values(first, "t"), _values(first, "r"), color="black", linestyle="--", label="reference r")
    fig.legend(loc="outside right upper")
    return _png(fig)


def _input(run: Run, inputs: str) -> bytes:
    fig, ax = _axes("Input", f"input {inputs}")
    low, high = run.config["plant"]["u_low"][0], run.config["plant"]["u_high"][0]
    handles: list[Line2D] = []
    commands = []
    for i, name in enumerate(run.controllers):
        rows = run.trajectory(name)
        t, color = _values(rows, "t"), f"C{i % 10}"
        handles += ax.plot(t, _values(rows, "u"), color=color, linewidth=1.6, label=name)
        ax.plot(t, _values(rows, "u_cmd"), color=color, linestyle="--", linewidth=0.8)
        commands.append(_values(rows, "u_cmd"))
    for bound in (low, high):
        ax.axhline(bound, color=_BOUND_COLOR, linestyle=_BOUND_DASH, linewidth=1.0)
    ax.set_ylim(*_input_view(low, high, np.concatenate(commands)))
    handles += [
        Line2D([], [], color="black", linewidth=1.6, label="applied u"),
        Line2D([], [], color="black", linestyle="--", linewidth=0.8, label="commanded u_cmd"),
        Line2D([], [], color=_BOUND_COLOR, linestyle=_BOUND_DASH, linewidth=1.0, label="input bounds"),
    ]
    fig.legend(handles=handles, loc="outside right upper")
    return _png(fig)


def _input_view(low: float, high: float, commands: np.ndarray) -> tuple[float, float]:
    """Vertical limits: the bounds with a margin, widened to the commands up to one range beyond."""
    span = high - low
    finite = commands[np.isfinite(commands)]
    lowest = min(low - 0.1 * span, float(finite.min(initial=low)))
    highest = max(high + 0.1 * span, float(finite.max(initial=high)))
    return max(lowest, low - span), min(highest, high + span)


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
