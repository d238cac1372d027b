"""``python -m bench.resummarise``: a robust folder's summary.csv computed again from its metrics.csv is
the one ``bench robust`` writes, and the shipped folders hold Wilson intervals of their stored verdicts."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from bench import provenance
from bench.resummarise import main, resummarise

RESULTS = Path(__file__).resolve().parents[1] / "results" / "robustness"
PLANTS = ("first_order", "second_order", "pendulum")


def test_a_summary_computed_again_is_the_one_bench_robust_wrote(tmp_path: Path) -> None:
    """A folder of ``bench robust`` whose summary.csv is made old (the bootstrap intervals of its
    rates, no interval column) gets back the very file bench robust wrote, and nothing else changes
    but the record of the recomputation and the reports."""
    from bench.cli import main as bench

    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--controllers", "place,pid", "--scenario", "combined"]
    assert bench([*args, "--episodes", "4", "--out", str(out), "--no-progress"]) == 0
    written = (out / "summary.csv").read_bytes()
    config = json.loads((out / "config.json").read_text())
    untouched = {name: (out / name).read_bytes() for name in ("episodes.csv", "metrics.csv")}
    old = pd.read_csv(out / "summary.csv").drop(columns="interval")
    rates = old["metric"] == "success"
    old.loc[rates, ["mean_low", "mean_high"]] = old.loc[rates, ["mean", "mean"]].to_numpy()
    old.to_csv(out / "summary.csv", index=False)

    record = provenance.collect(seed=0, threads=1, command="python -m bench.resummarise robust")
    files = resummarise(out, record=record)
    assert (out / "summary.csv").read_bytes() == written
    assert {name: (out / name).read_bytes() for name in untouched} == untouched
    stored = config | {"summary_provenance": record | {"seed": config["seed"]}}
    assert json.loads((out / "config.json").read_text()) == stored
    assert {out / "summary.csv", out / "config.json", out / "report.md", out / "report.html"} <= set(files)
    assert "computed again from metrics.csv" in (out / "report.md").read_text(encoding="utf-8")


def _wilson(k: int, n: int) -> tuple[float, float]:
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)


@pytest.mark.parametrize("plant", PLANTS)
def test_the_shipped_rates_have_the_wilson_intervals_of_the_stored_verdicts(plant: str) -> None:
    folder = RESULTS / plant
    config = json.loads((folder / "config.json").read_text())
    metrics = pd.read_csv(folder / "metrics.csv")
    episodes = metrics[metrics["scenario"] == config["scenario"]["name"]]
    summary = pd.read_csv(folder / "summary.csv")
    rates = summary[summary["metric"] == "success"]
    assert set(rates["interval"]) == {"wilson"}
    assert set(summary.loc[summary["metric"] != "success", "interval"]) == {"bootstrap-percentile"}
    for row in rates.itertuples():
        verdicts = episodes.loc[episodes["controller"] == row.controller, "success"].dropna()
        k, n = int(verdicts.sum()), len(verdicts)
        assert (row.n, row.mean) == (n, k / n)
        np.testing.assert_allclose((row.mean_low, row.mean_high), _wilson(k, n), rtol=0, atol=1e-12)
        assert row.mean_high > 0 and row.mean_low < 1  # never [0, 0] or [1, 1]
    assert "bench.resummarise" in config["summary_provenance"]["command"]
    markdown = (folder / "report.md").read_text(encoding="utf-8")
    assert "| Wilson 95 % interval [%] |" in markdown


def test_the_shipped_summary_is_what_its_metrics_give(tmp_path: Path) -> None:
    """Computing first_order's summary.csv again from its stored metrics.csv changes no byte of it."""
    folder = shutil.copytree(RESULTS / "first_order", tmp_path / "first_order")
    resummarise(folder, record=provenance.collect(seed=0, threads=1, command="resummarise first_order"))
    assert (folder / "summary.csv").read_bytes() == (RESULTS / "first_order" / "summary.csv").read_bytes()


def test_a_folder_that_is_not_robust_is_refused_by_name(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert f"robust folder {tmp_path / 'missing'} is missing" in err and "Traceback" not in err
    assert main([]) == 2 and "usage: python -m bench.resummarise FOLDER..." in capsys.readouterr().err
