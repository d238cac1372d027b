"""The metric table as formatted rows: stored values printed, never recomputed."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pandas as pd

from reports.schema import metrics_of

MISSING = "—"
"""What a metric that was not computed (NaN) prints as; the row's notes say why."""


@dataclass(frozen=True)
class Cell:
    """One formatted metric value."""

    text: str
    """The value as printed, or :data:`MISSING`."""
    sort_key: str
    """The stored value, exactly (``repr`` of the float, ``Infinity`` for inf), for sorting in the HTML
    table; ``""`` where missing."""

    @property
    def missing(self) -> bool:
        """True where the stored value is NaN."""
        return self.text == MISSING


@dataclass(frozen=True)
class MetricRow:
    """One controller's row of the metric table, in the column order of :data:`~reports.schema.METRICS`
    (the metrics its table has: :func:`~reports.schema.metrics_of`)."""

    controller: str
    """Controller name."""
    cells: tuple[Cell, ...]
    """One cell per metric."""
    notes: str
    """The row's notes (why a value is missing), ``""`` where there are none."""


def format_value(value: float, fmt: str) -> str:
    """``value`` formatted with ``fmt``, or :data:`MISSING` for NaN (infinities print as ``inf``)."""
    value = float(value)
    return MISSING if math.isnan(value) else format(value, fmt)


def metric_rows(metrics: pd.DataFrame) -> tuple[MetricRow, ...]:
    """Format ``metrics.csv`` (as read by :func:`reports.read_run`) row by row, in file order."""
    rows, shown = [], metrics_of(metrics)
    for record in metrics.to_dict("records"):
        cells = tuple(Cell(format_value(record[m.column], m.fmt), sort_key(record[m.column])) for m in shown)
        rows.append(MetricRow(str(record["controller"]), cells, str(record["notes"]).strip()))
    return tuple(rows)


def sort_key(value: float) -> str:
    """The ``data-sort`` text of a numeric cell: exact, empty for NaN, JavaScript's infinities."""
    value = float(value)
    if math.isinf(value):
        return "Infinity" if value > 0 else "-Infinity"  # as JavaScript's parseFloat reads them
    return "" if math.isnan(value) else repr(value)
