"""Sweeps: selection, resumption, executors (local processes and Ray), seeded interval estimates."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from bench.cli import main
from bench.core.stats import interval, iqm, summarise
from bench.workflows.sweep import _tasks, make_plan, missing, parse_seeds, select_presets, train_missing
from controllers.td3.store_keys import ModelKey

STEPS = "1100"


def test_selecting_presets_by_table_or_name():
    assert select_presets(None, "II") == tuple(f"table2-{i}" for i in range(1, 8))
    assert len(select_presets(None, "all")) == 20
    assert select_presets("table1-1, table3-3", None) == ("table1-1", "table3-3")
    with pytest.raises(ValueError, match="exactly one"):
        select_presets("table1-1", "I")
    with pytest.raises(ValueError, match="valid: I, II, III, all"):
        select_presets(None, "IV")
    with pytest.raises(ValueError, match="unknown preset"):
        select_presets("table1-9", None)
    with pytest.raises(ValueError, match="lists 0 more than once"):
        parse_seeds("0,0")


def test_iqm_and_intervals_against_independent_answers():
    x = np.arange(1.0, 9.0)  # middle 50 %: 3, 4, 5, 6
    assert iqm(x) == pytest.approx(4.5)
    rng = np.random.default_rng(1)
    sample = rng.normal(size=1001)
    est, low, high = interval(sample, "median", seed=0)
    # Asymptotic standard error of the median of N(0, 1): sqrt(pi / 2) / sqrt(n).
    width = 2 * stats.norm.ppf(0.975) * math.sqrt(math.pi / 2 / sample.size)
    assert est == pytest.approx(np.median(sample)) and low < est < high
    assert high - low == pytest.approx(width, rel=0.25)
    assert interval(sample, "median", seed=0) == (est, low, high)  # seeded: reproducible
    assert interval([2.0, 2.0, 2.0], "iqm") == (2.0, 2.0, 2.0)
    assert math.isnan(interval([1.0], "median")[1]) and math.isnan(interval([], "median")[0])


def test_summary_has_one_row_per_group_and_metric():
    results = pd.DataFrame({"preset": ["a"] * 5, "controller": ["td3"] * 5, "Tr": [1.0, 2, 3, 4, 100]})
    table = summarise(results, ["Tr"], ["preset", "controller"])
    assert len(table) == 1 and table.loc[0, "median"] == 3.0 and table.loc[0, "n"] == 5
    assert table.loc[0, "iqm"] == pytest.approx(3.0)  # the outlier is trimmed


def _sweep(tmp_path, *extra: str) -> int:
    args = [
        "sweep",
        "--presets",
        "table1-1",
        "--seeds",
        "0,1",
        "--trainer",
        "sb3",
        "--steps",
        STEPS,
        "--store",
        str(tmp_path / "store"),
        "--controllers",
        "td3,place",
        "--no-progress",
        *extra,
    ]
    return main(args)


def test_local_sweep_writes_tidy_results_and_resumes_without_retraining(tmp_path, capsys):
    assert _sweep(tmp_path, "--out", str(tmp_path / "a")) == 0
    results = pd.read_csv(tmp_path / "a" / "results.csv")
    assert len(results) == 2 * 2 and set(results["controller"]) == {"td3", "place"}
    assert list(results.columns[:3]) == ["preset", "seed", "trainer"]
    summary = pd.read_csv(tmp_path / "a" / "summary.csv")
    tr = summary[(summary.controller == "td3") & (summary.metric == "Tr")].iloc[0]
    assert tr["paper"] == 0.55 and tr["n"] == 2 and tr["median_low"] <= tr["median"] <= tr["median_high"]
    plan = make_plan(
        presets_arg="table1-1",
        table=None,
        seeds="0,1",
        trainer="sb3",
        controllers="td3",
        store=tmp_path / "store",
        steps=int(STEPS),
    )
    assert missing(plan) == []
    assert _sweep(tmp_path, "--out", str(tmp_path / "b")) == 0
    assert "0 trained now, 2 found stored" in capsys.readouterr().out
    # A changed configuration is not the stored one: it would be trained again.
    assert (
        len(
            missing(
                make_plan(
                    presets_arg="table1-1",
                    table=None,
                    seeds="0",
                    trainer="sb3",
                    controllers="td3",
                    store=tmp_path / "store",
                    steps=1200,
                )
            )
        )
        == 1
    )


def test_population_tasks_split_each_plant_across_the_workers():
    keys = [ModelKey("first_order", p, s, "population") for p in ("table1-1", "table1-2") for s in range(3)]
    keys += [ModelKey("pendulum", "table3-1", 0, "population")]
    tasks = _tasks(keys, "population", workers=2)
    assert [len(t) for t in tasks] == [3, 3, 1]
    assert sorted(map(repr, (k for t in tasks for k in t))) == sorted(map(repr, keys))
    assert all(len({k.plant for k in t}) == 1 for t in tasks)
    assert _tasks(keys, "sb3") == [[k] for k in keys]


def test_population_sweep_stores_what_the_next_sweep_finds(tmp_path):
    """The hash the population trainer stores is the one a sweep expects, so nothing is retrained;
    the stored metadata names the trainer and the group the agent was trained in."""
    plan = make_plan(
        presets_arg="table1-1,table1-3",
        table=None,
        seeds="0,1",
        trainer="population",
        controllers="td3",
        store=tmp_path / "store",
        steps=int(STEPS),
    )
    assert train_missing(plan) == plan.keys()
    assert missing(plan) == []
    meta = plan.store.metadata(plan.keys()[0])
    assert meta["trainer"] == "population" and meta["steps"] == int(STEPS)
    assert ["first_order", meta["agent_hash"], 0] in meta["group"] and len(meta["group"]) == 2


@pytest.mark.parametrize("trainer", ["population", "sb3"])
def test_a_task_reports_every_agent_step_it_trains_for_the_progress_bar(tmp_path, trainer):
    import queue

    from bench.workflows.sweep import train_task

    keys = [ModelKey("first_order", "table1-1", s, trainer, int(STEPS)) for s in (0, 1)]
    reports: queue.Queue[int] = queue.Queue()
    total = train_task(keys, trainer, int(STEPS), str(tmp_path), reports)
    sent = []
    while not reports.empty():
        sent.append(reports.get())
    assert total == 2 * int(STEPS) and sum(sent) == total


def test_ray_executor_runs_the_same_tiny_sweep(tmp_path):
    pytest.importorskip("ray")
    plan = make_plan(
        presets_arg="table1-3",
        table=None,
        seeds="5",
        trainer="sb3",
        controllers="td3",
        store=tmp_path / "store",
        steps=int(STEPS),
    )
    assert train_missing(plan, executor="ray") == plan.keys()
    assert missing(plan) == []
    assert plan.store.metadata(plan.keys()[0])["steps"] == int(STEPS)


def test_bad_sweep_input_exits_2(tmp_path, capsys):
    assert main(["sweep", "--table", "IV", "--no-progress"]) == 2
    assert main(["sweep", "--presets", "table1-1", "--trainer", "dqn", "--no-progress"]) == 2
    assert (
        main(
            [
                "sweep",
                "--presets",
                "table1-1",
                "--executor",
                "slurm",
                "--store",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "valid: I, II, III, all" in err and "valid: population, sb3" in err and "valid: local, ray" in err
    # an --address is checked before anything is trained (or found stored), as bench tune checks it
    for executor, address, message in [
        ("ray", "not an address", "--address must be a Ray cluster address, HOST:PORT or ray://HOST:PORT"),
        (
            "local",
            "ray://head:10001",
            "--address is the address of a Ray cluster: give it with --executor ray",
        ),
    ]:
        argv = ["sweep", "--presets", "table1-1", "--store", str(tmp_path / "store"), "--no-progress"]
        argv += ["--executor", executor, "--address", address, "--out", str(tmp_path / "out")]
        assert main(argv) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "out").exists() and not (tmp_path / "store").exists()


def test_same_spread_needs_the_median_in_range_and_no_rank_test_rejection():
    from bench.core.stats import same_spread

    assert same_spread([1.0, 2.0, 3.0], [3.0, 1.0, 2.0])[0]
    low, high = [0.0, 1.0, 2.0, 3.0, 4.0], [10.0, 11.0, 12.0, 13.0, 14.0]
    ok, account = same_spread(high, low)
    assert not ok and "in [0, 4]: False" in account
    # Widened so that the median (12) is inside, the samples are still fully separated: the exact
    # two-sided Mann-Whitney p of 5 against 5 is 2 / C(10, 5) = 0.0079 < 0.01.
    ok, account = same_spread(high, low, slack=10.0)
    assert not ok and f"p = {2 / math.comb(10, 5):.3g}" in account
    assert same_spread(high, low, slack=10.0, alpha=0.005)[0]
    assert not same_spread([math.nan], low)[0]
