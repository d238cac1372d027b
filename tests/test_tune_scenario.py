"""``bench tune --scenario``: a tiny real tune on four episodes of ``mismatch`` writes its outputs, and
its success fractions, means and quantile margins are those that ``bench robust`` of the stored agent
on the same episodes gives (a second method); resuming with another scenario or fraction is refused;
the quantile rule on a hand-made table; bad input exits 2 before anything is written."""

from __future__ import annotations

import json
import math
import shlex
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.cli import main
from bench.core.spec import SETTLED, parse_spec
from bench.tune import BEST_FILE, TRIALS_FILE, TUNE_FILE, resolve_tune, tune
from bench.tune.scenario import SUCCESS, judge_episodes, quantile_margin, required_count, scenario_margins
from common.errors import ConfigError
from common.limits import MAX_EPISODES

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
SCENARIO = {"scenario": "mismatch", "episodes": 4, "fraction": 0.75}
"""Four episodes, three of which must meet the spec: ceil(0.75 x 4) = 3, exactly, so numpy's
``inverted_cdf`` quantile is an independent check of the margins."""
ROOT = Path(__file__).parents[1]


def _run(tmp, budget, **kw):
    args = {"spec": SPEC, "batch": 2, "seed": 3, "out": tmp / "out", "store": tmp / "store", **TINY}
    return tune("first_order", budget=budget, **(args | SCENARIO | kw))


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune-scenario")
    result = _run(tmp, 2)
    return tmp, result, pd.read_csv(tmp / "out" / TRIALS_FILE)


def test_a_scenario_tune_writes_its_columns_record_and_report(tuned):
    tmp, result, trials = tuned
    assert result.new == 2 and set(trials["state"]) == {"COMPLETE"}
    assert {"success_fraction", "episodes_judged", f"margin_{SUCCESS}", f"margin_{SETTLED}"} <= set(trials)
    assert (trials["episodes_judged"] == 4).all()  # first_order's steps are all judged
    for row in trials.to_dict("records"):  # feasible is exactly "at least 3 of 4 meet the spec"
        assert row["feasible"] == (row["success_fraction"] >= 0.75)
        assert row[f"margin_{SUCCESS}"] == pytest.approx((3 - 4 * row["success_fraction"]) / 4)
    best = json.loads((tmp / "out" / BEST_FILE).read_text())
    assert (best["scenario"], best["episodes"], best["fraction"], best["episodes_seed"]) == (
        "mismatch",
        4,
        0.75,
        3,
    )
    row = trials.set_index("number").loc[best["trial"]]
    assert best["success"] == row["success_fraction"]
    identity = json.loads((tmp / "out" / TUNE_FILE).read_text())["identity"]["evaluation"]
    assert identity["scenario"]["name"] == "mismatch" and identity["episodes"] == 4
    report = (tmp / "out" / "report.md").read_text()
    assert "4 episodes of the scenario mismatch" in report and "success_fraction" in report
    # best-robust/: best.json's bench robust, the best agent beside the others on the same episodes
    robust = pd.read_csv(tmp / "out" / "best-robust" / "metrics.csv")
    td3 = robust[(robust["controller"] == "td3") & (robust["scenario"] == "mismatch")]
    assert len(td3) == 4 and td3["success"].mean() == row["success_fraction"]
    assert set(robust["controller"]) == {"td3", "pid", "place", "lqr", "mpc"}
    assert "on the scenario's episodes" in report


def test_success_means_and_margins_are_those_of_bench_robust_of_the_stored_agent(tuned):
    """Second method: ``bench robust`` of the stored agent (loaded from the store, run by the robust
    command's own code path) on the same scenario, episodes and seed."""
    from bench.workflows.robust import resolve_robust, simulate_robust

    tmp, _, trials = tuned
    best = json.loads((tmp / "out" / BEST_FILE).read_text())
    words = shlex.split(best["robust_command"])
    assert words[:2] == ["bench", "robust"]
    option = {words[i]: words[i + 1] for i in range(2, len(words), 2) if words[i] != "--set"}
    sets = [words[i + 1] for i in range(2, len(words), 2) if words[i] == "--set"]
    config = resolve_robust(
        option["--plant"],
        "td3",  # the command's other controllers are not needed here
        scenario=option["--scenario"],
        episodes=option["--episodes"],
        seed=option["--seed"],
        spec=option["--spec"],
        steps=int(option["--steps"]),
        overrides=sets,
    )
    metrics = simulate_robust(config).metrics
    rows = metrics[metrics["scenario"] == "mismatch"]
    assert len(rows) == 4
    expected = trials.set_index("number").loc[best["trial"]]
    assert rows["success"].mean() == expected["success_fraction"]
    for metric in ("Tr", "Ts", "SSE", "CE_abs", "IAE"):
        assert rows[metric].mean() == pytest.approx(expected[metric], rel=1e-12)
    spec = parse_spec(SPEC)
    records = rows.to_dict("records")
    for record in records:
        record["notes"] = record["notes"] if isinstance(record["notes"], str) else ""
    per_episode = [spec.margins(r) for r in records]
    for name in (SETTLED, *(str(c) for c in spec.constraints)):
        quantile = np.quantile([m[name] for m in per_episode], 0.75, method="inverted_cdf")
        assert expected[f"margin_{name}"] == pytest.approx(float(quantile), rel=1e-12, abs=1e-15)


def test_resuming_with_another_scenario_or_fraction_is_refused(tuned, tmp_path):
    tmp, _, _ = tuned
    for change in ({"scenario": "sensor-noise"}, {"fraction": 0.5}, {"episodes": 5}):
        with pytest.raises(ConfigError, match="created for another tune: evaluation"):
            _run(tmp, 4, **change)
    with pytest.raises(ConfigError, match="created for another tune"):  # nor as a nominal tune
        tune("first_order", SPEC, budget=4, batch=2, seed=3, out=tmp / "out", store=tmp / "store", **TINY)


def test_the_shipped_nominal_tune_keeps_its_identity(tmp_path):
    """A nominal tune's identity is unchanged by the scenario fields: the shipped comparison's TD3
    tune (3 seeds, the default fraction) resumes."""
    shipped = ROOT / "results" / "tune" / "first_order" / "td3"
    (tmp_path / "out").mkdir()
    shutil.copy(shipped / TUNE_FILE, tmp_path / "out" / TUNE_FILE)
    plan = resolve_tune(
        "first_order",
        "Tr<=0.35,O<=2,SSE<=0.5",
        budget=32,
        batch=16,
        seeds=3,
        out=tmp_path / "out",
        store=tmp_path / "s",
    )
    assert plan.identity() == json.loads((shipped / TUNE_FILE).read_text())["identity"]


def _row(tr, sse, ts=1.0, notes=""):
    return {"Tr": tr, "Ts": ts, "O": 0.0, "SSE": sse, "notes": notes}


def test_quantile_rule_on_a_hand_made_table():
    assert [required_count(f, n) for f, n in ((0.7, 10), (0.9, 20), (0.9, 15), (1.0, 7), (0.01, 3))] == [
        7,
        18,
        14,
        7,
        1,
    ]
    assert quantile_margin([0.3, -0.5, 0.1, -0.2, 0.0], 0.6) == 0.0  # 3rd smallest of 5
    assert quantile_margin([], 0.5) == math.inf
    spec = parse_spec("Tr<=1,SSE<=2")
    # Tr margins (Tr - 1) / 1: -0.5, 0.2, -0.1, -0.3, -0.8; SSE margins (SSE - 2) / 2: -0.5, -1, 0.5, -0.25, 1
    rows = [_row(0.5, 1.0), _row(1.2, 0.0), _row(0.9, 3.0), _row(0.7, 1.5), _row(0.2, 4.0)]
    # F = 0.6 of 5: 3 must succeed; the successes are rows 0 and 3 only
    margins = scenario_margins(spec, rows, 0.6)
    assert margins == {
        SETTLED: 0.0,
        "Tr<=1": pytest.approx(-0.3),  # sorted -0.8, -0.5, -0.3, -0.1, 0.2: 3rd
        "SSE<=2": pytest.approx(-0.25),  # sorted -1, -0.5, -0.25, 0.5, 1: 3rd
        SUCCESS: pytest.approx((3 - 2) / 5),
    }
    # every quantile <= 0 and yet infeasible: the success constraint is what makes it exact
    assert max(v for k, v in margins.items() if k != SUCCESS) <= 0 < margins[SUCCESS]
    # a row not judged is left out of n; an unsettled one fails
    small = _row(math.nan, math.nan, math.nan, "step 0.001 is below the minimum step size 0.05")
    unsettled = _row(0.5, 1.0, math.nan, "not settled within the horizon")
    judged = judge_episodes(spec, [rows[0], small, unsettled, rows[3]], 0.6, ("Tr", "SSE"))
    assert (judged.judged, judged.success, judged.verdicts) == (3, 2 / 3, (1.0, None, 0.0, 1.0))
    assert judged.metrics["Tr"] == pytest.approx((0.5 + 0.5 + 0.7) / 3)
    assert judged.margins[SETTLED] == 0.0 and judged.margins[SUCCESS] == 0.0  # ceil(0.6 x 3) = 2 of 3
    none = judge_episodes(spec, [small], 0.6, ("Tr",))
    assert none.judged == 0 and math.isnan(none.success) and all(v == math.inf for v in none.margins.values())


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            {"scenario": "no-such"},
            "unknown scenario 'no-such'; valid: combined, load-random, load-step, mismatch",
        ),
        ({"episodes": 0}, "--episodes must be an integer in"),
        ({"episodes": MAX_EPISODES + 1}, "--episodes"),
        ({"fraction": 0}, "--fraction must be a finite number in"),
        ({"fraction": 1.5}, "--fraction"),
        ({"fraction": "most"}, "--fraction"),
        ({"scenario": None}, "apply to a tune with --scenario"),
        ({"train_scenario": "no-such"}, "unknown scenario"),
    ],
)
def test_bad_scenario_input_is_refused_before_anything_is_written(tmp_path, change, message):
    args = {
        "plant": "first_order",
        "spec": SPEC,
        "budget": 2,
        "out": tmp_path / "out",
        "store": tmp_path / "s",
    }
    with pytest.raises(ConfigError, match=message):
        tune(**(args | TINY | SCENARIO | change))
    assert not (tmp_path / "out").exists()


def test_bad_scenario_input_exits_2(tmp_path, capsys):
    argv = ["tune", "--plant", "first_order", "--spec", SPEC, "--out", str(tmp_path / "out")]
    assert main([*argv, "--scenario", "no-such"]) == 2
    assert main([*argv, "--scenario", "mismatch", "--fraction", "0"]) == 2
    assert "valid: combined" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_train_scenario_trains_the_candidates_under_it(tmp_path):
    """``--train-scenario``: the candidates' configuration (and so the tune's identity) carries the
    training scenario, as ``bench train --scenario`` records it; without it the nominal plant."""
    from controllers.td3.agent import scenario_field
    from scenarios.library import load_scenario

    args = {"budget": 2, "out": tmp_path / "out", "store": tmp_path / "s", **TINY}
    plan = resolve_tune("first_order", SPEC, train_scenario="mismatch", **(args | SCENARIO))
    assert plan.template.scenario == scenario_field(load_scenario("mismatch"), "first_order")
    assert (
        plan.candidate({"K": 1, "lambda1": 0, "lambda2": 0, "w1": 1, "w2": 0}).scenario["name"] == "mismatch"
    )
    nominal = resolve_tune("first_order", SPEC, **(args | SCENARIO))
    assert nominal.template.scenario is None
    assert nominal.identity()["agent"] != plan.identity()["agent"]
    assert nominal.identity()["evaluation"] == plan.identity()["evaluation"]
