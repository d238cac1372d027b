"""Interval estimates across seeds: median and interquartile mean with bootstrap confidence intervals.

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


def interval(values: Sequence[float], statistic: str, *, seed: int = 0) -> tuple[float, float, float]:
    """``(estimate, low, high)`` of ``statistic`` (``"median"`` or ``"iqm"``) over finite ``values``.

    The interval is a percentile bootstrap at :data:`CONFIDENCE` with :data:`RESAMPLES` resamples from
    ``numpy.random.default_rng(seed)``. With fewer than two finite values there is no interval (NaN);
    with identical values the interval is that value.
    """
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    fn = {"median": _median, "iqm": iqm}[statistic]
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
