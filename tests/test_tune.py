"""``bench tune``: a tiny real tune on first_order (two batches of two candidates, 1000 training steps
each) writes its outputs, resumes from its storage without re-running finished trials, asks again a
candidate whose trial was interrupted, refuses another tune's study, and refuses bad input."""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

import optuna
import pandas as pd
import pytest

from bench import tune_cli, tune_loop
from bench.spec import SETTLED, parse_spec
from bench.tune import BEST_FILE, MAX_BUDGET, TRIALS_FILE, TUNE_FILE, tune
from bench.tune_storage import DB_FILE, storage_url
from bench.tune_study import STUDY_NAME
from common.errors import ConfigError
from common.limits import MAX_POPULATION
from controllers.td3.store import ModelStore, parse_label

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
"""A candidate's training: 500 random steps, then 500 gradient steps (about 1 s for a batch of 2)."""


def _run(tmp, budget, **kw):
    args = {"spec": SPEC, "batch": 2, "seed": 0, "out": tmp / "out", "store": tmp / "store", **TINY} | kw
    return tune("first_order", budget=budget, **args)


def _study(out):
    return optuna.load_study(study_name=STUDY_NAME, storage=storage_url(None, out))


def _complete(out):
    return [t for t in _study(out).trials if t.state == optuna.trial.TrialState.COMPLETE]


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    first = _run(tmp, 4)
    return tmp, first, pd.read_csv(tmp / "out" / TRIALS_FILE, keep_default_na=True)


def test_tiny_tune_writes_trials_whose_feasible_column_is_the_spec_on_their_metrics(tuned):
    _, result, trials = tuned
    assert result.new == 4 and len(trials) == 4
    assert trials["number"].tolist() == [0, 1, 2, 3] and set(trials["state"]) == {"COMPLETE"}
    spec = parse_spec(SPEC)
    for row in trials.to_dict("records"):
        row["notes"] = "" if not isinstance(row["notes"], str) else row["notes"]
        margins = spec.margins(row)
        assert row["feasible"] == all(m <= 0 for m in margins.values())
        assert row[f"margin_{SETTLED}"] == margins[SETTLED]
        for name in ("K", "lambda1", "lambda2", "w1", "w2"):
            assert row[name] >= 0
    assert trials["K"].nunique() == 4  # four distinct candidates


def test_best_json_names_the_best_candidate_and_its_stored_agent(tuned):
    tmp, _, trials = tuned
    best = json.loads((tmp / "out" / BEST_FILE).read_text())
    feasible = trials[trials["feasible"]]
    if len(feasible):
        assert best["met"] is True
        assert best["trial"] == int(feasible.loc[feasible["CE_abs"].idxmin(), "number"])
    else:
        assert best["met"] is False and best["verdict"].startswith("not met")
        assert best["trial"] == int(trials.loc[trials["violation"].idxmin(), "number"])
    key = parse_label("first_order", best["label"])
    meta = ModelStore(tmp / "store").verify(key)
    assert meta["agent_hash"] == best["agent_hash"]
    assert meta["agent"]["reward"] == best["weights"]
    assert (tmp / "out" / TUNE_FILE).is_file() and (tmp / "out" / DB_FILE).is_file()


def test_bench_run_of_the_stored_best_agent_gives_the_metrics_of_its_trial(tuned):
    from bench.config import resolve
    from bench.runner import run

    tmp, _, trials = tuned
    best = json.loads((tmp / "out" / BEST_FILE).read_text())
    command = shlex.split(best["run_command"])
    assert command[:3] == ["bench", "run", "--plant"] and f"td3.agent={best['label']}" in command
    sets = [command[i + 1] for i, word in enumerate(command) if word == "--set"]
    steps = int(command[command.index("--steps") + 1])
    row = run(resolve("first_order", "td3", steps=steps, overrides=sets)).metrics.iloc[0]
    expected = trials.set_index("number").loc[best["trial"]]
    for metric in ("Tr", "Ts", "O", "SSE", "CE_abs", "IAE"):
        assert row[metric] == pytest.approx(expected[metric], rel=1e-12, nan_ok=True)


def test_rerun_with_a_larger_budget_runs_only_the_new_trials(tuned):
    tmp, _, before = tuned
    result = _run(tmp, 6)
    assert result.new == 2
    complete = _complete(tmp / "out")
    assert sorted(t.number for t in complete) == [0, 1, 2, 3, 4, 5]
    after = pd.read_csv(tmp / "out" / TRIALS_FILE)
    pd.testing.assert_frame_equal(after.iloc[:4], before)
    # the command line on the finished study trains nothing and reports it
    parser = argparse.ArgumentParser()
    tune_cli.add_parser(parser.add_subparsers(dest="command"))
    argv = ["tune", "--plant", "first_order", "--spec", SPEC, "--budget", "6", "--batch", "2"]
    argv += ["--out", str(tmp / "out"), "--store", str(tmp / "store"), "--steps", "1000"]
    argv += ["--set", "learning_starts=500", "--no-progress"]
    assert tune_cli.run_cli(parser.parse_args(argv), argv) == 0
    assert len(_complete(tmp / "out")) == 6


def test_an_interrupted_batch_is_asked_again(tuned, monkeypatch):
    tmp, _, _ = tuned
    out = tmp / "out"
    done = len(_complete(out))
    study = _study(out)
    orphan = study.ask()  # a trial left running by a killed process
    orphan.suggest_float("K", 0.5, 0.5001, log=True)
    for name, low in (("lambda1", 1e-3), ("lambda2", 1e-3), ("w1", 0.01), ("w2", 1e-5)):
        orphan.suggest_float(name, low, low * 1.0001, log=True)

    def stop(self, n):
        raise KeyboardInterrupt

    monkeypatch.setattr(tune_loop._Bar, "on_steps", stop)
    with pytest.raises(KeyboardInterrupt):
        _run(tmp, done + 1)
    failed = [t for t in _study(out).trials if t.state == optuna.trial.TrialState.FAIL]
    assert [t.params for t in failed] == [orphan.params] * 2  # the orphan, and its interrupted retry
    assert failed[0].number == orphan.number
    monkeypatch.undo()
    _run(tmp, done + 1)
    (retried,) = [t for t in _complete(out) if t.number > orphan.number]
    assert retried.params == orphan.params
    assert retried.user_attrs["weights"]["lambda1"] == 0.0  # drawn in the off decade
    assert len(_complete(out)) == done + 1


def test_another_spec_on_the_same_storage_is_refused(tuned, tmp_path):
    tmp, _, _ = tuned
    with pytest.raises(ConfigError, match="created for another tune: spec"):
        _run(tmp, 8, spec="Tr<=1,SSE<=20")
    # the same storage named for a new folder: refused, and the folder is not created
    url = storage_url(None, tmp / "out")
    with pytest.raises(ConfigError, match="created for another tune"):
        _run(tmp, 8, spec="Tr<=1,SSE<=20", storage=url, out=tmp_path / "other")
    assert not (tmp_path / "other").exists()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"spec": "Tq<=1"}, "valid metrics: Tr, Tr_10_90, Ts, O, SSE"),
        ({"spec": "Tr=<1"}, "operator"),
        ({"budget": 0}, "--budget must be an integer in"),
        ({"budget": MAX_BUDGET + 1}, "--budget"),
        ({"batch": 0}, "--batch must be an integer in"),
        ({"batch": MAX_POPULATION + 1}, "--batch"),
        ({"plant": "no_such_plant"}, "no_such_plant"),
        ({"storage": "study.db"}, "SQLAlchemy database URL"),
        ({"overrides": ["K=1", "lambda1=0", "lambda2=0", "w1=1", "w2=0.001"]}, "nothing to search"),
        ({"overrides": ["gamma2=1"]}, "unknown tune setting 'gamma2'"),
        ({"steps_per_candidate": 100, "overrides": []}, "learns nothing"),
        # 11 x 10 million transitions: more than common.limits.MAX_REPLAY in one population
        ({"batch": 11, "overrides": ["learning_starts=500", "buffer_size=10000000"]}, "replay transitions"),
    ],
)
def test_bad_input_is_refused_before_anything_is_written(tmp_path, change, message):
    args = {"plant": "first_order", "spec": SPEC, "budget": 2, "out": tmp_path / "out"}
    args |= {"store": tmp_path / "store", **TINY} | change
    with pytest.raises(ConfigError, match=message):
        tune(**args)
    assert not (tmp_path / "out").exists()


def test_an_unusable_storage_is_refused_before_anything_is_written(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    for url, message in [
        (f"sqlite:///{tmp_path}/file/study.db", "cannot create the study storage"),
        (f"sqlite:///{tmp_path}/file", "not a SQLite database"),
    ]:
        with pytest.raises(ConfigError, match=message):
            tune(
                "first_order", SPEC, budget=2, storage=url, out=tmp_path / "out", store=tmp_path / "s", **TINY
            )
        assert not (tmp_path / "out").exists()


def test_a_folder_that_is_not_a_tune_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "metrics.csv").write_text("x\n")
    with pytest.raises(ConfigError, match="not a bench tune folder"):
        tune("first_order", SPEC, budget=2, out=tmp_path / "out", store=tmp_path / "store", **TINY)


def test_off_decade_and_pinned_parameters():
    from bench.tune_study import PARAMETERS, SearchSpace

    space = SearchSpace({"K": 4.0, "lambda1": 0.0})
    assert [p.name for p in space.free] == ["lambda2", "w1", "w2"]
    weights = space.weights({"lambda2": 0.005, "w1": 0.5, "w2": 1e-3})
    assert weights == {"K": 4.0, "lambda1": 0.0, "lambda2": 0.0, "w1": 0.5, "w2": 1e-3}
    assert space.weights({"lambda2": 0.1, "w1": 0.5, "w2": 1e-3})["lambda2"] == 0.1
    table = pd.read_csv(Path(__file__).parents[1] / "controllers" / "td3" / "paper_tables.csv")
    for name, p in PARAMETERS.items():  # every value of the paper's tables is in the space
        values = table[name]
        if p.off_below is not None:
            values = values[values > 0]
            assert values.min() >= p.off_below
        assert values.between(p.low, p.high).all() and (values > 0).all()
