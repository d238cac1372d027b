"""``bench tune``: a tiny real tune on first_order (two batches of two candidates, 1000 training steps
each) writes its outputs, resumes from its storage without re-running finished trials, asks again a
candidate whose trial was interrupted, refuses another tune's study, and refuses bad input."""

from __future__ import annotations

import argparse
import io
import json
import re
import shlex
from pathlib import Path

import optuna
import pandas as pd
import pytest

from bench.cli import tune as tune_cli
from bench.core.spec import SETTLED, parse_spec
from bench.tune import BEST_FILE, MAX_BUDGET, TRIALS_FILE, TUNE_FILE, tune, write_outputs
from bench.tune import loop as tune_loop
from bench.tune.storage import DB_FILE, storage_url
from bench.tune.study import STUDY_NAME
from common.errors import ConfigError
from common.limits import MAX_POPULATION, MAX_THREADS
from common.signals import Terminated
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import parse_label
from controllers.td3.store_records import MODEL_FILE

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


def _files(folder):
    """Every file under ``folder``, by its relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def after_batch():
    """``trials.csv`` and ``best.json`` as the tune of :func:`tuned` left them after each batch."""
    return []


@pytest.fixture(scope="module")
def tuned(tmp_path_factory, after_batch):
    """The tiny tune: two batches of two."""
    tmp = tmp_path_factory.mktemp("tune")

    def recorded(plan, study):
        found = write_outputs(plan, study)
        after_batch.append({name: (plan.out / name).read_bytes() for name in (TRIALS_FILE, BEST_FILE)})
        return found

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tune_loop, "write_outputs", recorded)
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


def test_trials_and_best_are_written_after_every_batch_and_the_last_are_the_final_ones(tuned, after_batch):
    tmp, _, _ = tuned
    assert len(after_batch) == 2
    first = pd.read_csv(io.BytesIO(after_batch[0][TRIALS_FILE]))
    assert first["number"].tolist() == [0, 1] and set(first["state"]) == {"COMPLETE"}
    assert json.loads(after_batch[0][BEST_FILE])["candidates"] == 2
    # the finished tune's files (the budget complete: no further write changes them) are the last batch's
    assert after_batch[1] == {name: (tmp / "out" / name).read_bytes() for name in (TRIALS_FILE, BEST_FILE)}


def test_a_tune_stopped_in_its_second_batch_keeps_the_outputs_of_its_first(tmp_path, monkeypatch):
    real, calls = tune_loop.train_and_evaluate, []

    def stopped_second(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise Terminated("signal SIGTERM")  # what SIGTERM raises in bench (common.signals)
        return real(*args, **kwargs)

    monkeypatch.setattr(tune_loop, "train_and_evaluate", stopped_second)
    with pytest.raises(Terminated):
        _run(tmp_path, 4)
    out = tmp_path / "out"
    trials = pd.read_csv(out / TRIALS_FILE)
    assert trials["number"].tolist() == [0, 1] and set(trials["state"]) == {"COMPLETE"}
    best = json.loads((out / BEST_FILE).read_text())
    assert best["candidates"] == 2 and best["trial"] in (0, 1)
    ranked = trials.sort_values(["violation", "CE_abs"], kind="stable")
    assert best["trial"] == int(ranked["number"].iloc[0])
    stored = ModelStore(tmp_path / "store").verify(parse_label("first_order", best["label"]))
    assert (
        stored["agent_hash"]
        == best["agent_hash"]
        == trials.set_index("number").loc[best["trial"], "agent_hash"]
    )
    assert [t.state.name for t in _study(out).trials][:4] == ["COMPLETE"] * 2 + ["FAIL"] * 2


def test_bench_run_of_the_stored_best_agent_gives_the_metrics_of_its_trial(tuned):
    from bench.core.config import resolve
    from bench.core.runner import run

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

    monkeypatch.setattr(tune_loop.TuneBar, "on_steps", stop)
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


@pytest.mark.parametrize(
    ("more", "store", "state"),
    [(0, "empty", "missing"), (2, "empty", "missing"), (0, "damaged", "damaged")],
    ids=["finished", "resumed", "damaged"],
)
def test_a_resume_with_a_store_without_the_tunes_agents_exits_2_and_changes_nothing(
    tuned, tmp_path, capsys, more, store, state
):
    import shutil

    from bench.cli import main

    tmp, _, _ = tuned
    out = tmp / "out"
    other = tmp_path / store
    if store == "damaged":  # the tune's store, its best agent's model cut short
        shutil.copytree(tmp / "store", other)
        key = parse_label("first_order", json.loads((out / BEST_FILE).read_text())["label"])
        model = ModelStore(other).directory(key) / MODEL_FILE
        model.write_bytes(model.read_bytes()[:100])
    before, stored = _files(out), other.exists() and _files(other)
    budget = len(_complete(out)) + more
    argv = ["tune", "--plant", "first_order", "--spec", SPEC, "--budget", str(budget), "--batch", "2"]
    argv += ["--out", str(out), "--store", str(other), "--steps", "1000"]
    argv += ["--set", "learning_starts=500", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"the model store {other} does not hold the agents" in err
    assert f", {state})" in err and "best.json says" in err
    assert _files(out) == before  # every file's bytes, the study's included, and no new file
    assert (other.exists() and _files(other)) == stored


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
        ({"threads": 0}, re.escape(f"--threads must be an integer in [1, {MAX_THREADS}], got 0")),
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
    from bench.tune.study import PARAMETERS, SearchSpace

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
