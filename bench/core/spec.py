"""A design specification: time-domain constraints on the metrics of an episode, and its verdict.

A specification is text such as ``"Ts<=3,O<=10,SSE<=2"``: comma-separated constraints
``<metric><op><bound>`` on the columns of ``metrics.csv`` (:data:`METRICS`, in their units: seconds,
percent of the step, ``u·s``, ``u²·s``, ``e·s``, ``u/s``, ``u``, a fraction), with the operators
:data:`OPERATORS`.
``bench robust`` judges every episode against one (``--spec``), and ``bench tune`` turns one into
Optuna constraints through :meth:`Spec.margins`.

An episode **succeeds** when all of these hold (:meth:`Spec.judge`):

1. the harness did not stop it (the loop diverged, or the controller returned a non-finite command:
   the reason is in ``notes`` and the response metrics are NaN);
2. it settled within the horizon (``Ts`` is finite: :mod:`bench.core.metrics` leaves it NaN for a response
   still outside the 2 % band in the last 10 % of the horizon);
3. every constraint holds; a constraint on a metric that is NaN does not hold.

An episode whose step ``|y_r - y0|`` is zero or below the scenario's minimum step size has no step
metrics (NaN, with the reason in ``notes``): it is **not judged** (``success`` is ``None``; an empty
cell in ``metrics.csv``), neither a success nor a failure.

:data:`DEFAULT_SPEC` is ``"SSE<=2"``: with the two requirements above it reads "settles within the
horizon, with a steady-state error of at most 2 % of the step, and does not diverge".

A metric may be bounded on both sides (``"Ts>=0.5,Ts<=3"``), but at most once from each side: two
upper bounds of one metric are refused rather than silently reduced to the tighter one, and so is a
range that no value can satisfy.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass

import pandas as pd

from bench.core.metrics import BELOW_MIN_STEP_NOTE
from common import validate
from common.errors import ConfigError
from reports.schema import (
    BELOW_MIN_STEP,
    COMPLETED,
    DIVERGED,
    NON_FINITE,
    NOT_SETTLED,
    OUTCOME_COLUMN,
    OUTCOMES,
    STOPPED,
)
from reports.schema import METRICS as CATALOGUE

METRICS: Mapping[str, str] = {m.column: m.unit for m in CATALOGUE if m.bounded}
"""The metrics a constraint may bound, with their units: the bounded entries of the one metric
catalogue, :data:`reports.schema.METRICS`."""
_RANGE: Mapping[str, tuple[float, float]] = {"sat_frac": (0.0, 1.0)}
"""The values a metric can take, where not ``[0, inf)``: every metric is a time, a magnitude or a sum
of magnitudes, so none is negative."""
OPERATORS = ("<=", "<", ">=", ">")
"""The comparison operators of a constraint."""
DEFAULT_SPEC = "SSE<=2"
"""The default specification: settles within the horizon, SSE <= 2 % of the step, no divergence."""
SETTLED = "settled"
"""The key of :meth:`Spec.margins` for requirements 1 and 2 (not stopped, and settled)."""
STOP_MARKERS = ("diverged at ", "controller returned the non-finite command", "the sample time overflowed")
"""How the stop reasons of :func:`bench.core.harness.simulate` begin (divergence first); read by
:func:`outcome_of` only, for rows written before the ``outcome`` column."""
ZERO_STEP = "zero step"
"""The beginning of the note of :func:`bench.core.metrics.step_metrics` for a response that starts on
its reference; read by :func:`outcome_of` only, for rows written before the ``outcome`` column."""
_TINY = 5e-324
"""The margin of a strict constraint met with equality: positive, so that ``margin <= 0`` is
exactly "holds" for every operator."""
_ENTRY = re.compile(r"\s*([^<>=!\s]*)\s*([<>=!]*)\s*(.*?)\s*")


def _fmt(value: float) -> str:
    """Shortest text that reads back as ``value``: ``3`` for 3.0, ``0.35`` for 0.35."""
    return str(int(value)) if value.is_integer() and abs(value) < 1e15 else repr(value)


EQUAL_WITHIN = 1e-9
"""Relative distance (of ``max(1, |bound|)``) within which a metric equals its bound. Times are
sample counts times ``dt`` in floating point (7 x 0.05 s is 0.35000000000000003 s): without it
``Tr<=0.35`` would fail a rise in exactly 0.35 s by 3e-17."""


@dataclass(frozen=True)
class Constraint:
    """One bound on one metric: ``metric op bound``, e.g. ``SSE <= 2``."""

    metric: str
    """A name in :data:`METRICS`."""
    op: str
    """One of :data:`OPERATORS`."""
    bound: float
    """The bound, in the metric's unit (finite)."""

    def __str__(self) -> str:
        return f"{self.metric}{self.op}{_fmt(self.bound)}"

    @property
    def upper(self) -> bool:
        """Whether the bound is from above (``<=`` or ``<``)."""
        return self.op in ("<=", "<")

    def _snapped(self, value: float) -> float:
        """``value``, or the bound itself where it lies within :data:`EQUAL_WITHIN` of it."""
        if math.isfinite(value) and abs(value - self.bound) <= EQUAL_WITHIN * max(1.0, abs(self.bound)):
            return self.bound
        return value

    def holds(self, value: float) -> bool:
        """Whether ``value`` satisfies the constraint (NaN never does); a value within
        :data:`EQUAL_WITHIN` of the bound counts as equal to it."""
        if math.isnan(value):
            return False
        value = self._snapped(value)
        return {
            "<=": value <= self.bound,
            "<": value < self.bound,
            ">=": value >= self.bound,
            ">": value > self.bound,
        }[self.op]

    def margin(self, value: float) -> float:
        """How far ``value`` is beyond the bound: ``<= 0`` exactly when it :meth:`holds`.

        ``(value - bound) / |bound|`` for an upper bound, ``(bound - value) / |bound|`` for a lower one:
        the violation as a fraction of the bound, so that margins of different metrics compare (a bound
        of 0 leaves the difference unscaled, in the metric's unit). A strict bound met with equality
        gives the smallest positive float; NaN gives ``+inf``.
        """
        if math.isnan(value):
            return math.inf
        value = self._snapped(value)
        diff = value - self.bound if self.upper else self.bound - value
        margin = diff / (abs(self.bound) if self.bound != 0 else 1.0)
        if margin == 0 and self.op in ("<", ">"):
            return _TINY
        return margin

    def violation(self, value: float) -> str:
        """Why ``value`` does not satisfy the constraint, e.g. ``"SSE = 3.1 > 2"``."""
        if math.isnan(value):
            return f"{self.metric} undefined (NaN), needs {self}"
        negated = {"<=": ">", "<": ">=", ">=": "<", ">": "<="}[self.op]
        return f"{self.metric} = {value:.4g} {negated} {_fmt(self.bound)}"


def _value(row: Mapping[str, object], metric: str) -> float:
    try:
        raw = row[metric]
    except KeyError:
        raise ConfigError(f"the row has no column {metric!r}, which the specification bounds") from None
    return math.nan if raw is None or raw == "" else float(raw)  # type: ignore[arg-type]


def _notes(row: Mapping[str, object]) -> list[str]:
    notes = row.get("notes", "")
    return [n.strip() for n in notes.split(";") if n.strip()] if isinstance(notes, str) else []


def outcome_of(row: Mapping[str, object]) -> str:
    """How the episode of ``row`` ended: its ``outcome`` column (:data:`reports.schema.OUTCOMES`).

    A row written before the column existed (a stored table, a tune's stored trial) has none; its
    outcome is then read from its ``notes`` and ``Ts``, whose stop and not-judged reasons begin with
    the texts of :data:`STOP_MARKERS` and :data:`ZERO_STEP` or hold
    :data:`~bench.core.metrics.BELOW_MIN_STEP_NOTE`: this is the one place that reads ``notes`` for it.
    """
    outcome = row.get(OUTCOME_COLUMN)
    if isinstance(outcome, str) and outcome:
        if outcome not in OUTCOMES:
            raise ConfigError(f"unknown outcome {outcome!r} in a metric row; valid: {', '.join(OUTCOMES)}")
        return outcome
    notes = _notes(row)
    stop = next((n for n in notes if n.startswith(STOP_MARKERS)), "")
    if stop:
        return DIVERGED if stop.startswith(STOP_MARKERS[0]) else NON_FINITE
    if any(BELOW_MIN_STEP_NOTE in n or n.startswith(ZERO_STEP) for n in notes):
        return BELOW_MIN_STEP
    return COMPLETED if math.isfinite(_value(row, "Ts")) else NOT_SETTLED


def _reason(row: Mapping[str, object]) -> str:
    """The first note of ``row``: the harness's stop reason, or why the step was not measured."""
    notes = _notes(row)
    return notes[0] if notes else "no note"


@dataclass(frozen=True)
class Spec:
    """A parsed specification (see the module's docstring for what success means)."""

    constraints: tuple[Constraint, ...]
    """The constraints, in the order given."""

    @property
    def text(self) -> str:
        """The canonical text, which :func:`parse_spec` reads back to an equal ``Spec``."""
        return ",".join(map(str, self.constraints))

    def to_dict(self) -> dict[str, object]:
        """The specification as JSON data (for ``config.json``)."""
        return {
            "text": self.text,
            "constraints": [dataclasses.asdict(c) for c in self.constraints],
            "requires": "not stopped by the harness, settled within the horizon (Ts finite)",
        }

    def margins(self, row: Mapping[str, object]) -> dict[str, float]:
        """Per constraint (keyed by its text, e.g. ``"SSE<=2"``) the margin of :meth:`Constraint.margin`,
        and :data:`SETTLED`: 0 when the episode was not stopped and settled, ``+inf`` otherwise.

        Every margin ``<= 0`` exactly when :meth:`judge` says success; a row that is not judged has
        NaN step metrics, so some margin is ``+inf``. A metric that is NaN gives ``+inf``.
        """
        settled = outcome_of(row) not in STOPPED and math.isfinite(_value(row, "Ts"))
        margins = {SETTLED: 0.0 if settled else math.inf}
        margins |= {str(c): c.margin(_value(row, c.metric)) for c in self.constraints}
        return margins

    def judge(self, row: Mapping[str, object]) -> tuple[bool | None, str]:
        """``(success, reason)`` of one episode's metrics (a mapping with the ``metrics.csv`` columns).

        Returns
        -------
        (bool or None, str)
            ``(True, "")``; ``(False, why)`` with why ``"diverged: ..."`` / ``"stopped: ..."`` (the
            harness's reason), ``"not settled..."`` or the violated constraints
            (``"SSE = 3.1 > 2; O = 12 > 10"``); ``(None, "not judged: ...")`` for a step too small
            to measure.
        """
        outcome = outcome_of(row)
        if outcome in STOPPED:
            return False, f"{'diverged' if outcome == DIVERGED else 'stopped'}: {_reason(row)}"
        if outcome == BELOW_MIN_STEP:
            return None, f"not judged: {_reason(row)}"
        if not math.isfinite(_value(row, "Ts")):
            notes = _notes(row)
            why = next((n for n in notes if n.startswith("not settled")), "")
            return False, why or f"not settled: Ts undefined ({'; '.join(notes) or 'no note'})"
        broken = [c.violation(v) for c in self.constraints if not c.holds(v := _value(row, c.metric))]
        return (False, "; ".join(broken)) if broken else (True, "")

    def judge_table(self, metrics: pd.DataFrame) -> pd.DataFrame:
        """:meth:`judge` for every row of a metric table.

        Returns
        -------
        DataFrame
            Indexed as ``metrics``: ``success`` (float: 1 success, 0 failure, NaN not judged, as
            ``metrics.csv`` stores it) and ``failure`` (the reason, ``""`` for a success).
        """
        verdicts = [self.judge(row) for row in metrics.to_dict("records")]
        success = [math.nan if ok is None else float(ok) for ok, _ in verdicts]
        return pd.DataFrame(
            {"success": success, "failure": [why for _, why in verdicts]}, index=metrics.index
        )


def _constraint(entry: str, key: str) -> Constraint:
    match = _ENTRY.fullmatch(entry)
    metric, op, bound = match.groups() if match else ("", "", "")
    if not op:
        raise ConfigError(
            f"{key}: no operator in {entry!r}; a constraint is <metric><operator><bound>, e.g. SSE<=2; "
            f"valid metrics: {', '.join(METRICS)}; valid operators: {', '.join(OPERATORS)}"
        )
    if metric not in METRICS:
        named = f"unknown metric {metric!r}" if metric else "no metric"
        raise ConfigError(f"{key}: {named} in {entry!r}; valid metrics: {', '.join(METRICS)}")
    if op not in OPERATORS:
        raise ConfigError(f"{key}: operator {op!r} in {entry!r}; valid operators: {', '.join(OPERATORS)}")
    constraint = Constraint(metric, op, validate.number(bound, f"{key}: the bound in {entry!r}"))
    low, high = _RANGE.get(metric, (0.0, math.inf))
    if not (constraint.holds(low) or constraint.holds(high) or low < constraint.bound < high):
        span = f"[{_fmt(low)}, {_fmt(high)}]" if math.isfinite(high) else f"[{_fmt(low)}, inf)"
        raise ConfigError(f"{key}: {constraint} can never hold: {metric} ({METRICS[metric]}) lies in {span}")
    return constraint


def _check_sides(constraints: list[Constraint], key: str) -> None:
    """At most one upper and one lower bound per metric, and together satisfiable."""
    for metric in dict.fromkeys(c.metric for c in constraints):
        of = [c for c in constraints if c.metric == metric]
        uppers, lowers = [c for c in of if c.upper], [c for c in of if not c.upper]
        if len(uppers) > 1 or len(lowers) > 1:
            twice = uppers if len(uppers) > 1 else lowers
            raise ConfigError(
                f"{key}: {', '.join(map(str, twice))} bound {metric} twice from the same side; "
                "give one bound per side (e.g. Ts>=0.5,Ts<=3)"
            )
        if uppers and lowers:
            up, lo = uppers[0], lowers[0]
            strict = up.op == "<" or lo.op == ">"
            if lo.bound > up.bound or (strict and lo.bound == up.bound):
                raise ConfigError(f"{key}: {lo} and {up} cannot both hold")


def parse_spec(text: object, key: str = "--spec") -> Spec:
    """A :class:`Spec` from ``"Ts<=3,O<=10,SSE<=2"`` (spaces around the parts are allowed).

    Parameters
    ----------
    text : str
        Comma-separated constraints ``<metric><op><bound>``.
    key : str
        What names the value in error messages.

    Raises
    ------
    ConfigError
        On an empty specification or entry, an unknown metric (the message lists :data:`METRICS`),
        a bad or missing operator (it lists :data:`OPERATORS`), a bound that is not a finite number,
        a constraint that can never hold, or a metric bounded twice from one side.
    """
    entries = validate.name_list(text, key, what="constraint")
    constraints = [_constraint(entry, key) for entry in entries]
    _check_sides(constraints, key)
    return Spec(tuple(constraints))
