"""Interval estimates across seeds or episodes: median, mean and interquartile mean with bootstrap
confidence intervals, and the tail statistics of a robustness evaluation (90th percentile, worst,
CVaR).

rliable's stratified bootstrap is the model, but it does not import beside pandas 3 and ignores its
seed, so the intervals come from :func:`scipy.stats.bootstrap` with a seeded generator: the same
results table always gives the same summary.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from common import validate

CONFIDENCE = 0.95
RESAMPLES = 2000


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean`` at 25 %).

    Parameters
    ----------
    values : ndarray, shape (..., n)
    axis : int
        Axis over which the samples lie.
    """
    return np.asarray(stats.trim_mean(values, 0.25, axis=axis))


def _median(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.median(values, axis=axis)


def _mean(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(values, axis=axis)


STATISTICS = {"median": _median, "iqm": iqm, "mean": _mean}
"""The statistics :func:`interval` bootstraps, by name."""


def _finite(values: Sequence[float] | np.ndarray) -> np.ndarray:
    x = np.asarray(values, dtype=float).ravel()
    return x[np.isfinite(x)]


def interval(
    values: Sequence[float] | np.ndarray, statistic: str, *, seed: int = 0
) -> tuple[float, float, float]:
    """``(estimate, low, high)`` of ``statistic`` (a name in :data:`STATISTICS`) over finite ``values``.

    The interval is a percentile bootstrap at :data:`CONFIDENCE` with :data:`RESAMPLES` resamples from
    ``numpy.random.default_rng(seed)``. With fewer than two finite values there is no interval (NaN);
    with identical values the interval is that value.
    """
    x = _finite(values)
    fn = STATISTICS[statistic]
    if x.size == 0:
        return math.nan, math.nan, math.nan
    estimate = float(fn(x))
    if x.size < 2:
        return estimate, math.nan, math.nan
    if np.all(x == x[0]):
        return estimate, estimate, estimate
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a near-degenerate resample distribution only widens nothing
        res = stats.bootstrap(
            (x,),
            fn,
            n_resamples=RESAMPLES,
            confidence_level=CONFIDENCE,
            method="percentile",
            vectorized=True,
            rng=np.random.default_rng(seed),
        )
    return estimate, float(res.confidence_interval.low), float(res.confidence_interval.high)


def summarise(
    results: pd.DataFrame, metrics: Sequence[str], by: Sequence[str], *, seed: int = 0
) -> pd.DataFrame:
    """One row per group of ``by`` and metric: ``n`` seeds, median and IQM with their 95 % intervals.

    Parameters
    ----------
    results : DataFrame
        Tidy results, one row per group x seed.
    metrics : sequence of str
        Metric columns to summarise.
    by : sequence of str
        Grouping columns, e.g. ``("preset", "controller")``.
    seed : int
        Seed of the bootstrap generator.
    """
    rows = []
    for key, group in results.groupby(list(by), sort=False):
        labels = dict(zip(by, key if isinstance(key, tuple) else (key,), strict=True))
        for metric in metrics:
            values = group[metric].to_list()
            med = interval(values, "median", seed=seed)
            mean = interval(values, "iqm", seed=seed)
            rows.append(
                {
                    **labels,
                    "metric": metric,
                    "n": int(np.isfinite(group[metric]).sum()),
                    "median": med[0],
                    "median_low": med[1],
                    "median_high": med[2],
                    "iqm": mean[0],
                    "iqm_low": mean[1],
                    "iqm_high": mean[2],
                }
            )
    return pd.DataFrame(rows)


def cvar(values: Sequence[float] | np.ndarray, fraction: float = 0.1) -> float:
    """Conditional value at risk: the mean of the worst ``ceil(fraction * n)`` of the ``n`` finite
    ``values``, worst being largest (every metric here is a cost). NaN when no value is finite.

    Parameters
    ----------
    values : array_like, shape (n,)
    fraction : float
        The share of the values in the tail, in (0, 1].
    """
    fraction = validate.number(fraction, "fraction", low=0, low_open=True, high=1)
    x = _finite(values)
    if x.size == 0:
        return math.nan
    # rounded first: 0.1 * 30 is 3.0000000000000004 in floats, whose ceiling would take 4 values
    k = math.ceil(round(fraction * x.size, 9))
    return float(np.mean(np.sort(x)[-k:]))


SUCCESS = "success"
"""The column of :func:`summarise_episodes`'s input that holds the verdicts (1, 0, NaN = not judged),
and the ``metric`` of its summary row."""
CVAR_FRACTION = 0.1
"""The tail of ``cvar10``: the worst 10 % of the episodes."""
SUMMARY_COLUMNS = (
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
)
"""The columns of :func:`summarise_episodes` after the grouping columns and ``metric``."""


def _metric_row(values: np.ndarray, nominal_median: float, seed: int) -> dict[str, float]:
    x = _finite(values)
    mean, med = interval(x, "mean", seed=seed), interval(x, "median", seed=seed)
    return {
        "n": x.size,
        "mean": mean[0],
        "mean_low": mean[1],
        "mean_high": mean[2],
        "median": med[0],
        "median_low": med[1],
        "median_high": med[2],
        "p90": float(np.percentile(x, 90)) if x.size else math.nan,
        "worst": float(x.max()) if x.size else math.nan,
        "cvar10": cvar(x, CVAR_FRACTION),
        "nominal_median": nominal_median,
        "degradation": med[0] - nominal_median,
    }


def _success_row(values: np.ndarray, nominal_rate: float, seed: int) -> dict[str, float]:
    x = _finite(values)
    rate = interval(x, "mean", seed=seed)
    return {
        "n": x.size,
        "mean": rate[0],
        "mean_low": rate[1],
        "mean_high": rate[2],
        "median": math.nan,
        "median_low": math.nan,
        "median_high": math.nan,
        "p90": math.nan,
        "worst": float(x.min()) if x.size else math.nan,
        "cvar10": math.nan,
        "nominal_median": nominal_rate,
        "degradation": rate[0] - nominal_rate,
    }


def _nominal_figures(
    nominal: pd.DataFrame | None, columns: Sequence[str], match: list[str]
) -> dict[tuple[object, ...], dict[str, float]]:
    """Per group of ``match``: the median of each metric and the mean (rate) of :data:`SUCCESS`."""
    if nominal is None or nominal.empty:
        return {}
    figures: dict[tuple[object, ...], dict[str, float]] = {}
    groups = nominal.groupby(match, sort=False, dropna=False) if match else [((), nominal)]
    for key, group in groups:
        key = key if isinstance(key, tuple) else (key,)
        figures[key] = {
            c: float(np.median(x)) if (x := _finite(group[c])).size else math.nan
            for c in columns
            if c in group and c != SUCCESS
        }
        if SUCCESS in group:
            x = _finite(group[SUCCESS])
            figures[key][SUCCESS] = float(x.mean()) if x.size else math.nan
    return figures


def summarise_episodes(
    metrics: pd.DataFrame,
    nominal: pd.DataFrame | None,
    metrics_cols: Sequence[str],
    by: Sequence[str] = ("controller",),
    *,
    seed: int = 0,
) -> pd.DataFrame:
    """Per group of ``by`` and metric, the distribution over episodes and its change from nominal.

    Only finite values enter a statistic: an episode the harness stopped (NaN metrics) counts in
    ``episodes`` and, through its ``success`` of 0, in the success rate, never in a median.

    Parameters
    ----------
    metrics : DataFrame
        One row per episode (and controller, ...): the ``by`` columns and ``metrics_cols``, and
        optionally :data:`SUCCESS` (1 success, 0 failure, NaN not judged; see :mod:`bench.spec`).
    nominal : DataFrame or None
        The same controllers on the nominal scenario (same columns): the reference of
        ``degradation``. It is matched on the ``by`` columns it has, except ``scenario`` (which
        differs by definition). ``None``: ``nominal_median`` and ``degradation`` are NaN.
    metrics_cols : sequence of str
        Metric columns to summarise; every one is a cost (larger is worse).
    by : sequence of str
        Grouping columns, e.g. ``("controller",)`` or ``("controller", "vary_value")``.
    seed : int
        Seed of the bootstrap generator (the same for every interval: one table, one summary).

    Returns
    -------
    DataFrame
        One row per group and metric, in the order met: the ``by`` columns, ``metric``, ``n`` (finite
        values), ``episodes`` (rows), ``mean``, ``median`` with their 95 % bootstrap intervals
        (``*_low``, ``*_high``; :func:`interval`), ``p90``, ``worst`` (largest), ``cvar10``
        (:func:`cvar` of the worst 10 %), ``nominal_median`` and ``degradation`` (``median -
        nominal_median``). Where ``metrics`` has :data:`SUCCESS`, each group ends with a row of
        ``metric = "success"`` over the judged episodes: ``mean`` is the success rate with its
        interval, ``worst`` the minimum, ``nominal_median`` the nominal success *rate* and
        ``degradation`` the rate's change from it; its median, p90 and cvar10 are NaN.
    """
    by = list(by)
    columns = [*metrics_cols, *([SUCCESS] if SUCCESS in metrics.columns else [])]
    match = [c for c in by if nominal is not None and c in nominal.columns and c != "scenario"]
    reference = _nominal_figures(nominal, columns, match)
    rows = []
    for key, group in metrics.groupby(by, sort=False, dropna=False):
        labels = dict(zip(by, key if isinstance(key, tuple) else (key,), strict=True))
        figures = reference.get(tuple(labels[c] for c in match), {})
        for column in columns:
            values = group[column].to_numpy(dtype=float)
            base = figures.get(column, math.nan)
            summary = (
                _success_row(values, base, seed) if column == SUCCESS else _metric_row(values, base, seed)
            )
            rows.append({**labels, "metric": column, "episodes": len(group), **summary})
    order = [
        *by,
        "metric",
        "n",
        "episodes",
        *(k for k in _metric_row(np.array([]), math.nan, seed) if k != "n"),
    ]
    return pd.DataFrame(rows, columns=order)


def same_spread(
    ours: Sequence[float], reference: Sequence[float], *, slack: float = 0.0, alpha: float = 0.01
) -> tuple[bool, str]:
    """Whether ``ours`` lies within the spread of ``reference``: the criterion by which the population
    trainer is held equivalent to SB3 (per metric, over seeds).

    Two conditions, both required: the median of ``ours`` lies in ``[min, max]`` of ``reference``
    widened by ``slack`` (for metrics quantised to a sample, one sample), and a two-sided Mann-Whitney
    U test (:func:`scipy.stats.mannwhitneyu`) does not reject equal distributions at ``alpha``.

    Returns
    -------
    (bool, str)
        The verdict and a one-line account of the numbers behind it.
    """
    a = np.asarray([v for v in ours if math.isfinite(v)], dtype=float)
    b = np.asarray([v for v in reference if math.isfinite(v)], dtype=float)
    if a.size == 0 or b.size == 0:
        return False, "no finite values to compare"
    median = float(np.median(a))
    low, high = float(b.min()) - slack, float(b.max()) + slack
    p = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    ok = low <= median <= high and p >= alpha
    return (
        ok,
        f"median {median:.4g} in [{low:.4g}, {high:.4g}]: {low <= median <= high}; Mann-Whitney p = {p:.3g}",
    )
