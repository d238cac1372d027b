"""Interval estimates across seeds or episodes: median, mean and interquartile mean with bootstrap
confidence intervals, success rates with binomial (Wilson score) intervals, and the tail statistics
of a robustness evaluation (90th percentile, worst, CVaR).

rliable's stratified bootstrap is the model for the continuous metrics, but it does not import beside
pandas 3 and ignores its seed, so their intervals come from :func:`scipy.stats.bootstrap` with a
seeded generator: the same results table always gives the same summary. A rate (k successes of n) is
not bootstrapped: the percentile bootstrap of 0 of 100 is [0, 0], a certainty nobody has, so a rate's
interval is :func:`rate_interval`'s.

Size: the interval estimators that ``bench robust``, the sweeps and the reproduction share, each
with its reference.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd
from scipy import stats

from common import validate
from reports.schema import (
    BOOTSTRAP_INTERVAL,
    INTERVAL_COLUMN,
    SUCCESS,
    SUMMARY_STATISTICS,
    WILSON_INTERVAL,
)

CONFIDENCE = 0.95
"""The confidence level of every interval here."""
RESAMPLES = 2000
"""Resamples of a bootstrap interval."""
BOOTSTRAP = BOOTSTRAP_INTERVAL
"""The method of :func:`interval`, as ``summary.csv``'s :data:`INTERVAL_COLUMN` names it."""
WILSON = WILSON_INTERVAL
"""The method of :func:`rate_interval`, as ``summary.csv``'s :data:`INTERVAL_COLUMN` names it."""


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


def rate_interval(
    successes: int, trials: int, *, confidence: float = CONFIDENCE
) -> tuple[float, float, float]:
    """``(rate, low, high)`` of ``successes`` of ``trials``: the rate ``k / n`` and its Wilson score
    interval at ``confidence``.

    Parameters
    ----------
    successes : int
        ``k``, in ``[0, trials]``.
    trials : int
        ``n``, at least 0. With ``n = 0`` nothing is claimed: every value is NaN.
    confidence : float
        The confidence level, in (0, 1).

    Returns
    -------
    (float, float, float)
        The rate and the bounds of its interval, in [0, 1]; ``low > 0`` for ``k > 0`` and
        ``high < 1`` for ``k < n``, so neither 0 of n nor n of n is reported as certain.

    Raises
    ------
    ConfigError
        If ``successes`` or ``trials`` is not a whole number in range, or ``confidence`` is outside
        (0, 1).

    Notes
    -----
    The interval is the Wilson score interval, ``scipy.stats.binomtest(k, n).proportion_ci(method=
    "wilson")``: the set of rates ``p`` that a two-sided score test of ``k`` against ``Binomial(n, p)``
    does not reject. It never leaves [0, 1] and is never of zero width, unlike the Wald interval
    ``p ± z sqrt(p (1 - p) / n)`` or a bootstrap, which both give [0, 0] at 0 of n; there its upper
    bound is ``z² / (n + z²)`` (0.0370 at n = 100 and 95 %).

    Wilson rather than Clopper-Pearson ("exact", which inverts the binomial tail probabilities): the
    exact interval guarantees at least the nominal coverage for every true rate and pays for it by
    covering more than it says, while Wilson's coverage is close to the nominal level on average
    over the rate (Brown, Cai and DasGupta 2001) and dips below it for rates very near 0 or 1. At
    n = 100 and 95 %, over true rates 0.005 to 0.995, the exact coverage is 96.4 % on average (at
    least 95.0 %), Wilson's 95.1 % (91.0 % at a rate of 0.005). The rates here are read against one
    another, where an interval too wide hides differences as one too narrow invents them, and no
    decision here needs a guaranteed bound. The two differ by about one percentage point of width
    at mid rates (83 of 100: [74.5, 89.1] % against [74.2, 89.8] %) and by less near 0 and 1 (0 of
    100: [0, 3.70] % against [0, 3.62] %).

    The interval is of one rate. A difference of two rates measured on the same episodes (common
    random numbers: two controllers, or a scenario and its nominal re-runs) is paired, and its
    interval is not a combination of two of these: it needs a paired method (Newcombe's method 10,
    or a paired bootstrap over the episodes).

    References
    ----------
    E. B. Wilson, "Probable inference, the law of succession, and statistical inference", J. Am.
    Stat. Assoc. 22 (1927) 209-212. L. D. Brown, T. T. Cai, A. DasGupta, "Interval estimation for a
    binomial proportion", Statist. Sci. 16 (2001) 101-133.
    """
    n = validate.integer(trials, "trials", low=0)
    k = validate.integer(successes, "successes", low=0, high=n)
    level = validate.number(confidence, "confidence", low=0, high=1, low_open=True, high_open=True)
    if n == 0:
        return math.nan, math.nan, math.nan
    ci = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="wilson")
    return k / n, float(ci.low), float(ci.high)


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


CVAR_FRACTION = 0.1
"""The tail of ``cvar10``: the worst 10 % of the episodes."""
SUMMARY_COLUMNS = SUMMARY_STATISTICS
"""The columns of :func:`summarise_episodes` after the grouping columns and ``metric`` (the file's one
schema, :mod:`reports.schema`)."""


def _metric_row(values: np.ndarray, nominal_median: float, seed: int) -> dict[str, float | str]:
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
        INTERVAL_COLUMN: BOOTSTRAP,
    }


def _success_row(values: np.ndarray, nominal_rate: float) -> dict[str, float | str]:
    x = _finite(values)
    if not np.isin(x, (0.0, 1.0)).all():
        raise ValueError(f"success verdicts must be 1, 0 or NaN, got {sorted(set(x.tolist()) - {0.0, 1.0})}")
    rate = rate_interval(int(x.sum()), x.size)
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
        INTERVAL_COLUMN: WILSON,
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
        optionally :data:`SUCCESS` (1 success, 0 failure, NaN not judged; see :mod:`bench.core.spec`).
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
        values), ``episodes`` (rows), ``mean``, ``median`` with their 95 % percentile-bootstrap
        intervals (``*_low``, ``*_high``; :func:`interval`), ``p90``, ``worst`` (largest), ``cvar10``
        (:func:`cvar` of the worst 10 %), ``nominal_median``, ``degradation`` (``median -
        nominal_median``) and :data:`INTERVAL_COLUMN`, the method of the row's intervals
        (:data:`BOOTSTRAP`). Where ``metrics`` has :data:`SUCCESS`, each group ends with a row of
        ``metric = "success"`` over the judged episodes: ``mean`` is the success rate with its 95 %
        Wilson score interval (:func:`rate_interval`; :data:`INTERVAL_COLUMN` is :data:`WILSON`),
        ``worst`` the minimum, ``nominal_median`` the nominal success *rate* and ``degradation`` the
        rate's change from it; its median, p90 and cvar10 are NaN.

    Raises
    ------
    ValueError
        If a :data:`SUCCESS` value is other than 1, 0 or NaN.

    Notes
    -----
    ``degradation`` is a point estimate without an interval. Each nominal re-run starts from its
    scenario episode's initial state toward its reference, so the change of a rate between them is a
    paired difference: an interval for it would need a paired method (:func:`rate_interval`'s notes), not
    the difference of two Wilson intervals.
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
            summary = _success_row(values, base) if column == SUCCESS else _metric_row(values, base, seed)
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
