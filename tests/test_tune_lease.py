"""One ``bench tune`` driver at a time on a study (:mod:`bench.tune.lease`).

Two real ``bench tune`` processes on one SQLite study, started at the same moment and one while the
other trains: one drives, the other is refused (exit 2, one line naming the storage and the driver,
nothing in its ``--out``); no trial is counted twice, none is lost, the budget is kept. A driver that
is gone (its lease unrenewed, or its process ended on this machine) is taken over, and the trials it
left running are asked again; a Ray driver is held to the same rule. Taking a lease is atomic: of
drivers asking at the same moment, exactly one gets it, free or over a gone holder; one whose lease
was taken stops touching the study.
"""

from __future__ import annotations

import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from bench.tune import lease as tune_lease
from bench.tune import resolve_tune, tune
from bench.tune.lease import StudyLease
from bench.tune.storage import LEASE_TABLE, open_storage
from bench.tune.study import STUDY_NAME, held_study
from common.errors import ConfigError

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}


def _command(tmp_path: Path, out: str, db: Path, steps: int) -> list[str]:
    return [
        sys.executable, "-m", "bench.cli", "tune", "--plant", "first_order", "--spec", SPEC,
        "--budget", "2", "--batch", "2", "--steps", str(steps), "--set", "learning_starts=500",
        "--no-progress", "--out", str(tmp_path / out), "--store", str(tmp_path / "store"),
        "--storage", f"sqlite:///{db}",
    ]  # fmt: skip


def _sql(db: Path, statement: str, params: tuple = ()) -> list[tuple]:
    """Run one statement on the SQLite file ``db`` (committed); returns its rows."""
    con = sqlite3.connect(db, timeout=30)
    try:
        with con:
            return con.execute(statement, params).fetchall()
    finally:
        con.close()


def _states(db: Path) -> list[str]:
    try:
        return [row[0] for row in _sql(db, "select state from trials order by number")]
    except sqlite3.OperationalError:  # its tables not created yet
        return []


def _leases(db: Path) -> list[tuple]:
    return _sql(db, f"select owner, host, pid, out from {LEASE_TABLE}")


def _age(db: Path, seconds: float) -> None:
    """Make the lease's last renewal ``seconds`` old."""
    _sql(db, f"update {LEASE_TABLE} set renewed = datetime('now', '-{seconds:g} seconds')")


def _trials(db: Path) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=STUDY_NAME, storage=f"sqlite:///{db}").trials


def _params(trials: list[optuna.trial.FrozenTrial]) -> list[tuple]:
    """The trials' candidates, sorted (an enqueued trial's are the parameters it will be asked with)."""
    drawn = [t.params if t.state != TrialState.WAITING else t.system_attrs["fixed_params"] for t in trials]
    return sorted(tuple(sorted(p.items())) for p in drawn)


def _assert_refused(err: str, db: Path, holder: Path) -> None:
    """One line naming the storage and the driver that holds it."""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"bench: error: the study in {db} is driven by another bench tune (pid ")
    assert f"--out {holder}" in err


def test_two_drivers_started_at_once_never_share_a_trial(tmp_path):
    db = tmp_path / "shared.db"
    drivers = [
        subprocess.Popen(
            _command(tmp_path, out, db, 4000), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for out in ("d1", "d2")
    ]
    errs = [driver.communicate(timeout=600)[1] for driver in drivers]
    codes = [driver.returncode for driver in drivers]
    # one drove and the other was refused, or (on a slow start) the second found the budget reached
    assert 0 in codes and set(codes) <= {0, 2}, errs
    for mine, other, code, err in zip(("d1", "d2"), ("d2", "d1"), codes, errs, strict=True):
        if code == 2:
            _assert_refused(err, db, tmp_path / other)
            assert not (tmp_path / mine).exists()
    trials = _trials(db)
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2  # none lost, none failed, the budget
    assert len(set(_params(trials))) == 2  # no candidate evaluated twice
    assert _leases(db) == []


def test_a_second_driver_started_while_the_first_trains_is_refused_and_writes_nothing(tmp_path):
    db = tmp_path / "shared.db"
    first = subprocess.Popen(
        _command(tmp_path, "d1", db, 300_000), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 300
        while _states(db) != ["RUNNING", "RUNNING"]:  # its first batch is training
            assert first.poll() is None and time.monotonic() < deadline, first.stderr
            time.sleep(0.5)
        second = subprocess.run(
            _command(tmp_path, "d2", db, 300_000), capture_output=True, text=True, timeout=300
        )
        assert second.returncode == 2
        _assert_refused(second.stderr, db, tmp_path / "d1")
        assert f"(pid {first.pid} on " in second.stderr
        assert not (tmp_path / "d2").exists()
        assert _states(db) == ["RUNNING", "RUNNING"] and first.poll() is None  # the first's untouched
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=300)
    # `bench` ends by the signal after its clean-up (bench.cli.console)
    assert first.returncode == -signal.SIGTERM and "interrupted (SIGTERM)" in err
    trials = _trials(db)
    # the first handed its batch back on SIGTERM: failed, and enqueued to be asked again
    assert [t.state for t in trials] == [TrialState.FAIL] * 2 + [TrialState.WAITING] * 2
    assert _params(trials[:2]) == _params(trials[2:])
    assert _leases(db) == []


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def _died_in_its_first_batch(tmp_path: Path, host: str, pid: int) -> dict:
    """A study whose driver (``pid`` on ``host``) died in its first batch: two trials left running,
    its lease left in the study, renewed just now. Returns the arguments of a tune that resumes it."""
    db = tmp_path / "study.db"
    url = f"sqlite:///{db}"
    args = {"budget": 2, "batch": 2, "storage": url, "out": tmp_path / "out", "store": tmp_path / "store"}
    plan = resolve_tune("first_order", SPEC, **args, **TINY)
    with held_study(url, tmp_path / "dead", plan.identity(), plan.template.seed) as (study, _):
        for _ in range(2):
            plan.space.suggest(study.ask())
    _sql(
        db,
        f"insert into {LEASE_TABLE} values (?, 'dead', ?, ?, '/dead/out', datetime('now'))",
        (STUDY_NAME, host, pid),
    )
    return {"plant": "first_order", "spec": SPEC, **args, **TINY}


@pytest.mark.parametrize("gone", ["unrenewed elsewhere", "ended here"])
def test_a_gone_drivers_lease_is_taken_over_and_its_running_trials_asked_again(tmp_path, gone):
    db = tmp_path / "study.db"
    host, pid = ("elsewhere", 4242) if gone == "unrenewed elsewhere" else (socket.gethostname(), _dead_pid())
    args = _died_in_its_first_batch(tmp_path, host, pid)
    if gone == "unrenewed elsewhere":  # renewed just now: alive, so refused, and nothing touched
        with pytest.raises(ConfigError, match=r"driven by another bench tune \(pid 4242 on elsewhere, --out"):
            tune(**args)
        assert not (tmp_path / "out").exists() and _states(db) == ["RUNNING", "RUNNING"]
        _age(db, tune_lease.EXPIRY_S + 5)
    result = tune(**args)
    assert result.new == 2
    trials = _trials(db)
    assert [t.state for t in trials] == [TrialState.FAIL] * 2 + [TrialState.COMPLETE] * 2
    assert _params(trials[:2]) == _params(trials[2:])  # the orphans' candidates, asked again
    assert _leases(db) == []


def test_a_ray_driver_keeps_the_same_rule(tmp_path):
    pytest.importorskip("ray")
    args = _died_in_its_first_batch(tmp_path, "elsewhere", 4242)
    with pytest.raises(ConfigError, match=r"driven by another bench tune \(pid 4242 on elsewhere"):
        tune(**args, executor="ray", workers=1)  # refused before a Ray instance is started
    assert not (tmp_path / "out").exists() and _states(tmp_path / "study.db") == ["RUNNING", "RUNNING"]


def test_of_drivers_asking_at_the_same_moment_exactly_one_gets_the_lease(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    open_storage(url)
    n = 6
    start = threading.Barrier(n)

    def ask(i: int) -> StudyLease | None:
        lease = StudyLease(open_storage(url), url, tmp_path / f"d{i}", STUDY_NAME)
        start.wait()
        try:
            lease.acquire()
        except ConfigError as exc:
            assert "driven by another bench tune" in str(exc)
            return None
        return lease

    with ThreadPoolExecutor(n) as pool:
        (first,) = [lease for lease in pool.map(ask, range(n)) if lease is not None]
    # the holder is gone (never renewed, as if stopped): of those taking over at once, one gets it
    _age(tmp_path / "study.db", 3600)
    with ThreadPoolExecutor(n) as pool:
        (second,) = [lease for lease in pool.map(ask, range(n)) if lease is not None]
    assert [row[0] for row in _leases(tmp_path / "study.db")] == [second.holder.owner]
    # the first finds its lease taken: it must not touch the study, nor give back the other's lease
    with pytest.raises(ConfigError, match=r"lost the study in .* to another driver"):
        first.require()
    assert not first.held
    first.release()
    assert [row[0] for row in _leases(tmp_path / "study.db")] == [second.holder.owner]
    second.release()
    assert _leases(tmp_path / "study.db") == []


def test_a_held_lease_is_renewed_in_the_background(tmp_path, monkeypatch):
    monkeypatch.setattr(tune_lease, "RENEW_S", 0.05)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    db = tmp_path / "study.db"
    age = f"select (julianday('now') - julianday(renewed)) * 86400 from {LEASE_TABLE}"
    with StudyLease(open_storage(url), url, tmp_path / "out", STUDY_NAME):
        _age(db, 3600)
        deadline = time.monotonic() + 30
        while _sql(db, age)[0][0] > tune_lease.EXPIRY_S:
            assert time.monotonic() < deadline
            time.sleep(0.05)
    assert _leases(db) == []


def test_a_driver_whose_lease_was_taken_stops_without_touching_the_study(tmp_path, monkeypatch):
    from bench.tune import loop as tune_loop

    db = tmp_path / "study.db"
    url = f"sqlite:///{db}"
    taker: list[StudyLease] = []

    def taken_meanwhile(bar, n):  # while the batch trains, the driver is taken for gone
        if not taker:
            _age(db, tune_lease.EXPIRY_S + 5)
            taker.append(StudyLease(open_storage(url), url, tmp_path / "taker", STUDY_NAME))
            taker[0].acquire()

    monkeypatch.setattr(tune_loop.TuneBar, "on_steps", taken_meanwhile)
    args = {"budget": 2, "batch": 2, "storage": url, "out": tmp_path / "out", "store": tmp_path / "store"}
    with pytest.raises(ConfigError, match=r"this tune lost the study in .* to another driver"):
        tune("first_order", SPEC, **args, **TINY)
    # its batch is left running for the new driver to recover: not failed, not enqueued twice
    assert _states(db) == ["RUNNING", "RUNNING"]
    assert [row[0] for row in _leases(db)] == [taker[0].holder.owner]
    taker[0].release()
