"""``bench tune --seeds N``: a tiny real tune of two candidates on two seeds trains them as one
population of four agents with distinct recorded seeds; its feasibility is the fraction rule over the
per-seed verdicts, its objective the mean of the per-seed efforts, its margins numpy's quantiles of the
per-seed margins; every seed's agent is stored and runs to its recorded metrics; a resume with the
same N trains nothing and one with another N is refused; bad input exits 2 with nothing written."""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest

import bench.tune.run
import controllers.td3.population
from bench.cli import main
from bench.core.spec import SETTLED, parse_spec
from bench.tune import BEST_FILE, TRIALS_FILE, TUNE_FILE, resolve_tune, tune
from bench.tune.judge import RESULT_METRICS, Judge
from bench.tune.scenario import SUCCESS, required_count
from bench.tune.seeds import MAX_SEEDS, pool
from bench.tune.storage import storage_url
from bench.tune.study import STUDY_NAME
from common.errors import ConfigError
from common.limits import MAX_POPULATION, MAX_SEED
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import parse_label

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
"""As tests/test_tune.py: 500 random steps, then 500 gradient steps per agent."""
SEEDS = (4, 5)
ROOT = Path(__file__).parents[1]


def _run(tmp, budget, **kw):
    args = {"spec": SPEC, "batch": 2, "seed": SEEDS[0], "seeds": len(SEEDS), "out": tmp / "out"}
    return tune("first_order", budget=budget, **(args | {"store": tmp / "store", **TINY} | kw))


def _complete(out):
    study = optuna.load_study(study_name=STUDY_NAME, storage=storage_url(None, out))
    return [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    """One batch of 2 candidates on the seeds 4 and 5, the populations it trained recorded."""
    tmp = tmp_path_factory.mktemp("tune-seeds")
    real, populations = controllers.td3.population.train_population, []

    def recorded(configs, **kwargs):
        populations.append(list(configs))
        return real(configs, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(controllers.td3.population, "train_population", recorded)
        result = _run(tmp, 2)
    return tmp, result, populations, pd.read_csv(tmp / "out" / TRIALS_FILE)


def test_each_candidate_is_trained_on_every_seed_in_one_population(tuned):
    tmp, result, populations, trials = tuned
    assert result.new == 2 and set(trials["state"]) == {"COMPLETE"}
    (population,) = populations
    assert [c.seed for c in population] == [4, 5, 4, 5]  # candidate-major
    assert population[0].reward == population[1].reward != population[2].reward
    assert len({c.hash() for c in population}) == 4
    for t in _complete(tmp / "out"):
        assert t.user_attrs["seeds"] == list(SEEDS)
        hashes = [r["agent_hash"] for r in t.user_attrs["per_seed"]]
        assert [r["seed"] for r in t.user_attrs["per_seed"]] == list(SEEDS)
        assert hashes == [c.hash() for c in population[2 * t.number : 2 * t.number + 2]]
        assert t.user_attrs["agent_hash"] == hashes[0]
    identity = json.loads((tmp / "out" / TUNE_FILE).read_text())["identity"]
    assert identity["seeds"] == list(SEEDS) and identity["fraction"] == 0.9
    assert identity["agent"]["seed"] == SEEDS[0]


def test_feasibility_objective_and_margins_follow_from_the_per_seed_results(tuned):
    tmp, _, _, trials = tuned
    spec = parse_spec(SPEC)
    required = math.ceil(0.9 * len(SEEDS))  # 2 of 2
    values = {t.number: t.value for t in _complete(tmp / "out")}
    per_seed = {t.number: t.user_attrs["per_seed"] for t in _complete(tmp / "out")}
    for row in trials.to_dict("records"):
        verdicts = [row[f"met_seed{s}"] for s in SEEDS]
        assert row["seeds_met"] == sum(verdicts)
        assert row["feasible"] == (sum(verdicts) >= required)
        efforts = [row[f"CE_abs_seed{s}"] for s in SEEDS]
        assert values[row["number"]] == pytest.approx(np.mean(efforts), rel=1e-12)
        assert row["CE_abs"] == pytest.approx(np.mean(efforts), rel=1e-12)
        assert row["CE_abs_min"] == min(efforts) and row["CE_abs_max"] == max(efforts)
        assert row["CE_abs_sd"] == pytest.approx(abs(efforts[0] - efforts[1]) / math.sqrt(2), rel=1e-12)
        # each seed's verdict and margins again from its recorded metrics, by the spec itself
        margins = []
        for record, verdict in zip(per_seed[row["number"]], verdicts, strict=True):
            metrics = record["metrics"] | {"notes": record["metrics"]["notes"] or ""}
            assert spec.judge(metrics)[0] is bool(verdict)
            margins.append(spec.margins(metrics))
        for name in (SETTLED, *(str(c) for c in spec.constraints)):
            quantile = np.quantile([m[name] for m in margins], 0.9, method="inverted_cdf")
            assert row[f"margin_{name}"] == pytest.approx(float(quantile), rel=1e-12, abs=1e-15)
        assert row[f"margin_{SUCCESS}"] == (required - sum(verdicts)) / len(SEEDS)


def test_every_seeds_agent_of_the_best_is_stored_and_runs_to_its_metrics(tuned):
    from bench.core.config import resolve
    from bench.core.runner import run

    tmp, _, _, trials = tuned
    best = json.loads((tmp / "out" / BEST_FILE).read_text())
    assert best["seeds"] == list(SEEDS) and best["fraction"] == 0.9
    assert best["seeds_met"] == trials.set_index("number").loc[best["trial"], "seeds_met"]
    assert [parse_label("first_order", label).seed for label in best["labels"]] == list(SEEDS)
    assert best["label"] == best["labels"][0]
    store = ModelStore(tmp / "store")
    for record, label in zip(best["per_seed"], best["labels"], strict=True):
        assert record["label"] == label and label.endswith(f"/population-seed{record['seed']}-steps1000")
        assert store.verify(parse_label("first_order", label))["agent_hash"] == record["agent_hash"]
    record = best["per_seed"][1]  # the second seed's agent, through its own bench run
    words = shlex.split(record["run_command"])
    sets = [words[i + 1] for i, word in enumerate(words) if word == "--set"]
    steps = int(words[words.index("--steps") + 1])
    row = run(resolve("first_order", "td3", steps=steps, overrides=sets)).metrics.iloc[0]
    for metric in ("Tr", "Ts", "SSE", "CE_abs", "IAE"):
        assert row[metric] == pytest.approx(record["metrics"][metric], rel=1e-12)
    report = (tmp / "out" / "report.md").read_text()
    assert "training seeds 4,5" in report and "of 2 agents meet the spec alone" in report
    assert f"| {int(best['seeds_met'])} of 2 |" in report


def test_a_resume_with_the_same_seeds_trains_nothing_and_with_others_is_refused(tuned, monkeypatch):
    tmp, _, _, before = tuned
    monkeypatch.setattr(bench.tune.run, "finish", lambda *a: None)
    assert _run(tmp, 2).new == 0
    pd.testing.assert_frame_equal(pd.read_csv(tmp / "out" / TRIALS_FILE), before)
    for seeds in (1, 3):
        with pytest.raises(ConfigError, match=r"created for another tune: .*seeds \(stored: \[4, 5\]"):
            _run(tmp, 4, seeds=seeds)
    assert len(_complete(tmp / "out")) == 2


def test_pool_on_a_hand_made_table():
    """Three seeds' nominal rows, 0.6 of 3 (2) required: the margins are the 2nd smallest."""
    from plants import make_plant

    spec = parse_spec("Tr<=1,SSE<=2")
    judge = Judge(make_plant("first_order"), spec, horizon=1000, min_step=0.05)
    base = dict.fromkeys(RESULT_METRICS, 0.0) | {"Ts": 1.0, "notes": ""}
    rows = [
        base | {"Tr": 0.5, "SSE": 1.0, "CE_abs": 2.0},  # met
        base | {"Tr": 1.2, "SSE": 0.0, "CE_abs": 4.0},  # Tr fails
        base | {"Tr": 0.9, "SSE": 3.0, "CE_abs": 9.0},  # SSE fails
    ]
    found = pool(judge, (0, 1, 2), [[r] for r in rows], 0.6)
    assert found.margins == {
        SETTLED: 0.0,
        "Tr<=1": pytest.approx(-0.1),  # -0.5, 0.2, -0.1 sorted: -0.5, -0.1, 0.2
        "SSE<=2": pytest.approx(-0.5),  # -0.5, -1, 0.5 sorted: -1, -0.5, 0.5
        SUCCESS: pytest.approx((2 - 1) / 3),
    }
    assert found.value == pytest.approx(5.0) and found.scenario is None
    assert "1 of 3 judged seeds meet the spec; seed 1: Tr" in found.metrics["notes"]
    assert pool(judge, (0, 1), [[rows[0]], [rows[0]]], 0.9).margins[SUCCESS] == 0.0
    assert required_count(0.9, 3) == 3  # the default asks every one of 3 seeds


def test_fraction_applies_to_the_seeds_of_a_nominal_tune(tmp_path):
    args = {"budget": 2, "out": tmp_path / "out", "store": tmp_path / "s", **TINY}
    plan = resolve_tune("first_order", SPEC, seeds=3, fraction=0.6, seed=7, **args)
    assert plan.training_seeds == (7, 8, 9) and plan.fraction == 0.6
    assert plan.identity()["seeds"] == [7, 8, 9] and plan.identity()["fraction"] == 0.6
    assert [c.seed for c in plan.candidates({"K": 1, "lambda1": 0, "lambda2": 0, "w1": 1, "w2": 0})] == [
        7,
        8,
        9,
    ]
    one = resolve_tune("first_order", SPEC, **args)
    assert "seeds" not in one.identity() and "fraction" not in one.identity()
    scenario = resolve_tune(
        "first_order", SPEC, seeds=2, scenario="mismatch", episodes=3, fraction=0.5, **args
    )
    assert scenario.fraction == 0.5 and "fraction" not in scenario.identity()
    assert scenario.identity()["evaluation"]["fraction"] == 0.5
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"seeds": 0}, rf"--seeds must be an integer in \[1, {MAX_SEEDS}\], got 0"),
        ({"seeds": MAX_SEEDS + 1}, "--seeds"),
        ({"seeds": "two"}, "--seeds"),
        ({"seeds": 2, "seed": MAX_SEED}, f"trains the seeds {MAX_SEED} to {MAX_SEED + 1}"),
        (
            {"seeds": 2, "batch": MAX_POPULATION},
            f"--batch {MAX_POPULATION} with --seeds 2 trains {2 * MAX_POPULATION} agents in one population, "
            f"more than {MAX_POPULATION}",
        ),
        ({"seeds": 1, "fraction": 0.5}, "--fraction also to one with --seeds 2 or more"),
        ({"seeds": 2, "episodes": 3}, "apply to a tune with --scenario"),
        ({"seeds": 2, "fraction": 0}, "--fraction must be a finite number in"),
    ],
)
def test_bad_seeds_input_is_refused_before_anything_is_written(tmp_path, change, message):
    args = {"spec": SPEC, "budget": 2, "out": tmp_path / "out", "store": tmp_path / "s", **TINY}
    with pytest.raises(ConfigError, match=message):
        tune("first_order", **(args | change))
    assert not (tmp_path / "out").exists()


def test_seeds_0_on_the_command_line_exits_2_with_nothing_written(tmp_path, capsys):
    argv = ["tune", "--plant", "first_order", "--spec", SPEC, "--out", str(tmp_path / "out")]
    argv += ["--store", str(tmp_path / "s"), "--steps", "1000", "--set", "learning_starts=500"]
    done = subprocess.run(
        [sys.executable, "-m", "bench.cli", *argv, "--seeds", "0"], capture_output=True, text=True, cwd=ROOT
    )
    assert done.returncode == 2 and "--seeds must be an integer in [1, 16], got 0" in done.stderr
    assert main([*argv, "--seeds", "2", "--batch", str(MAX_POPULATION)]) == 2
    assert main([*argv, "--fraction", "0.5"]) == 2  # one seed, no scenario: no fraction to take
    assert main([*argv, "--controllers", "td3,place", "--seeds", "17"]) == 2  # a comparison's too
    err = capsys.readouterr().err
    assert err.count("\n") == 3 and "--seeds must be an integer in [1, 16], got 17" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "s").exists()


def test_a_scenario_tune_of_two_seeds_pools_their_episodes(tmp_path, monkeypatch):
    """One candidate, 2 seeds x 3 episodes of mismatch, 0.5 of the 6 runs (3) required."""
    monkeypatch.setattr(bench.tune.run, "finish", lambda *a: None)
    scenario = {"scenario": "mismatch", "episodes": 3, "fraction": 0.5}
    _run(tmp_path, 1, **scenario)
    (row,) = pd.read_csv(tmp_path / "out" / TRIALS_FILE).to_dict("records")
    (trial,) = _complete(tmp_path / "out")
    assert row["episodes_judged"] == 6 and len(trial.user_attrs["scenario"]["verdicts"]) == 6
    successes = [r["success"] * r["judged"] for r in trial.user_attrs["per_seed"]]
    assert [r["judged"] for r in trial.user_attrs["per_seed"]] == [3, 3]
    assert [row[f"success_seed{s}"] for s in SEEDS] == [r["success"] for r in trial.user_attrs["per_seed"]]
    assert row["success_fraction"] == pytest.approx(sum(successes) / 6, rel=1e-12)
    assert row["feasible"] == (sum(successes) >= 3)
    assert row[f"margin_{SUCCESS}"] == pytest.approx((3 - sum(successes)) / 6)
    # the pooled mean effort is the mean of the seeds' means (as many episodes each)
    efforts = [row[f"CE_abs_seed{s}"] for s in SEEDS]
    assert trial.value == pytest.approx(np.mean(efforts), rel=1e-12)
    best = json.loads((tmp_path / "out" / BEST_FILE).read_text())
    assert best["seeds"] == list(SEEDS) and best["fraction"] == 0.5 and best["episodes_judged"] == 6
    assert "judged runs (seed, episode) of mismatch (2 training seeds x 3 episodes)" in best["verdict"]
