"""``bench tune --storage``: a database that is not a tune's to own is refused before anything is
written (exit 2, one line naming the file and what is wrong, the file unchanged, ``--out`` not
created): another program's SQLite file, garbage bytes, a damaged Optuna file, a foreign ``studies``
table, an in-memory URL; and a failure of the storage met later is one line too."""

from __future__ import annotations

import os
import sqlite3
import sys
from pathlib import Path

import optuna
import pytest

from bench.cli import main
from bench.tune.storage import LEASE_TABLE, check_storage, open_storage, storage_errors
from common.errors import ConfigError

SPEC = "Tr<=2,O<=5,SSE<=20"


def _tune(tmp_path: Path, storage: str) -> list[str]:
    return [
        "tune", "--plant", "first_order", "--spec", SPEC, "--budget", "2", "--batch", "2",
        "--steps", "1000", "--set", "learning_starts=500", "--no-progress",
        "--out", str(tmp_path / "out"), "--store", str(tmp_path / "store"), "--storage", storage,
    ]  # fmt: skip


def _sqlite(path: Path, *statements: str) -> None:
    with sqlite3.connect(path) as con:
        for statement in statements:
            con.execute(statement)
    con.close()


def _optuna_file(path: Path) -> None:
    study = optuna.create_study(storage=f"sqlite:///{path}", study_name="someone-else")
    for _ in range(40):
        trial = study.ask()
        study.tell(trial, trial.suggest_float("x", 0, 1))


def _garbage(path: Path) -> None:
    path.write_bytes(os.urandom(16384))


def _damaged(path: Path) -> None:
    """An Optuna file whose pages past the first are overwritten: the header still says SQLite."""
    _optuna_file(path)
    data = bytearray(path.read_bytes())
    data[4096:] = os.urandom(len(data) - 4096)
    path.write_bytes(bytes(data))


FOREIGN = {
    "another program's table": (
        lambda p: _sqlite(p, "create table foo (x integer)", "insert into foo values (1)"),
        "another program's database, not an Optuna study (it holds the table(s) foo)",
    ),
    "garbage bytes": (_garbage, "not a SQLite database"),
    "a damaged Optuna file": (_damaged, "not a SQLite database, or a damaged one"),
    "a foreign studies table": (
        lambda p: _sqlite(p, "create table studies (id integer, name text)"),
        "its table studies is not an Optuna study's (columns id, name, where Optuna's has study_id, "
        "study_name)",
    ),
    "Optuna's tables beside another's": (
        lambda p: (_optuna_file(p), _sqlite(p, "create table results (x real)")),
        "it holds the table(s) results",
    ),
}


@pytest.mark.parametrize("case", list(FOREIGN))
def test_a_database_that_is_not_a_tunes_is_refused_and_left_unchanged(tmp_path, capsys, case):
    make, message = FOREIGN[case]
    db = tmp_path / "theirs.db"
    make(db)
    before = db.read_bytes()
    assert main(_tune(tmp_path, f"sqlite:///{db}")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"bench: error: cannot use the study storage {db}: ")
    assert message in err and "Traceback" not in err
    assert db.read_bytes() == before
    assert not (tmp_path / "out").exists() and not (tmp_path / "store").exists()


@pytest.mark.parametrize("url", ["sqlite://", "sqlite:///:memory:", "sqlite:///"])
def test_an_in_memory_storage_is_refused_with_what_is_valid(tmp_path, capsys, url):
    assert main(_tune(tmp_path, url)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert f"--storage {url} is an in-memory SQLite database" in err and "sqlite:///tune.db" in err
    assert not (tmp_path / "out").exists()


def test_an_empty_file_and_an_optuna_study_are_accepted(tmp_path):
    (tmp_path / "empty.db").write_bytes(b"")
    check_storage(f"sqlite:///{tmp_path / 'empty.db'}")
    _optuna_file(tmp_path / "study.db")
    _sqlite(tmp_path / "study.db", f"create table {LEASE_TABLE} (study_name text primary key)")
    check_storage(f"sqlite:///{tmp_path / 'study.db'}")


@pytest.mark.parametrize(
    ("url", "message"),
    [
        (
            "postgresql://user:secret@host/db",
            r"^--storage postgresql://user:\*\*\*@host/db needs the PostgreSQL driver psycopg, which cannot "
            r"be imported \(.*psycopg.*\): pip install -c constraints.txt -e '\.\[postgres\]'$",
        ),
        ("postgresql://user@host/db?password=secret", r"^--storage postgresql://user@host/db needs "),
        (
            "mysql://user:secret@host/db",
            r"^cannot open the study storage mysql://user:\*\*\*@host/db: its database driver is not ",
        ),
    ],
)
def test_a_server_url_whose_driver_is_missing_names_it_and_hides_the_password(monkeypatch, url, message):
    for driver in ("psycopg", "MySQLdb"):  # as where they are not installed
        monkeypatch.setitem(sys.modules, driver, None)
    for opening in (check_storage, open_storage):  # before anything is written, and where a study is read
        with pytest.raises(ConfigError, match=message) as caught:
            opening(url)
        assert "secret" not in str(caught.value)


def test_a_failure_of_the_storage_met_later_names_it(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    with pytest.raises(ConfigError, match=rf"the study storage {tmp_path / 'study.db'} failed: disk I/O"):
        with storage_errors(url):
            raise optuna.exceptions.StorageInternalError("commit failed") from sqlite3.OperationalError(
                "disk I/O error"
            )
    with pytest.raises(ConfigError, match="failed: database disk image is malformed"):
        with storage_errors(url):
            raise sqlite3.DatabaseError("database disk image is malformed")


def test_a_server_url_is_recorded_without_its_password():
    from bench.tune.storage import recorded

    assert recorded(None) is None
    assert recorded("sqlite:///a/b.db") == "sqlite:///a/b.db"
    shown = recorded("postgresql://user:secret@db.example/tunes")
    assert shown is not None and "secret" not in shown and "user" in shown and "tunes" in shown
