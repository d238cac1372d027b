"""Episode statistics: CVaR, the interval of a rate, and the per-controller summary of a robustness run,
against numpy and closed forms."""

from __future__ import annotations

import math
import time

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from bench.core.stats import (
    BOOTSTRAP,
    INTERVAL_COLUMN,
    SUMMARY_COLUMNS,
    WILSON,
    cvar,
    interval,
    rate_interval,
    summarise_episodes,
)
from plants import ConfigError

METRICS = ["IAE", "Ts", "O"]


def test_cvar_is_the_mean_of_the_worst_tail_by_hand():
    values = [3.0, 1.0, 10.0, 7.0, 2.0, 9.0, 4.0, 8.0, 6.0, 5.0]
    assert cvar(values) == 10.0  # ceil(0.1 * 10) = 1 value
    assert cvar(values, 0.25) == 9.0  # ceil(2.5) = 3 values: (8 + 9 + 10) / 3
    assert cvar(values, 1.0) == 5.5
    assert cvar([*values, math.nan, math.inf]) == 10.0  # only finite values count
    # 0.1 * 30 is 3.0000000000000004 in floats: still the worst 3, (28 + 29 + 30) / 3
    assert cvar(np.arange(1.0, 31.0)) == 29.0
    assert cvar(np.arange(1.0, 32.0)) == pytest.approx((28 + 29 + 30 + 31) / 4)  # ceil(3.1) = 4
    assert math.isnan(cvar([])) and math.isnan(cvar([math.nan]))


@pytest.mark.parametrize("fraction", [0.0, -0.1, 1.5, math.nan])
def test_cvar_refuses_a_fraction_outside_0_1(fraction):
    with pytest.raises(ConfigError, match=r"fraction must be a finite number in \(0, 1\]"):
        cvar([1.0, 2.0], fraction)


def test_the_mean_interval_agrees_with_the_t_interval_of_a_normal_sample():
    x = np.random.default_rng(3).normal(10.0, 2.0, 400)
    estimate, low, high = interval(x, "mean", seed=0)
    assert estimate == pytest.approx(x.mean())
    t_low, t_high = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert low == pytest.approx(t_low, abs=0.05) and high == pytest.approx(t_high, abs=0.05)


def _wilson(k: int, n: int, confidence: float) -> tuple[float, float]:
    """The Wilson score interval in closed form (Wilson 1927; Brown, Cai and DasGupta 2001, eq. 4)."""
    z = sps.norm.ppf(1 - (1 - confidence) / 2)
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return centre - half, centre + half


def test_the_rate_interval_at_0_and_at_n_of_100_is_not_a_certainty():
    # 0 of n: the upper bound is z^2 / (n + z^2), 1.96^2 / 103.84 = 0.03699 at 95 %
    rate, low, high = rate_interval(0, 100)
    z = sps.norm.ppf(0.975)
    assert rate == 0.0 and low == 0.0
    assert round(high, 4) == 0.0370 and high == pytest.approx(z**2 / (100 + z**2), abs=1e-12)
    rate, low, high = rate_interval(100, 100)
    assert rate == 1.0 and high == 1.0
    assert round(low, 4) == 0.9630 and low == pytest.approx(100 / (100 + z**2), abs=1e-12)


@pytest.mark.parametrize(
    ("k", "n", "confidence"),
    [
        (1, 1, 0.95),
        (3, 7, 0.95),
        (17, 100, 0.95),
        (50, 100, 0.95),
        (83, 100, 0.9),
        (99, 100, 0.99),
        (5, 2000, 0.95),
    ],
)
def test_the_rate_interval_is_the_closed_form_wilson_interval(k, n, confidence):
    rate, low, high = rate_interval(k, n, confidence=confidence)
    assert rate == k / n
    expected = _wilson(k, n, confidence)
    assert low == pytest.approx(expected[0], abs=1e-12) and high == pytest.approx(expected[1], abs=1e-12)


@pytest.mark.parametrize("n", [1, 2, 10, 100])
def test_the_rate_interval_is_inside_0_1_open_where_it_must_be_and_monotone_in_k(n):
    bounds = np.array([rate_interval(k, n)[1:] for k in range(n + 1)])
    low, high = bounds[:, 0], bounds[:, 1]
    assert (low[1:] > 0).all() and (high[:-1] < 1).all()  # k > 0: not 0; k < n: not 1
    assert (low <= np.arange(n + 1) / n).all() and (np.arange(n + 1) / n <= high).all()
    assert (np.diff(low) > 0).all() and (np.diff(high) > 0).all()
    wider = np.array([rate_interval(k, n, confidence=0.99)[1:] for k in range(n + 1)])
    assert (wider[:, 0] <= low).all() and (wider[:, 1] >= high).all()


def test_the_rate_interval_of_no_trials_claims_nothing():
    assert all(math.isnan(v) for v in rate_interval(0, 0))


@pytest.mark.parametrize(
    ("k", "n", "confidence", "message"),
    [
        (3, 2, 0.95, r"successes must be an integer in \[0, 2\], got 3"),
        (-1, 2, 0.95, r"successes must be an integer"),
        (1.5, 2, 0.95, r"successes must be an integer"),
        (0, -1, 0.95, r"trials must be an integer >= 0, got -1"),
        (1, 2, 1.0, r"confidence must be a finite number in \(0, 1\)"),
        (1, 2, 0.0, r"confidence must be a finite number in \(0, 1\)"),
    ],
)
def test_the_rate_interval_refuses_what_is_not_a_count_or_a_level(k, n, confidence, message):
    with pytest.raises(ConfigError, match=message):
        rate_interval(k, n, confidence=confidence)


def _episodes(seed: int, n: int = 60) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    frames = []
    for shift, controller in enumerate(("lqr", "pid")):
        frame = pd.DataFrame(
            {
                "controller": controller,
                "episode": np.arange(n),
                "IAE": rng.lognormal(shift, 0.5, n),
                "Ts": rng.uniform(1.0, 3.0, n) + shift,
                "O": rng.exponential(5.0, n),
                "success": (rng.random(n) < 0.7 - 0.3 * shift).astype(float),
            }
        )
        frame.loc[:4, ["IAE", "Ts", "O"]] = math.nan  # five diverged episodes...
        frame.loc[:4, "success"] = 0.0  # ...are failures
        frame.loc[5:6, "success"] = math.nan  # two not judged
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def test_summarise_episodes_agrees_with_numpy():
    metrics, nominal = _episodes(0), _episodes(1)
    table = summarise_episodes(metrics, nominal, METRICS, seed=0)
    assert list(table.columns) == ["controller", "metric", *SUMMARY_COLUMNS]
    assert list(zip(table["controller"], table["metric"], strict=True)) == [
        (c, m) for c in ("lqr", "pid") for m in (*METRICS, "success")
    ]
    for row in table.itertuples():
        values = metrics.loc[metrics["controller"] == row.controller, row.metric].to_numpy()
        base = nominal.loc[nominal["controller"] == row.controller, row.metric].to_numpy()
        finite = values[np.isfinite(values)]
        assert row.episodes == 60 and row.n == finite.size
        assert row.mean == pytest.approx(finite.mean())
        assert row.mean_low < row.mean < row.mean_high
        if row.metric == "success":
            assert row.n == 58 and row.worst == 0.0
            assert getattr(row, INTERVAL_COLUMN) == WILSON
            wilson = _wilson(int(finite.sum()), finite.size, 0.95)
            assert row.mean_low == pytest.approx(wilson[0], abs=1e-12)
            assert row.mean_high == pytest.approx(wilson[1], abs=1e-12)
            assert row.nominal_median == pytest.approx(np.nanmean(base))
            assert row.degradation == pytest.approx(finite.mean() - np.nanmean(base))
            assert all(math.isnan(v) for v in (row.median, row.p90, row.cvar10))
            continue
        assert row.n == 55 and getattr(row, INTERVAL_COLUMN) == BOOTSTRAP
        assert row.median == pytest.approx(np.median(finite))
        assert row.median_low < row.median < row.median_high
        assert row.p90 == pytest.approx(np.percentile(finite, 90))
        assert row.worst == finite.max()
        assert row.cvar10 == pytest.approx(np.sort(finite)[-6:].mean())  # ceil(5.5) = 6 worst
        assert row.nominal_median == pytest.approx(np.nanmedian(base))
        assert row.degradation == pytest.approx(np.median(finite) - np.nanmedian(base))


def test_nan_never_enters_a_statistic():
    metrics = _episodes(0)
    table = summarise_episodes(metrics, None, METRICS).set_index(["controller", "metric"])
    statistics = ["mean", "mean_low", "mean_high", "median", "median_low", "median_high", "p90", "worst"]
    assert np.isfinite(table.loc[[("lqr", m) for m in METRICS], statistics].to_numpy()).all()
    assert table["nominal_median"].isna().all() and table["degradation"].isna().all()
    every_nan = metrics.assign(IAE=math.nan)
    row = summarise_episodes(every_nan, None, ["IAE"]).iloc[0]
    assert (
        row.n == 0
        and row.episodes == 60
        and all(math.isnan(row[c]) for c in ("mean", "median", "worst", "cvar10"))
    )


def test_a_success_rate_of_0_or_all_or_none_judged_has_an_honest_interval():
    metrics = _episodes(0)
    metrics.loc[metrics["controller"] == "lqr", "success"] = 0.0
    metrics.loc[metrics["controller"] == "pid", "success"] = math.nan  # no episode judged
    table = summarise_episodes(metrics, None, METRICS).set_index(["controller", "metric"])
    lqr, pid = table.loc[("lqr", "success")], table.loc[("pid", "success")]
    assert (lqr["n"], lqr["mean"], lqr["mean_low"]) == (60, 0.0, 0.0)
    assert lqr["mean_high"] == pytest.approx(_wilson(0, 60, 0.95)[1], abs=1e-12) and lqr["mean_high"] > 0.05
    assert pid["n"] == 0 and all(math.isnan(pid[c]) for c in ("mean", "mean_low", "mean_high"))
    everything = summarise_episodes(_episodes(0).assign(success=1.0), None, METRICS)
    rows = everything[everything["metric"] == "success"]
    assert (rows["mean_high"] == 1.0).all() and (rows["mean_low"] < 0.95).all()


def test_a_success_verdict_other_than_1_0_or_nan_is_refused():
    with pytest.raises(ValueError, match=r"success verdicts must be 1, 0 or NaN, got \[0.5\]"):
        summarise_episodes(_episodes(0).assign(success=0.5), None, METRICS)


def test_the_nominal_rows_are_matched_on_the_grouping_columns_they_have():
    metrics = pd.concat([_episodes(0).assign(vary_value=v, scenario="mismatch") for v in (0.5, 1.0)])
    nominal = _episodes(1).assign(scenario="nominal")  # one nominal reference for every vary value
    table = summarise_episodes(metrics, nominal, ["IAE"], by=("controller", "vary_value", "scenario"))
    assert len(table) == 2 * 2 * 2  # controllers x values x (IAE, success)
    iae = table[table["metric"] == "IAE"]
    expected = nominal.groupby("controller")["IAE"].median()
    np.testing.assert_allclose(iae["nominal_median"], expected[iae["controller"]].to_numpy())


def test_the_summary_is_reproducible_and_depends_on_the_seed():
    metrics = _episodes(0)
    a, b = (
        summarise_episodes(metrics, None, METRICS, seed=0),
        summarise_episodes(metrics, None, METRICS, seed=0),
    )
    pd.testing.assert_frame_equal(a, b)
    c = summarise_episodes(metrics, None, METRICS, seed=1)
    assert not np.array_equal(a["median_low"], c["median_low"])
    pd.testing.assert_series_equal(a["median"], c["median"])


def test_summarising_five_controllers_of_100_episodes_is_fast():
    rng = np.random.default_rng(0)
    columns = [f"m{i}" for i in range(10)]
    frame = pd.concat(
        [
            pd.DataFrame(rng.lognormal(size=(100, 10)), columns=columns).assign(
                controller=c, success=rng.integers(0, 2, 100).astype(float)
            )
            for c in ("td3", "pid", "place", "lqr", "mpc")
        ]
    )
    start = time.perf_counter()
    table = summarise_episodes(frame, frame, columns)
    elapsed = time.perf_counter() - start
    print(f"summarise_episodes: 5 controllers x 100 episodes x 11 columns in {elapsed:.2f} s")
    assert len(table) == 5 * 11 and elapsed < 10.0


def test_the_summary_columns_are_the_one_schemas():
    # summary.csv has one schema (reports.schema); the statistics write its columns, the reader
    # requires those of them that every stored file has.
    from reports import schema
    from reports.schema import SUMMARY_COLUMNS as REQUIRED

    written = ("controller", "metric", *SUMMARY_COLUMNS)
    assert SUMMARY_COLUMNS == schema.SUMMARY_STATISTICS
    assert [c for c in written if c in REQUIRED] == list(REQUIRED)  # in the same order
    assert set(written) - set(REQUIRED) == {"episodes", "interval"}  # the optional columns
    # ...and so are the names of the interval methods the reports print.
    assert INTERVAL_COLUMN == schema.INTERVAL_COLUMN and INTERVAL_COLUMN in schema.SUMMARY_TEXT
    assert {BOOTSTRAP, WILSON} == set(schema.INTERVAL_METHODS) and schema.UNNAMED_INTERVAL == BOOTSTRAP
