"""``bench tune --storage postgresql://...``: the study on a real PostgreSQL server, started for these
tests (:mod:`pg_server`: Debian's ``postgresql`` binaries, a throwaway cluster reached through a unix
socket; the tests are skipped, with the reason, where the binaries or the driver are missing).

A tiny tune completes there and resumes without training again; a second driver is refused while the
first holds the study; another program's database on the server is refused and left as it was; a
database the server cannot open, or a server that is down, is one line naming the storage without
its password; and a comparison keeps each controller's study in the one server database.
"""

from __future__ import annotations

import itertools
import os
import re
from collections.abc import Iterator
from pathlib import Path

import optuna
import pg_server
import pytest
from optuna.trial import TrialState

from bench.cli import main
from bench.tune import resolve_tune, tune
from bench.tune.compare import resolve_comparison
from bench.tune.comparison import run_comparison
from bench.tune.storage import LEASE_TABLE, POSTGRES_INSTALL
from bench.tune.study import STUDY_NAME, held_study
from common.errors import ConfigError

SPEC = "Tr<=2,O<=5,SSE<=20"
TINY = {"steps_per_candidate": 1000, "overrides": ["learning_starts=500"]}
"""A candidate's training: 500 random steps, then 500 gradient steps (as tests/test_tune.py's)."""
_NAMES = itertools.count()


@pytest.fixture(scope="session")
def postgres() -> Iterator[pg_server.Server]:
    """A PostgreSQL server of these tests, stopped (its cluster removed) when they end."""
    pytest.importorskip("psycopg", reason=f"the PostgreSQL driver is not installed: {POSTGRES_INSTALL}")
    missing = pg_server.unavailable()
    if missing is not None:
        pytest.skip(missing)
    server = pg_server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def database(postgres: pg_server.Server) -> str:
    """A new, empty database on the server for each test; its URL."""
    return postgres.create_database(f"bench{next(_NAMES)}")


def _sql(url: str, statement: str) -> list[tuple]:
    """Run one statement on the database at ``url`` (committed); returns its rows, if it has any."""
    import sqlalchemy as sa

    engine = sa.create_engine(url)
    try:
        with engine.begin() as con:
            result = con.execute(sa.text(statement))
            return [tuple(row) for row in result] if result.returns_rows else []
    finally:
        engine.dispose()


def _tables(url: str) -> list[str]:
    return [row[0] for row in _sql(url, "select tablename from pg_tables where schemaname = 'public'")]


def _args(tmp_path: Path, url: str, out: str = "out") -> dict:
    return {
        "budget": 2, "batch": 2, "storage": url, "out": tmp_path / out, "store": tmp_path / "store", **TINY,
    }  # fmt: skip


def _command(tmp_path: Path, url: str) -> list[str]:
    return [
        "tune", "--plant", "first_order", "--spec", SPEC, "--budget", "2", "--batch", "2",
        "--steps", "1000", "--set", "learning_starts=500", "--no-progress",
        "--out", str(tmp_path / "out"), "--store", str(tmp_path / "store"), "--storage", url,
    ]  # fmt: skip


def test_a_tune_on_the_server_completes_and_resumes_without_training_again(tmp_path, database):
    first = tune("first_order", SPEC, **_args(tmp_path, database))
    assert first.new == 2
    trials = optuna.load_study(study_name=STUDY_NAME, storage=database).trials
    assert [t.state for t in trials] == [TrialState.COMPLETE] * 2
    assert not (tmp_path / "out" / "study.db").exists()  # the study is the server's
    assert _sql(database, f"select * from {LEASE_TABLE}") == []  # given back
    again = tune("first_order", SPEC, **_args(tmp_path, database))
    assert again.new == 0
    resumed = optuna.load_study(study_name=STUDY_NAME, storage=database).trials
    assert [(t.number, t.state, t.params) for t in resumed] == [(t.number, t.state, t.params) for t in trials]


def test_a_second_driver_is_refused_while_the_first_holds_the_study(tmp_path, database):
    plan = resolve_tune("first_order", SPEC, **_args(tmp_path, database, "first"))
    with held_study(database, tmp_path / "first", plan.identity(), plan.template.seed):
        refused = f"the study in {database} is driven by another bench tune (pid {os.getpid()} on "
        with pytest.raises(
            ConfigError, match=rf"^{re.escape(refused)}[^,]+, --out {re.escape(str(tmp_path))}/first,"
        ):
            tune("first_order", SPEC, **_args(tmp_path, database, "second"))
        assert not (tmp_path / "second").exists()
        assert optuna.load_study(study_name=STUDY_NAME, storage=database).trials == []
    assert _sql(database, f"select * from {LEASE_TABLE}") == []


def test_another_programs_database_on_the_server_is_refused_and_left_unchanged(tmp_path, capsys, database):
    _sql(database, "create table foo (x integer)")
    _sql(database, "insert into foo values (1)")
    assert main(_command(tmp_path, database)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"bench: error: cannot use the study storage {database}: it is another program's ")
    assert "(it holds the table(s) foo)" in err
    assert _tables(database) == ["foo"] and _sql(database, "select x from foo") == [(1,)]
    assert not (tmp_path / "out").exists() and not (tmp_path / "store").exists()


@pytest.mark.parametrize(
    ("given", "shown", "reason"),
    [
        ("postgres:secret@/missing", "postgres:***@/missing", 'database "missing" does not exist'),
        ("nobody:secret@/postgres", "nobody:***@/postgres", 'role "nobody" does not exist'),
    ],
)  # fmt: skip
def test_a_database_the_server_cannot_open_is_named_without_its_password(
    tmp_path, capsys, postgres, given, shown, reason
):
    url = f"postgresql://{given}?host={postgres.root}"
    assert main(_command(tmp_path, url)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "secret" not in err
    assert err.startswith(
        f"bench: error: cannot use the study storage postgresql://{shown}?host={postgres.root}: "
    )
    assert reason in err
    assert not (tmp_path / "out").exists()


def test_a_server_that_is_down_is_named_without_its_password(tmp_path, capsys):
    pytest.importorskip("psycopg", reason=f"the PostgreSQL driver is not installed: {POSTGRES_INSTALL}")
    # a socket folder where no server listens
    assert main(_command(tmp_path, f"postgresql://postgres:secret@/study?host={tmp_path}")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and "secret" not in err
    assert err.startswith(
        f"bench: error: cannot use the study storage postgresql://postgres:***@/study?host={tmp_path}: "
    )
    assert "connection to server on socket" in err and "failed" in err
    assert not (tmp_path / "out").exists()


def test_a_comparison_keeps_each_controllers_study_on_the_server(tmp_path, database):
    out = tmp_path / "out"
    plan = resolve_comparison(
        "first_order", "Tr<=0.5,SSE<=2", "place,lqr", budget=8, batch=4, storage=database, out=out
    )
    result = run_comparison(plan)
    assert [d.new for d in result.designs] == [8, 8]
    assert sorted(optuna.get_all_study_names(database)) == ["bench-tune-lqr", "bench-tune-place"]
    for name in ("place", "lqr"):
        trials = optuna.load_study(study_name=f"bench-tune-{name}", storage=database).trials
        assert [t.state for t in trials] == [TrialState.COMPLETE] * 8
    assert not (out / "study.db").exists()
