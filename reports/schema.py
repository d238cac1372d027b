"""The stored result files of one run: what the reports package reads, and nothing else.

A run directory holds three files, written by the benchmark runner and read here without
recomputing anything.

``config.json``
    The resolved settings of the run::

        {"plant": {"name": str, "state_names": [str], "input_names": [str], "output_names": [str],
                   "u_low": [float], "u_high": [float], "x0": [float], "y_ref": [float],
                   "params": {str: float}, "dt": float, "update": str},
         "spec": {"K": float},
         "steps": int,
         "controllers": {name: {setting: value}},
         "designs": {name: {quantity: value}},   (optional: the resolved design, e.g. gains)
         "provenance": {"created": iso-time str, "git_revision": str, "python": str,
                        "platform": str, "threads": int, "seed": int,
                        "packages": {name: version}, "command": str}}

    ``dt`` is in s, ``K`` in 1/s; ``u_low``/``u_high`` have one entry per input, ``x0`` one per
    state and ``y_ref`` one per output.

``metrics.csv``
    One row per controller, columns :data:`METRIC_TABLE_COLUMNS`; the metric columns and their
    units are :data:`METRICS`. A metric that could not be computed is an empty cell (NaN), and the
    ``notes`` column says why (it may be empty otherwise).

``trajectories.csv``
    Long format, one row per controller and step, columns :data:`TRAJECTORY_COLUMNS` plus one
    column ``x_<state name>`` per state (see :func:`state_columns`). ``u`` is the applied
    (saturated) input, ``u_cmd`` the commanded one; ``e = y_ref - y`` is the tracking error
    (wrapped for angles); ``status`` is ``"ok"`` or the text of a failure; ``step_ms`` is the
    controller's compute time of that step. An episode the harness stopped (a diverging loop, a
    non-finite command) ends with its stop sample: the state as reached, ``u`` and ``u_cmd`` empty,
    ``status`` ``"stopped: <reason>"``. No cell holds an infinity.

``training_curves.csv`` (optional)
    For learned controllers: the return of every training episode, columns
    :data:`TRAINING_COLUMNS` (``steps`` counts environment steps at the end of the episode).

Notes
-----
The trajectory columns hold one output and one input per row, so the schema describes
single-input single-output runs; :func:`reports.read_run` rejects a ``config.json`` that lists more
than one input or output rather than plot half of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
TRAJECTORIES_FILE = "trajectories.csv"
TRAINING_FILE = "training_curves.csv"
TRAINING_COLUMNS: tuple[str, ...] = ("controller", "episode", "steps", "return")
"""Every column of the optional ``training_curves.csv``."""


@dataclass(frozen=True)
class Metric:
    """One metric column of ``metrics.csv``: how it is labelled, what it means, how it prints."""

    column: str
    """Column name in ``metrics.csv``."""
    unit: str
    """Unit shown in the table header; empty for a plain count."""
    definition: str
    """One-line definition for the report's glossary."""
    fmt: str
    """Format specification of a value, e.g. ``".3f"``."""

    @property
    def header(self) -> str:
        """Column header with its unit, e.g. ``"Tr [s]"``."""
        return f"{self.column} [{self.unit}]" if self.unit else self.column


METRICS: tuple[Metric, ...] = (
    Metric("Tr", "s", "rise time: first reaches 90 % of the final value (the paper's)", ".3f"),
    Metric("Tr_10_90", "s", "rise time from 10 % to 90 % of the final value", ".3f"),
    Metric("Ts", "s", "settling time: then within 2 % of the step around the final value", ".3f"),
    Metric("O", "%", "overshoot beyond the final value, in % of the step size", ".2f"),
    Metric("SSE", "%", "steady-state error, in % of the step size", ".2f"),
    Metric("CE_abs", "u·s", "control effort ∫|u| dt of the applied input", ".4g"),
    Metric("CE_sq", "u²·s", "control energy ∫u² dt of the applied input", ".4g"),
    Metric("IAE", "e·s", "integral of the absolute tracking error ∫|e| dt", ".4g"),
    Metric("sat_frac", "0–1", "fraction of steps on which the command was clipped to a bound", ".3f"),
    Metric("step_ms_median", "ms", "median controller compute time per step", ".3g"),
    Metric("step_ms_p99", "ms", "99th percentile of the controller compute time per step", ".3g"),
    Metric("failed_steps", "", 'number of steps whose controller status was not "ok"', ".0f"),
)
"""The metric columns of ``metrics.csv``, in table order."""

METRIC_TABLE_COLUMNS: tuple[str, ...] = ("plant", "controller", *(m.column for m in METRICS), "notes")
"""Every column ``metrics.csv`` must have."""

TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "controller",
    "k",
    "t",
    "y",
    "r",
    "e",
    "u_cmd",
    "u",
    "status",
    "step_ms",
)
"""Every column ``trajectories.csv`` must have besides the ``x_<state>`` ones (``k``: step index)."""

TRAJECTORY_TEXT: tuple[str, ...] = ("controller", "status")
"""The text columns of ``trajectories.csv``; every other column is numeric."""

NUMBER = (int, float)
CONFIG_TYPES: Mapping[str, tuple[type, ...]] = MappingProxyType(
    {
        "plant": (dict,),
        "plant.name": (str,),
        "plant.state_names": (list,),
        "plant.input_names": (list,),
        "plant.output_names": (list,),
        "plant.u_low": (list,),
        "plant.u_high": (list,),
        "plant.x0": (list,),
        "plant.y_ref": (list,),
        "plant.params": (dict,),
        "plant.dt": NUMBER,
        "plant.update": (str,),
        "spec": (dict,),
        "spec.K": NUMBER,
        "steps": (int,),
        "controllers": (dict,),
        "provenance": (dict,),
        "provenance.created": (str,),
        "provenance.git_revision": (str,),
        "provenance.python": (str,),
        "provenance.platform": (str,),
        "provenance.threads": (int,),
        "provenance.seed": (int,),
        "provenance.packages": (dict,),
        "provenance.command": (str,),
    }
)
"""Every key ``config.json`` must have, as a dotted path, with the JSON types it may take."""


def state_columns(state_names: list[str]) -> tuple[str, ...]:
    """Names of the state columns of ``trajectories.csv``: ``x_<state name>`` per state."""
    return tuple(f"x_{name}" for name in state_names)
