"""Regression checks: compare a metric table with a stored baseline under per-metric tolerances.

``bench check DIR --baseline FILE`` reads ``DIR/metrics.csv`` (as ``bench run`` writes it; a CSV file
may be named directly instead) and a baseline table of the same schema, pairs their rows by key
(``plant, controller`` and, where the tables have them, :data:`OPTIONAL_KEY_COLUMNS`: ``preset``,
``seed``, ``scenario``, ``episode``, ``vary_value``) and compares every checked metric. A key column
that only one table has is ignored when that table holds a single value in it (a ``bench run`` table,
scenario ``nominal`` and episode 0, against a baseline written before those columns existed); with
several values the rows cannot be paired, an error. A value passes if

    ``|new - base| <= abs + rel * |base|``

which is :func:`numpy.isclose` with ``atol=abs``, ``rtol=rel`` and the baseline as the reference
(asymmetric: the allowance scales with the baseline). A metric that was NaN and is still NaN passes;
NaN on one side only is a regression. A move beyond tolerance counts in either direction: the check
detects a changed closed loop, not only a worse one, and an intended change is recorded by
regenerating the baselines (``baselines/update.sh``).

The tolerances, their defaults and their reasons are :mod:`bench.workflows.tolerances`'s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.workflows.tolerances import (
    KEY_COLUMNS,
    OPTIONAL_METRICS,
    TEXT_COLUMNS,
    Tolerance,
    load_tolerances,
)
from common import paths, stored, validate
from plants import ConfigError
from reports.schema import ADDED_METRICS  # the load and noise metrics: compared where both tables have them

OPTIONAL_KEY_COLUMNS = ("preset", "seed", "scenario", "episode", "vary_value")
"""Columns that identify a row too where a table has them (reproduction and robustness tables)."""
TABLE_NAME = "metrics.csv"
"""The metric table inside a run directory."""


@dataclass(frozen=True)
class CheckResult:
    """The comparison of a table with its baseline."""

    comparisons: pd.DataFrame
    """One row per table row and checked metric: the key columns, ``metric``, ``baseline``, ``new``,
    ``diff`` (new - baseline), ``allowed`` (abs + rel * |baseline|), ``moved`` (the value differs,
    NaN = NaN) and ``passed`` (within tolerance)."""
    table: Path
    """The metric table that was checked."""
    baseline: Path
    """The baseline it was checked against."""
    ignored_keys: Mapping[str, str] = dataclasses.field(default_factory=dict)
    """Key columns present in one table only, with the single value that table holds (not paired)."""
    uncompared: tuple[str, ...] = ()
    """:data:`reports.schema.ADDED_METRICS` that one table lacks (written before them): not compared."""

    @property
    def regressions(self) -> pd.DataFrame:
        """The comparisons beyond tolerance."""
        return self.comparisons[~self.comparisons["passed"]]

    @property
    def ok(self) -> bool:
        """Whether every value is within tolerance."""
        return bool(self.comparisons["passed"].all())


def table_path(where: Path) -> Path:
    """The metric table of a run directory (``where/metrics.csv``), or ``where`` if it is a file."""
    if where.is_file():
        return where
    paths.require(where, "run folder (or its metrics.csv)", kind="folder")
    path = where / TABLE_NAME
    if not path.is_file():
        raise ConfigError(f"{where} holds no {TABLE_NAME}: expected a run directory written by `bench run`")
    return path


def load_table(path: Path, what: str = "table") -> pd.DataFrame:
    """A metric table, its key columns as strings (``what`` names it in errors).

    Raises
    ------
    ConfigError
        If the file is missing, not a CSV table, or has no rows.
    """
    paths.require(path, what, kind="file")
    table = stored.read_csv(
        path, text=(*KEY_COLUMNS, *OPTIONAL_KEY_COLUMNS, *TEXT_COLUMNS), numeric=(), what=what
    )
    keys = [c for c in (*KEY_COLUMNS, *OPTIONAL_KEY_COLUMNS) if c in table.columns]
    if table.empty:
        raise ConfigError(f"{what} {path} has no rows")
    table[keys] = table[keys].fillna("")
    return table


def _require_columns(table: pd.DataFrame, columns: Sequence[str], path: Path) -> None:
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ConfigError(
            f"{path} lacks column(s) {', '.join(missing)}; it has: {', '.join(map(str, table.columns))}"
        )
    for c in columns:
        if c not in (*KEY_COLUMNS, *OPTIONAL_KEY_COLUMNS) and not pd.api.types.is_numeric_dtype(table[c]):
            raise ConfigError(f"column {c} of {path} holds values that are not numbers")


def _holders(
    column: str, frames: tuple[pd.DataFrame, pd.DataFrame], paths: tuple[Path, Path]
) -> list[tuple[Path, pd.DataFrame]]:
    return [(path, frame) for frame, path in zip(frames, paths, strict=True) if column in frame]


def key_columns(
    table: pd.DataFrame, baseline: pd.DataFrame, paths: tuple[Path, Path]
) -> tuple[list[str], dict[str, str]]:
    """The columns that pair rows (``plant, controller`` and the optional keys both tables have), and
    the optional keys only one table has, each with the single value it holds there (ignored).

    Raises
    ------
    ConfigError
        If a key column that only one table has holds more than one value there (a reproduction or
        robustness table against a plain baseline, or the reverse).
    """
    keys, ignored = list(KEY_COLUMNS), {}
    for column in OPTIONAL_KEY_COLUMNS:
        having = _holders(column, (table, baseline), paths)
        if len(having) == 2:
            keys.append(column)
        elif having:
            [(path, frame)] = having
            values = list(dict.fromkeys(frame[column]))
            if len(values) > 1:
                shown = ", ".join(map(repr, values[:5])) + (", ..." if len(values) > 5 else "")
                raise ConfigError(
                    f"the tables are keyed differently: key column {column} is in {path} only, where it "
                    f"holds {len(values)} values ({shown}), so its rows cannot be paired with the other "
                    "table's (a key column in one table only is ignored when it holds a single value)"
                )
            ignored[column] = values[0] if values else ""
    return keys, ignored


def parse_controllers(text: str) -> list[str]:
    """``"lqr,mpc"`` -> ``["lqr", "mpc"]`` (strictly: no empty or repeated entry). The names are
    checked against the tables' rows, not the registry: a baseline may hold a retired controller."""
    return list(validate.name_list(text, "--controllers", what="controller"))


def select_controllers(table: pd.DataFrame, names: Sequence[str], path: Path) -> pd.DataFrame:
    """The rows of ``table`` whose controller is one of ``names``; each name must be present."""
    present = list(dict.fromkeys(table["controller"]))
    missing = [n for n in names if n not in present]
    if missing:
        raise ConfigError(f"controller(s) {', '.join(missing)} not in {path}; valid: {', '.join(present)}")
    return table[table["controller"].isin(names)]


def _describe(rows: pd.Index) -> str:
    def one(key: object) -> str:
        values = key if isinstance(key, tuple) else (key,)
        return "/".join(map(str, values))

    return ", ".join(one(k) for k in rows) or "nothing"


def align(
    table: pd.DataFrame, baseline: pd.DataFrame, keys: Sequence[str], paths: tuple[Path, Path]
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Both tables indexed by ``keys``, in the baseline's row order.

    Raises
    ------
    ConfigError
        If a key occurs twice in a table, or the tables do not hold the same rows.
    """
    indexed = []
    for frame, path in zip((table, baseline), paths, strict=True):
        frame = frame.set_index(list(keys))
        if frame.index.has_duplicates:
            twice = frame.index[frame.index.duplicated()].unique()
            raise ConfigError(f"{path} holds row(s) {_describe(twice)} more than once")
        indexed.append(frame)
    ours, theirs = indexed
    only_ours, only_theirs = ours.index.difference(theirs.index), theirs.index.difference(ours.index)
    if len(only_ours) or len(only_theirs):
        raise ConfigError(
            f"the tables hold different rows ({'/'.join(keys)}): only in {paths[0]}: "
            f"{_describe(only_ours)}; only in {paths[1]}: {_describe(only_theirs)}; "
            f"the baseline has: {_describe(theirs.index)} (compare a subset with --controllers)"
        )
    return ours.loc[theirs.index], theirs


def compare(table: pd.DataFrame, baseline: pd.DataFrame, tolerances: Mapping[str, Tolerance]) -> pd.DataFrame:
    """Compare aligned tables (see :func:`align`) metric by metric.

    Returns
    -------
    pandas.DataFrame
        One row per table row and metric, the columns of :attr:`CheckResult.comparisons`.
    """
    frames = []
    for metric, tol in tolerances.items():
        base = baseline[metric].to_numpy(dtype=float)
        new = table[metric].to_numpy(dtype=float)
        both_nan = np.isnan(base) & np.isnan(new)
        frame = baseline.index.to_frame(index=False).assign(
            metric=metric,
            baseline=base,
            new=new,
            diff=new - base,
            allowed=tol.abs + tol.rel * np.abs(base),
            moved=~((new == base) | both_nan),
            passed=np.isclose(new, base, rtol=tol.rel, atol=tol.abs, equal_nan=True),
        )
        frames.append(frame.set_index(np.arange(len(frame))))
    # row by row, metrics in the tolerances' order within a row
    return pd.concat(frames).sort_index(kind="stable").reset_index(drop=True)


def _checked(
    tol: Mapping[str, Tolerance], table: pd.DataFrame, baseline: pd.DataFrame, paths: tuple[Path, Path]
) -> dict[str, Tolerance]:
    """``tol`` without the :data:`OPTIONAL_METRICS` that neither table has; one table only: an error."""
    checked = dict(tol)
    for metric in OPTIONAL_METRICS:
        having = _holders(metric, (table, baseline), paths)
        if not having:
            checked.pop(metric, None)
        elif len(having) == 1 and metric in checked:
            raise ConfigError(
                f"column {metric} is in {having[0][0]} only: a table judged against a spec "
                "(bench robust) compares only with a baseline judged too"
            )
    return checked


def check(
    where: Path,
    baseline: Path,
    *,
    tolerances: Path | None = None,
    controllers: str | None = None,
) -> CheckResult:
    """Check the metric table of a run directory against a baseline.

    Parameters
    ----------
    where : Path
        A run directory (its ``metrics.csv`` is read) or a metric table.
    baseline : Path
        The baseline metric table.
    tolerances : Path, optional
        A tolerances file; ``None`` uses :data:`~bench.workflows.tolerances.DEFAULT_TOLERANCES`.
    controllers : str, optional
        Comma-separated controllers: compare only their rows (each must be in both tables).

    Raises
    ------
    ConfigError
        On bad input: a missing or unreadable file, a missing column, different rows.
    """
    tol = load_tolerances(tolerances)
    path = table_path(where)
    paths = (path, baseline)
    new, base = load_table(path, "table"), load_table(baseline, "baseline")
    tol = _checked(tol, new, base, paths)
    uncompared = tuple(m for m in ADDED_METRICS if m in tol and (m in new) != (m in base))
    tol = {m: t for m, t in tol.items() if m not in ADDED_METRICS or (m in new and m in base)}
    _require_columns(new, [*KEY_COLUMNS, *tol], path)
    _require_columns(base, [*KEY_COLUMNS, *tol], baseline)
    keys, ignored = key_columns(new, base, paths)
    if controllers is not None:
        names = parse_controllers(controllers)
        new, base = select_controllers(new, names, path), select_controllers(base, names, baseline)
    ours, theirs = align(new, base, keys, paths)
    return CheckResult(compare(ours, theirs, tol), path, baseline, ignored, uncompared)


def format_report(result: CheckResult) -> str:
    """The values that moved (beyond tolerance: ``REGRESSION``, within: ``within``) and a verdict line."""
    table = result.comparisons
    moved = table[table["moved"]]
    lines = []
    if len(moved):
        shown = moved.drop(columns=["moved", "passed"]).assign(
            status=np.where(moved["passed"], "within", "REGRESSION")
        )
        lines.append(shown.to_string(index=False, float_format=lambda v: f"{v:.6g}", na_rep="NaN"))
    if result.ignored_keys:
        pairs = ", ".join(f"{c} = {v!r}" for c, v in result.ignored_keys.items())
        lines.append(f"ignored key column(s) that one table holds with a single value: {pairs}")
    if result.uncompared:
        lines.append(
            f"not compared: {', '.join(result.uncompared)}, which one table lacks (written before those "
            "metrics; regenerate the baseline to check them)"
        )
    n_values, n_bad = len(table), len(result.regressions)
    against = f"{result.table} against {result.baseline}"
    if n_bad:
        lines.append(f"REGRESSION: {n_bad} of {n_values} values moved beyond tolerance ({against})")
    else:
        lines.append(f"OK: {n_values} values within tolerance, {len(moved)} of them moved ({against})")
    return "\n".join(lines)
