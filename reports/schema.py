"""The stored result files the reports package reads, and nothing else: run and robust folders.

Two kinds of folder are rendered, each from its files alone, without recomputing anything: a run
folder (``bench run``; :func:`reports.render`) and a robust folder (``bench robust``;
:func:`reports.render_robust`, recognised by ``config.json`` ``"kind": "robust"``). A reproduction
folder has its own reader (:mod:`reports.reproduction`).

Run folder
----------
``config.json``
    The resolved settings of the run::

        {"plant": {"name": str, "state_names": [str], "input_names": [str], "output_names": [str],
                   "u_low": [float], "u_high": [float], "x0": [float], "y_ref": [float],
                   "params": {str: float}, "dt": float, "update": str},
         "target": {"K": float},       (the decay target; "spec" in files written before)
         "steps": int,
         "controllers": {name: {setting: value}},
         "designs": {name: {quantity: value}},   (optional: the resolved design, e.g. gains)
         "scenario": {"name": str, ...},          (optional: the scenario of the episode replayed)
         "provenance": {"created": iso-time str, "git_revision": str, "python": str,
                        "platform": str, "threads": int, "seed": int,
                        "packages": {name: version}, "command": str}}

    ``dt`` is in s, ``K`` in 1/s; ``u_low``/``u_high`` have one entry per input, ``x0`` one per
    state and ``y_ref`` one per output.

``metrics.csv``
    One row per controller, columns :data:`METRIC_TABLE_COLUMNS`, and optionally
    :data:`RUN_METRIC_OPTIONAL` (``scenario``: the scenario's name, ``episode``: the index of the
    episode replayed; folders written before scenarios existed lack them). The metric columns and
    their units are :data:`METRICS`. A metric that could not be computed is an empty cell (NaN), and
    the ``notes`` column says why (it may be empty otherwise).

``trajectories.csv``
    Long format, one row per controller and step, columns :data:`TRAJECTORY_COLUMNS` plus one
    column ``x_<state name>`` per state (see :func:`state_columns`), and optionally one column
    ``xm_<state name>`` per state (:func:`measured_columns`: the state as the controller was given
    it, with measurement noise) and ``d`` (the load disturbance added to the applied input; empty at
    a stop sample). ``u`` is the applied (saturated) input, ``u_cmd`` the commanded one; ``e = y_ref
    - y`` is the tracking error (wrapped for angles), of the true output; ``status`` is ``"ok"`` or
    the text of a failure; ``step_ms`` is the controller's compute time of that step. An episode the
    harness stopped (a diverging loop, a non-finite command) ends with its stop sample: the state as
    reached, ``u`` and ``u_cmd`` empty, ``status`` ``"stopped: <reason>"``. No cell holds an
    infinity.

``training_curves.csv`` (optional)
    For learned controllers: the return of every training episode, columns
    :data:`TRAINING_COLUMNS` (``steps`` counts environment steps at the end of the episode).

Robust folder
-------------
``config.json``
    The keys of :data:`ROBUST_CONFIG_TYPES`: ``"kind": "robust"``, ``plant`` (the nominal plant, as
    in a run folder), ``scenario`` (the scenario resolved for the plant: ``name``, ``description``
    and its parts ``truth``, ``initial``, ``reference``, ``noise``, ``load``, ``process``,
    ``min_step``), ``spec`` (``{"text": "SSE<=2", ...}``, the success specification), ``steps``,
    ``episodes`` (per controller), ``seed``, ``vary`` (``null``, or ``{"parameter": str, "values":
    [float]}`` for a robustness grid), ``controllers``, ``provenance`` (as in a run folder; its
    ``command`` is the ``bench robust`` command line, whose ``--set`` overrides the replay commands
    repeat). Optional: ``designs``, ``preset``, ``target`` (the decay target ``{"K": float}``;
    ``spec_K`` or ``spec.K`` in folders written before), ``spec.requires`` (what success requires
    besides the constraints), ``scenario_arg`` (the scenario as given on the command line: a name or
    a ``.toml`` path), ``episodes_drawn``, and
    ``worst_episodes``: ``{controller: {"episode": int, "vary_value": float | null, "command": str,
    ...}}``, ``bench robust``'s choice of each controller's worst episode and the ``bench run``
    command that replays it (the report shows these; a folder without them says so);
    :data:`SUMMARY_PROVENANCE` (as ``provenance``) where ``summary.csv`` was computed again from
    ``metrics.csv`` after the run (``python -m bench.workflows.resummarise``).

``episodes.csv``
    One row per episode (and grid value): :data:`EPISODE_COLUMNS`, optionally ``vary_value``, then
    ``p_<parameter>`` per truth parameter, ``x0_<state>`` and ``r`` (or ``r_<output>``), as drawn;
    with a step, impulse, ramp or sequence load its time (s) and size per input (input units),
    ``load_time`` and ``load_<input>`` (a sequence: ``load<j>_time``, ``load<j>_<input>``, j from 1).

``metrics.csv``
    One row per controller, scenario and episode (and grid value): :data:`ROBUST_METRIC_COLUMNS`,
    optionally ``vary_value``. ``success`` is 1, 0 or empty (the episode was not judged: its step
    was below the scenario's ``min_step``); ``failure`` says why an episode failed. Rows with
    ``scenario`` ``"nominal"`` are the same episodes re-run on the nominal truth without
    disturbances (the reference of the degradation); the report shows the scenario's own rows.

``trajectories.csv.gz``
    Long format as a run's trajectories, the scenario's rows only, with the key columns
    ``controller``, ``scenario``, ``episode`` (optionally ``vary_value``): :data:`ROBUST_TRAJECTORY_COLUMNS`
    and ``x_<state>``; optionally ``xm_<state>`` and ``d``. Numbers are written to seven significant
    digits (the metrics were computed at full precision; ``bench run --episode`` replays one exactly).

``summary.csv``
    One row per controller (and grid value) and metric, :data:`SUMMARY_COLUMNS`, optionally
    ``vary_value``: the statistics over the episodes, with 95 % intervals, and optionally
    :data:`INTERVAL_COLUMN`, the method of the row's intervals (a key of :data:`INTERVAL_METHODS`:
    ``bootstrap-percentile`` for the metrics, ``wilson`` for the success rate; a file without the
    column has percentile-bootstrap intervals throughout, :data:`UNNAMED_INTERVAL`). The rows with
    ``metric`` ``"success"`` hold the success rate as ``mean`` (interval ``mean_low``,
    ``mean_high``) over the ``n`` judged episodes. The reader checks the file against
    ``config.json``: every controller it lists has one row per grid value and metric, the same
    metrics for each, ``success`` among them (a file cut at a line boundary is refused).

Notes
-----
The trajectory columns hold one output and one input per row, so the schema describes
single-input single-output runs; the readers reject a ``config.json`` that lists more than one input
or output rather than plot half of it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
TRAJECTORIES_FILE = "trajectories.csv"
ROBUST_KIND = "robust"
"""``config.json`` ``"kind"`` of a robust folder."""
EPISODES_FILE = "episodes.csv"
ROBUST_TRAJECTORIES_FILE = "trajectories.csv.gz"
SUMMARY_FILE = "summary.csv"
VARY_COLUMN = "vary_value"
"""The optional key column of a robustness grid: the value of the varied truth parameter."""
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
    bounded: bool = True
    """Whether a specification may bound it (``bench.core.spec``): a property of the closed loop, not of
    the machine or of a count of failures."""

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
    Metric("IAE_load", "e·s", "∫|e| dt from the load's onset (no load: —)", ".4g"),
    Metric(
        "dev_peak", "%", "largest distance from the reference after the load's onset, % of the step", ".2f"
    ),
    Metric("T_rec", "s", "recovery: from the load's onset into 2 % of the step around the reference", ".3f"),
    Metric("TV_u", "u/s", "total variation of the applied input per second, Σ|Δu| / T", ".4g"),
    Metric("du_std", "u", "standard deviation of the applied input's sample-to-sample change Δu", ".4g"),
    Metric("sat_frac", "0–1", "fraction of steps on which the command was clipped to a bound", ".3f"),
    Metric("step_ms_median", "ms", "median controller compute time per step", ".3g", bounded=False),
    Metric(
        "step_ms_p99", "ms", "99th percentile of the controller compute time per step", ".3g", bounded=False
    ),
    Metric("failed_steps", "", 'number of steps whose controller status was not "ok"', ".0f", bounded=False),
)
"""The metric catalogue: the metric columns of ``metrics.csv``, in table order, each with its unit,
definition and format; the specification's metrics (:data:`bench.core.spec.METRICS`) and the reports'
tables are read from it."""

COMPLETED = "completed"
"""Outcome of an episode that ran to its end and settled: every step metric is defined."""
NOT_SETTLED = "not-settled"
"""Outcome of an episode that ran to its end without settling (``Ts`` NaN; ``notes`` says where)."""
BELOW_MIN_STEP = "below-min-step"
"""Outcome of an episode whose step was zero or below the scenario's ``min_step``: no step metric."""
DIVERGED = "diverged"
"""Outcome of an episode the harness stopped because a state, output or error left the float range or
the divergence bound."""
NON_FINITE = "non-finite"
"""Outcome of an episode the harness stopped because the controller returned a non-finite command or
the sample time overflowed."""
OUTCOMES: tuple[str, ...] = (COMPLETED, NOT_SETTLED, BELOW_MIN_STEP, DIVERGED, NON_FINITE)
"""The values of ``metrics.csv``'s ``outcome`` column: how the episode ended, one word per case, so
that no reader matches the free text of ``notes``."""
STOPPED: tuple[str, ...] = (DIVERGED, NON_FINITE)
"""The outcomes of an episode the harness ended early: no response metric."""
OUTCOME_COLUMN = "outcome"
"""The text column of ``metrics.csv`` that holds an episode's outcome (tables written before it have
none: :func:`bench.core.spec.outcome_of` reads their ``notes`` instead)."""

ADDED_METRICS: tuple[str, ...] = ("IAE_load", "dev_peak", "T_rec", "TV_u", "du_std")
"""The load and noise metrics (issue 17), written by every run since: optional when a table is read,
so that a folder written before them reads, and renders, as it did (its columns are
:func:`metrics_of` the table)."""

METRIC_TABLE_COLUMNS: tuple[str, ...] = (
    "plant",
    "controller",
    *(m.column for m in METRICS if m.column not in ADDED_METRICS),
    "notes",
)
"""Every column ``metrics.csv`` must have."""

RUN_METRIC_OPTIONAL: tuple[str, ...] = ("scenario", "episode", *ADDED_METRICS)
"""Columns of a run's ``metrics.csv`` that newer runs write (the scenario and the episode replayed, and
:data:`ADDED_METRICS`)."""


LOAD_METRICS: tuple[str, ...] = ("IAE_load", "dev_peak", "T_rec")
"""The metrics of the response to a load: empty in every row of a table without one."""


def metrics_of(table: pd.DataFrame) -> tuple[Metric, ...]:
    """The entries of :data:`METRICS` that ``table`` shows, in table order: those whose column it has,
    less the :data:`LOAD_METRICS` where no row has a value (no episode of it had a load)."""
    return tuple(
        m
        for m in METRICS
        if m.column in table.columns and not (m.column in LOAD_METRICS and table[m.column].isna().all())
    )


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

LOAD_COLUMN = "d"
"""The optional load-disturbance column of the trajectories."""

NUMBER = (int, float)
TARGET_KEY = "target"
"""The key of ``config.json`` that holds the decay target ``{"K": float}`` (``spec`` in a run folder
and ``spec_K`` in a robust folder written before: :func:`reports.reading.read_config` reads them)."""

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
        "target": (dict,),
        "target.K": NUMBER,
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


def measured_columns(state_names: list[str]) -> tuple[str, ...]:
    """Names of the optional measured-state columns of the trajectories: ``xm_<state name>`` per state."""
    return tuple(f"xm_{name}" for name in state_names)


def _robust_config_types() -> dict[str, tuple[type, ...]]:
    run = dict(CONFIG_TYPES)
    del run["target"], run["target.K"]  # optional in a robust folder, whose spec is the success spec
    return {
        "kind": (str,),
        **run,
        "spec": (dict,),
        "spec.text": (str,),
        "scenario": (dict,),
        "scenario.name": (str,),
        "episodes": (int,),
        "seed": (int,),
        "vary": (dict, type(None)),
    }


ROBUST_CONFIG_TYPES: Mapping[str, tuple[type, ...]] = MappingProxyType(_robust_config_types())
"""Every key a robust folder's ``config.json`` must have, as a dotted path, with its JSON types."""

ROBUST_METRIC_TEXT: tuple[str, ...] = ("plant", "controller", "scenario", "notes", "failure")
"""The text columns of a robust folder's ``metrics.csv``; every other column is numeric."""

ROBUST_METRIC_COLUMNS: tuple[str, ...] = (
    "plant",
    "controller",
    "scenario",
    "episode",
    *(m.column for m in METRICS),
    "notes",
    "success",
    "failure",
)
"""Every column a robust folder's ``metrics.csv`` must have."""

ROBUST_TRAJECTORY_TEXT: tuple[str, ...] = ("controller", "scenario", "status")
"""The text columns of ``trajectories.csv.gz``; every other column is numeric."""

ROBUST_TRAJECTORY_COLUMNS: tuple[str, ...] = ("controller", "scenario", "episode", *TRAJECTORY_COLUMNS[1:])
"""Every column ``trajectories.csv.gz`` must have besides the ``x_<state>`` ones."""

EPISODE_COLUMNS: tuple[str, ...] = ("episode", "seed")
"""Every column ``episodes.csv`` must have (the drawn values follow as ``p_*``, ``x0_*``, ``r*``,
``load*``)."""

SUMMARY_PROVENANCE = "summary_provenance"
"""The optional key of a robust folder's ``config.json`` that records when, at which revision and by
which command ``summary.csv`` was computed again from the stored ``metrics.csv``."""
INTERVAL_COLUMN = "interval"
"""The optional text column of ``summary.csv`` that names the method of each row's intervals."""
BOOTSTRAP_INTERVAL = "bootstrap-percentile"
"""The percentile bootstrap over the episodes (``scipy.stats.bootstrap``), as :data:`INTERVAL_COLUMN`
names it: the intervals of the metrics."""
WILSON_INTERVAL = "wilson"
"""The Wilson score interval of a binomial rate (``scipy.stats.binomtest(...).proportion_ci(method=
"wilson")``), as :data:`INTERVAL_COLUMN` names it: the intervals of the success rates."""
INTERVAL_METHODS: Mapping[str, str] = MappingProxyType(
    {BOOTSTRAP_INTERVAL: "percentile bootstrap", WILSON_INTERVAL: "Wilson"}
)
"""The interval methods :data:`INTERVAL_COLUMN` names, and the name a report gives each."""
UNNAMED_INTERVAL = BOOTSTRAP_INTERVAL
"""The method of every interval of a ``summary.csv`` without :data:`INTERVAL_COLUMN` (written before
the column existed, when every interval was a percentile bootstrap)."""

SUMMARY_TEXT: tuple[str, ...] = ("controller", "metric", INTERVAL_COLUMN)
"""The text columns of ``summary.csv`` (:data:`INTERVAL_COLUMN` where it has one)."""

SUMMARY_STATISTICS: tuple[str, ...] = (
    "n",
    "episodes",
    "mean",
    "mean_low",
    "mean_high",
    "median",
    "median_low",
    "median_high",
    "p90",
    "worst",
    "cvar10",
    "nominal_median",
    "degradation",
    INTERVAL_COLUMN,
)
"""The columns of ``summary.csv`` after its grouping columns (``controller``, a grid's ``vary_value``)
and ``metric``, in the order ``bench robust`` writes them (:func:`bench.core.stats.summarise_episodes`)."""

SUMMARY_OPTIONAL: tuple[str, ...] = ("episodes",)
"""Numeric columns of ``summary.csv`` shown where it has them (``episodes``: all the episodes of the row;
``n`` counts those with a value, or the judged ones of ``success``)."""

SUMMARY_COLUMNS: tuple[str, ...] = (
    "controller",
    "metric",
    *(c for c in SUMMARY_STATISTICS if c not in SUMMARY_OPTIONAL and c != INTERVAL_COLUMN),
)
"""Every column ``summary.csv`` must have (files written before ``episodes`` and :data:`INTERVAL_COLUMN`
existed have only these)."""

SUCCESS = "success"
"""The ``metric`` of the success-rate rows of ``summary.csv`` (and the 1/0 column of ``metrics.csv``)."""
