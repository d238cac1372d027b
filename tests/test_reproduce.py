"""``bench reproduce`` and ``bench report``: verdicts against hand-computed cases, the files written,
and re-rendering from the stored files alone."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from bench.cli import main
from bench.workflows.reproduce import TOLERANCES, compare
from controllers import CLASSICAL
from controllers.td3.presets import get_preset

RUN_COLUMNS = ["plant", "controller", "Tr", "Tr_10_90", "Ts", "O", "SSE", "CE_abs", "CE_sq", "IAE"]


def _metrics(preset: str, td3: dict[str, list[float]], classical: float = 1.0) -> pd.DataFrame:
    plant = get_preset(preset).plant
    seeds = len(next(iter(td3.values())))
    rows = []
    for seed in range(seeds):
        row = {"preset": preset, "seed": seed, "plant": plant, "controller": "td3", "notes": ""}
        row |= {m: 1.0 for m in ("Tr", "Ts", "O", "SSE", "CE_abs", "CE_sq")}
        row |= {m: values[seed] for m, values in td3.items()}
        rows.append(row)
    for name in ("place", "lqr", "mpc"):
        rows.append(
            {"preset": preset, "seed": pd.NA, "plant": plant, "controller": name, "notes": ""}
            | {m: classical for m in ("Tr", "Ts", "O", "SSE", "CE_abs", "CE_sq")}
        )
    return pd.DataFrame(rows)


def row_of(comparison: pd.DataFrame, preset: str, metric: str) -> pd.Series:
    return comparison[(comparison.preset == preset) & (comparison.metric == metric)].iloc[0]


def test_verdicts_follow_the_stated_tolerances():
    # table1-1: paper Tr 0.55 s, SSE 0 %. Median Tr 0.65 is +18 % (match), SSE median 1.5 (differs).
    table = compare(_metrics("table1-1", {"Tr": [0.6, 0.65, 0.7], "SSE": [1.2, 1.5, 2.0]}), ("table1-1",))
    by = table.set_index("metric")
    assert by.loc["Tr", "median"] == pytest.approx(0.65) and by.loc["Tr", "verdict"] == "match"
    assert by.loc["SSE", "verdict"] == "differs" and by.loc["SSE", "diff"] == pytest.approx(1.5)
    assert "outside our seeds' range 1.2–2" in by.loc["SSE", "reason"]
    assert by.loc["CE", "verdict"] == "not judged" and set(by.index) == {"Tr", "SSE", "CE"}
    assert by.loc["Tr", "lqr"] == 1.0
    # Tr +21 % differs; the paper's value inside the seeds' range is said so.
    late = compare(_metrics("table1-1", {"Tr": [0.5, 0.6655, 0.7]}), ("table1-1",)).set_index("metric")
    assert late.loc["Tr", "verdict"] == "differs" and "within our seeds' range" in late.loc["Tr", "reason"]


def test_pendulum_sse_is_judged_one_sided_and_undefined_metrics_are_not_matched():
    paper = get_preset("table3-3").published  # SSE 14.01 %
    better = compare(_metrics("table3-3", {"SSE": [0.1, 0.2, 0.3]}), ("table3-3",)).set_index("metric")
    assert better.loc["SSE", "verdict"] == "match"
    worse = compare(_metrics("table3-3", {"SSE": [16.0] * 3}), ("table3-3",)).set_index("metric")
    assert worse.loc["SSE", "verdict"] == "differs"
    assert TOLERANCES["pendulum"]["SSE"].holds(paper["SSE"] + 1.0, paper["SSE"])
    nan = compare(_metrics("table3-3", {"Ts": [math.nan] * 3}), ("table3-3",)).set_index("metric")
    assert nan.loc["Ts", "verdict"] == "not matched" and "undefined" in nan.loc["Ts", "reason"]


def test_reproduce_writes_the_tables_and_bench_report_renders_them_again(tmp_path, capsys):
    out, store = tmp_path / "out", tmp_path / "store"
    args = ["reproduce", "--table", "I", "--seeds", "0,1", "--steps", "1100", "--store", str(store)]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    assert "14 agents: 14 trained now" in capsys.readouterr().out
    metrics = pd.read_csv(out / "metrics.csv")
    assert list(metrics.columns[:2]) == ["preset", "seed"] and set(RUN_COLUMNS) <= set(metrics.columns)
    assert len(metrics) == 7 * (len(CLASSICAL) + 2)
    assert metrics.loc[metrics.controller == "td3", "seed"].tolist() == [0, 1] * 7
    assert metrics.loc[metrics.controller != "td3", "seed"].isna().all()
    # The classical rows are bench run's rows for the same preset.
    import bench.core.config
    import bench.core.runner

    lqr = bench.core.runner.run(
        bench.core.config.resolve("first_order", "lqr", preset="table1-3")
    ).metrics.iloc[0]
    ours = metrics[(metrics.preset == "table1-3") & (metrics.controller == "lqr")].iloc[0]
    assert ours["Tr"] == lqr["Tr"] and ours["IAE"] == pytest.approx(lqr["IAE"], rel=1e-12)
    comparison = pd.read_csv(out / "comparison.csv")
    assert len(comparison) == sum(len(get_preset(f"table1-{i}").published) for i in range(1, 8))
    td3_tr = metrics[(metrics.preset == "table1-2") & (metrics.controller == "td3")]["Tr"]
    row = comparison[(comparison.preset == "table1-2") & (comparison.metric == "Tr")].iloc[0]
    assert row["median"] == pytest.approx(np.median(td3_tr))
    assert set(CLASSICAL) <= set(comparison.columns)
    pid = metrics[(metrics.preset == "table1-3") & (metrics.controller == "pid")].iloc[0]
    assert row_of(comparison, "table1-3", "Tr")["pid"] == pid["Tr"]
    for name in ("report.md", "report.html", "figures/tableI-training.png", "figures/tableI-error.png"):
        assert (out / name).is_file(), name
    before = (out / "report.md").read_text(), (out / "report.html").read_text()
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert ((out / "report.md").read_text(), (out / "report.html").read_text()) == before
    assert "Table I" in before[0] and "table1-7" in before[0]
    assert "| place | lqr | mpc | pid |" in before[0]  # the classical columns, named by the stored plan
    assert "(2/2) |" in before[0] and "(2.0/2.0)" not in before[0]  # seed counts as integers
    # A second reproduction finds every agent stored.
    assert main([*args, "--out", str(tmp_path / "again"), "--no-progress"]) == 0
    assert "0 trained now" in capsys.readouterr().out


def test_bench_report_renders_a_run_folder_again(tmp_path):
    out = tmp_path / "run"
    assert (
        main(["run", "--plant", "first_order", "--controllers", "lqr", "--out", str(out), "--no-progress"])
        == 0
    )
    before = (out / "report.html").read_text()
    (out / "report.html").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "report.html").read_text() == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["reproduce", "--table", "IV"], "unknown table"),
        (["reproduce", "--table", "I", "--seeds", "x"], "--seeds must be an integer"),
        (["reproduce", "--table", "I", "--trainer", "ppo"], "unknown trainer"),
        (["report", "no-such-folder"], "folder no-such-folder is missing"),
    ],
)
def test_bad_reproduce_and_report_input_exits_2(args, message, capsys):
    assert main([*args, "--no-progress"] if args[0] == "reproduce" else args) == 2
    assert message in capsys.readouterr().err


def test_report_of_a_folder_without_results_exits_2(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert capsys.readouterr().err.startswith("bench: error:")


@pytest.mark.parametrize("command", [["reproduce", "--table", "I"], ["sweep", "--table", "I"]])
def test_an_output_path_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, command):
    taken = tmp_path / "taken"
    taken.write_text("keep me")
    assert main([*command, "--store", str(tmp_path / "store"), "--out", str(taken), "--no-progress"]) == 2
    assert "already exists" in capsys.readouterr().err
    assert taken.read_text() == "keep me" and not (tmp_path / "store").exists()
