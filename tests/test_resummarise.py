"""``python -m bench.resummarise``: a robust folder's summary.csv computed again from its metrics.csv is
the one ``bench robust`` writes."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from bench import provenance
from bench.resummarise import main, resummarise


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


def test_a_folder_that_is_not_robust_is_refused_by_name(tmp_path: Path, capsys) -> None:
    assert main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert f"robust folder {tmp_path / 'missing'} is missing" in err and "Traceback" not in err
    assert main([]) == 2 and "usage: python -m bench.resummarise FOLDER..." in capsys.readouterr().err
