"""The tune report (``reports.render_tune``): a synthetic tune folder with a real tiny ``best-run/``
renders its Pareto front, history and importances from the stored files, self-contained, and a
damaged ``trials.csv`` is refused by name; one real tiny ``bench tune`` writes its finishing outputs."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

import reports
from bench.cli import main
from bench.core.config import resolve
from bench.core.runner import run
from reports.tune_figures import history, pareto_front
from reports.tune_reading import PARAMETERS, TRIAL_METRICS, read_tune

SPEC = "Tr<=0.6,SSE<=2"
# number, state, Tr, CE_abs, violation (feasible where 0 and complete)
ROWS = [
    (0, "COMPLETE", 0.9, 1.0, 0.3),
    (1, "COMPLETE", 0.5, 2.0, 0.0),
    (2, "COMPLETE", 0.4, 3.0, 0.0),
    (3, "COMPLETE", 0.45, 3.5, 0.0),  # dominated by 2
    (4, "FAIL", np.nan, np.nan, np.nan),
    (5, "COMPLETE", 0.3, 5.0, 0.0),
    (6, "COMPLETE", 0.2, 0.5, 1.5),  # infeasible: dominates all, but not on the front
    (7, "COMPLETE", 0.55, 1.8, 0.0),
    (8, "COMPLETE", 0.5, 2.0, 0.0),  # equal to 1: neither dominates the other
]
FRONT = (5, 2, 1, 8, 7)  # by Tr, then CE: (0.3, 5), (0.4, 3), (0.5, 2), (0.5, 2), (0.55, 1.8)


def _trials() -> pd.DataFrame:
    records = []
    for number, state, tr, ce, viol in ROWS:
        done = state == "COMPLETE"
        row = {"number": number, "state": state, "K": 1.0 + number, "lambda1": 0.1, "lambda2": 0.01}
        row |= {"w1": 1.0, "w2": 0.5} | dict.fromkeys(TRIAL_METRICS, 0.1 if done else np.nan)
        row |= {"Tr": tr, "CE_abs": ce, "notes": "" if done else "stopped", "margin_Tr<=0.6": tr - 0.6}
        row |= {"violation": viol, "feasible": (viol == 0) if done else ""}
        row |= {"agent_hash": f"{number:08x}", "label": "tune-x-t1" if number == 1 else ""}
        records.append(row)
    return pd.DataFrame(records)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    identity = {
        "spec": SPEC,
        "objective": "CE_abs",
        "space": {
            "pinned": {"w2": 0.5},
            "searched": {p: {"low": 0.01, "high": 10.0, "log": True} for p in PARAMETERS[:4]},
        },
        "agent": {"plant": {"name": "first_order"}, "total_steps": 1500, "seed": 0},
        "evaluation": {"horizon": 200, "min_step": 0.05, "x0": [1.0]},
    }
    (out / "tune.json").write_text(json.dumps({"identity": identity, "storage": None}))
    _trials().to_csv(out / "trials.csv", index=False)
    best = {"met": True, "verdict": "met", "trial": 7, "weights": {"K": 8.0}, "metrics": {"Tr": 0.55}}
    best |= {
        "label": "tune-x-t7",
        "run_command": "bench run --plant first_order --controllers td3 --set K=8.0",
    }
    (out / "best.json").write_text(json.dumps(best))
    pd.DataFrame({"parameter": ["K", "lambda1"], "importance": [0.7, 0.3]}).to_csv(
        out / "importances.csv", index=False
    )
    run(resolve("first_order", "lqr,pid", steps=200), out / "best-run", command="bench run (test)")
    written = reports.render_tune(out)
    return out, written


def test_the_report_names_the_hand_computed_front_and_the_cumulative_best(folder):
    out, written = folder
    assert {p.name for p in written} >= {
        "history.png",
        "front.png",
        "importances.png",
        "best-output.png",
        "best-response.png",
    }
    tune = read_tune(out)
    assert pareto_front(tune) == FRONT
    markdown = (out / "report.md").read_text()
    assert f"trials {', '.join(map(str, FRONT))}." in markdown
    done = _trials().query("state == 'COMPLETE'")
    ce = np.where(done["violation"] == 0, done["CE_abs"], np.inf)
    expected = np.minimum.accumulate(ce)
    np.testing.assert_array_equal(history(tune)["best"], np.where(np.isinf(expected), np.nan, expected))
    # best-run/'s classical controllers are their defaults at the agent's K, and named so, never bare
    assert "| lqr, default (from K = 4) |" in markdown and "| pid, default (from K = 4) |" in markdown
    assert "| pid |" not in markdown and "| lqr |" not in markdown


def test_the_html_is_self_contained(folder):
    out, _ = folder
    html = (out / "report.html").read_text()
    links = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", html)
    assert links and all(link.startswith(("data:", "#")) for link in links)
    assert "<script>" in html and "Pareto front" in html


def test_a_damaged_trials_csv_is_refused_by_name(folder, tmp_path):
    out, _ = folder
    for name in ("tune.json", "best.json"):
        (tmp_path / name).write_text((out / name).read_text())
    text = (out / "trials.csv").read_text()
    (tmp_path / "trials.csv").write_text(text[: len(text) // 2].rsplit("\n", 1)[0] + "\n1,2\n")
    with pytest.raises(reports.ReportError, match=r"trials\.csv"):
        reports.render_tune(tmp_path)
    assert not (tmp_path / "report.html").exists()


def test_a_tiny_real_tune_writes_its_report_importances_and_best_run(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["tune", "--plant", "first_order", "--spec", SPEC, "--budget", "4", "--batch", "2"]
    argv += ["--steps", "1500", "--set", "learning_starts=200", "--out", str(out)]
    argv += ["--store", str(tmp_path / "store"), "--no-progress"]
    assert main(argv) == 0
    for name in ("report.md", "report.html", "trials.csv", "best.json", "best-run/metrics.csv"):
        assert (out / name).is_file(), name
    assert (out / "importances.csv").is_file() or (out / "importances.txt").read_text().strip()
    controllers = pd.read_csv(out / "best-run" / "metrics.csv")["controller"].tolist()
    assert controllers == ["td3", "pid", "place", "lqr", "mpc"]
    assert reports.is_tune(out)
    assert main(["report", str(out)]) == 0
