"""Design tunes (:mod:`bench.tune.designs`): the same trials whichever way they are computed and stored.

A batch is asked and told on an in-memory draft of the study and written to the storage once per
trial, and its points are judged here or on worker processes; none of that may change a trial. The
seeded sampler asks the same points of the same history, so two tunes of one plan are compared row by
row. The tunes are small (8 trials of ``place`` on ``first_order``, batches of 4): seconds each.
"""

from __future__ import annotations

import math

import optuna
import pandas as pd
import pytest
from optuna.trial import TrialState

import bench.tune.designer
from bench.tune.compare import COMPARISON_FILE, resolve_comparison
from bench.tune.design_outputs import RECORD_KEY, best_record, trials_table
from bench.tune.designs import DesignPlan, run_design_tune
from bench.tune.study import MARGIN_CAP
from common import stored
from common.atomic import make_directories, write_json

SPEC = "Tr<=0.35,O<=2,SSE<=0.5"
BUDGET, BATCH = 8, 4


def _plan(tmp_path, name: str = "out", controller: str = "place", budget: int = BUDGET) -> DesignPlan:
    out = tmp_path / name
    plan = resolve_comparison("first_order", SPEC, controller, budget=budget, batch=BATCH, out=out)
    make_directories(out)
    if not (out / COMPARISON_FILE).exists():
        write_json(out / COMPARISON_FILE, plan.record())
    return plan.designs[0]


def _stored_study(plan: DesignPlan) -> optuna.Study:
    return optuna.load_study(study_name=plan.study_name, storage=plan.storage)


@pytest.fixture(scope="module")
def sequential(tmp_path_factory):
    plan = _plan(tmp_path_factory.mktemp("sequential"))
    return plan, run_design_tune(plan, workers=1)


def test_a_tune_on_two_workers_gives_the_trials_of_one_process(sequential, tmp_path):
    plan, alone = sequential
    parallel = run_design_tune(_plan(tmp_path), workers=2)
    assert len(alone.trials) == BUDGET and alone.new == parallel.new == BUDGET
    pd.testing.assert_frame_equal(parallel.trials, alone.trials)
    assert (tmp_path / "out" / "place" / "trials.csv").read_bytes() == (plan.out / "trials.csv").read_bytes()
    assert parallel.best is not None and parallel.best == alone.best


def test_the_first_trial_is_the_default_design_and_every_point_is_judged_as_alone(sequential):
    plan, result = sequential
    trials = _stored_study(plan).get_trials(deepcopy=False)
    assert plan.space.default is not None and trials[0].params == dict(plan.space.default)
    for t, (_, row) in zip(trials, result.trials.iterrows(), strict=True):
        evaluation = plan.evaluate(t.params)  # what one evaluation of the point gives, outside any tune
        assert row["CE_abs"] == pytest.approx(evaluation.metrics["CE_abs"], rel=0, abs=0, nan_ok=True)
        assert row["feasible"] == (sum(max(m, 0) for m in evaluation.margins.values()) == 0)


def test_the_storage_holds_finished_trials_with_one_record_and_their_constraints(sequential):
    plan, result = sequential
    trials = _stored_study(plan).get_trials(deepcopy=False)
    assert [t.state for t in trials] == [TrialState.COMPLETE] * BUDGET  # nothing running or enqueued
    for t in trials:
        assert set(t.user_attrs) == {RECORD_KEY}
        margins = t.user_attrs[RECORD_KEY]["margins"]
        # what TPE reads: the capped margins, in order (Optuna's list of constraints, one row)
        assert list(t.constraints.values()) == [min(float(m), MARGIN_CAP) for m in margins.values()]
    best = stored.read_json(plan.out / "best.json", what="best")
    assert best == result.best and best["candidates"] == BUDGET


def test_a_resumed_tune_runs_only_the_new_trials_and_keeps_the_old(sequential, tmp_path):
    _, result = sequential
    run_design_tune(_plan(tmp_path, budget=BUDGET), workers=1)
    more = run_design_tune(_plan(tmp_path, budget=BUDGET + BATCH + 2), workers=2)
    assert more.new == BATCH + 2 and len(more.trials) == BUDGET + BATCH + 2
    pd.testing.assert_frame_equal(more.trials.iloc[:BUDGET], result.trials)


def test_an_interrupted_batch_leaves_the_study_as_its_last_written_batch(tmp_path, monkeypatch):
    plan = _plan(tmp_path)
    calls = {"n": 0}
    evaluate = bench.tune.designer.Designer.evaluate

    def stopping(self, space, point, loops=None):
        calls["n"] += 1
        if calls["n"] == BATCH + 2:  # in the second batch
            raise KeyboardInterrupt
        return evaluate(self, space, point, loops)

    monkeypatch.setattr(bench.tune.designer.Designer, "evaluate", stopping)
    with pytest.raises(KeyboardInterrupt):
        run_design_tune(plan, workers=1)
    states = [t.state for t in _stored_study(plan).get_trials(deepcopy=False)]
    assert states == [TrialState.COMPLETE] * BATCH  # the first batch, nothing of the second
    monkeypatch.setattr(bench.tune.designer.Designer, "evaluate", evaluate)
    again = run_design_tune(_plan(tmp_path), workers=1)
    assert again.new == BUDGET - BATCH and (again.trials["state"] == "COMPLETE").all()


def test_a_point_an_earlier_driver_left_enqueued_is_asked_again(sequential, tmp_path):
    """An earlier version enqueued in the storage (the default, and the points of a failed batch)."""
    plan = _plan(tmp_path)
    run_design_tune(plan, workers=1)
    point = {"rate": 3.25}
    _stored_study(plan).enqueue_trial(point)
    again = run_design_tune(_plan(tmp_path, budget=BUDGET + 1), workers=1)
    assert again.new == 1
    last = again.trials.iloc[-1]
    assert last["state"] == "COMPLETE" and last["rate"] == point["rate"]
    states = [t.state for t in _stored_study(plan).get_trials(deepcopy=False)]
    assert TrialState.WAITING not in states and states.count(TrialState.FAIL) == 1


def test_a_study_that_kept_each_entry_as_an_attribute_of_its_own_is_read_alike(sequential):
    """The layout before :data:`~bench.tune.design_outputs.RECORD_KEY`: ``values``, ``metrics``, ``margins``
    (and ``refused``) each a user attribute."""
    plan, result = sequential
    old = optuna.create_study(direction="minimize")
    for t in _stored_study(plan).get_trials(deepcopy=False):
        entries = t.user_attrs[RECORD_KEY]
        old.add_trial(
            optuna.trial.create_trial(
                params=t.params, distributions=t.distributions, value=t.value, user_attrs=entries
            )
        )
    pd.testing.assert_frame_equal(trials_table(plan, old), result.trials)
    assert best_record(plan, old) == result.best


def test_a_designer_rebuilds_its_space_in_a_worker_and_refuses_another(sequential):
    plan, _ = sequential
    designer = plan.designer
    assert designer.space().to_dict() == plan.space.to_dict()
    task = bench.tune.designer._Task(designer, {"target": "settings", "parameters": {}}, {"rate": 2.0})
    with pytest.raises(Exception, match="differs from the tune's"):
        bench.tune.designer._evaluate(task)
    assert math.isfinite(plan.evaluate({"rate": 2.0}).value)
