"""Where a tune's study lives: its storage URL, the checks made before anything is written, and the
opening of the storage.

A storage is an SQLAlchemy URL: by default a SQLite file ``study.db`` in the tune's output folder
(:func:`storage_url`). :func:`check_storage` refuses, before a command writes anything, a storage a tune
cannot own: an in-memory SQLite database (lost when the tune ends, so never resumable), a SQLite file
that cannot be read and written or is damaged, and a database that is neither empty nor an Optuna
study (another program's tables, or a table named like one of Optuna's with other columns), so that a
tune never creates Optuna's tables inside another program's database. :func:`open_storage` opens it,
and :func:`storage_errors` turns a failure of the storage met later (a database that became unreadable,
a server gone) into a :class:`~common.errors.ConfigError` naming it, for the command line's one-line
message.
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from common.errors import ConfigError, PathError

if TYPE_CHECKING:
    import optuna
    import sqlalchemy

DB_FILE = "study.db"
"""The default storage: a SQLite file in the output folder."""
LEASE_TABLE = "bench_tune_lease"
"""The one table a tune adds to an Optuna study's database (:mod:`bench.tune.lease`)."""
POSTGRES_INSTALL = "pip install -c constraints.txt -e '.[postgres]'"
"""The command that installs the PostgreSQL driver at the pinned version: psycopg (3), which
SQLAlchemy 2.1 uses for a ``postgresql://`` URL."""
_SCHEMES = ("sqlite", "postgresql", "mysql", "oracle", "mssql")
_OPEN_TRIES = 3
"""Tries to open a storage (:func:`open_storage`): two tunes opening a new database at once race in
Optuna's creation of its tables, and the loser's creation fails once the winner's is done."""


def storage_url(storage: str | None, out: Path) -> str:
    """The storage URL: ``storage`` as given (an SQLAlchemy URL), else a SQLite file in ``out``."""
    return f"sqlite:///{(out / DB_FILE).resolve()}" if storage is None else storage


def _parsed(url: str) -> sqlalchemy.engine.URL:
    """``url`` parsed by SQLAlchemy (:func:`sqlalchemy.engine.make_url`)."""
    import sqlalchemy.exc
    from sqlalchemy.engine import make_url

    if not url.startswith(_SCHEMES) or "://" not in url:
        raise ConfigError(
            f"--storage must be an SQLAlchemy database URL, e.g. sqlite:///tune.db or "
            f"postgresql://user@host/db, got {url!r}"
        )
    try:
        return make_url(url)
    except (sqlalchemy.exc.ArgumentError, ValueError) as exc:
        raise ConfigError(f"--storage {url!r} is not a valid SQLAlchemy database URL: {exc}") from None


def _in_memory(parsed: sqlalchemy.engine.URL) -> bool:
    return parsed.database in (None, "", ":memory:") or parsed.query.get("mode") == "memory"


def sqlite_path(url: str) -> Path | None:
    """The file of a ``sqlite:///`` URL (``None`` for another database or an in-memory one)."""
    try:
        parsed = _parsed(url)
    except ConfigError:
        return None
    if parsed.get_backend_name() != "sqlite" or _in_memory(parsed):
        return None
    return Path(str(parsed.database))


def recorded(option: str | None) -> str | None:
    """``--storage`` as a tune folder records it (``tune.json``) and compares it on resume: as given for
    SQLite (a file's URL holds no secret), without its password for a server (:func:`shown`), so that
    no password is written to a result file or shown from one."""
    if option is None or sqlite_path(option) is not None:
        return option
    return shown(option)


def shown(url: str) -> str:
    """How messages name the storage at ``url``: its file for SQLite, else the URL without its password
    (``***`` for one before the host, none for a ``password=`` in the query), its query as written
    (``?host=/run/postgresql``, where SQLAlchemy would write ``%2Frun%2Fpostgresql``)."""
    path = sqlite_path(url)
    if path is not None:
        return str(path)
    try:
        parsed = _parsed(url)
    except ConfigError:
        return url
    query = [
        f"{key}={value}"
        for key, values in parsed.query.items()
        if key != "password"
        for value in ((values,) if isinstance(values, str) else values)
    ]
    bare = parsed.set(query={}).render_as_string(hide_password=True)
    return f"{bare}?{'&'.join(query)}" if query else bare


def check_storage(url: str) -> None:
    """Refuse a storage that a tune cannot own, before anything is written (see the module).

    A SQLite file must be a readable and writable SQLite database that passes ``PRAGMA quick_check``,
    or be creatable in a writable folder (which may be created); an in-memory one is refused. Another
    URL must be one SQLAlchemy can connect to: its driver installed (for ``postgresql://``, psycopg:
    :data:`POSTGRES_INSTALL`), the server up, the credentials accepted, the database there. Either
    database must be empty or hold only an Optuna study's tables (and :data:`LEASE_TABLE`).

    Raises
    ------
    ConfigError
        If not (a :class:`~common.errors.PathError` for a SQLite file); the message names the file
        or the URL (:func:`shown`: without its password), and what is wrong.
    """
    import sqlalchemy

    parsed = _parsed(url)
    if parsed.get_backend_name() == "sqlite" and _in_memory(parsed):
        raise ConfigError(
            f"--storage {url} is an in-memory SQLite database, lost when the tune ends (never resumable); "
            "give a file, e.g. sqlite:///tune.db, or a database server's URL"
        )
    path = sqlite_path(url)
    if path is None:
        _check_tables(_engine(url), shown(url), ConfigError)
        return
    if not path.exists():
        folder = path.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
            raise PathError(f"cannot create the study storage {path}: {folder} is not a writable folder")
        return
    if not path.is_file() or not os.access(path, os.R_OK | os.W_OK):
        raise PathError(f"cannot use the study storage {path}: not a readable and writable file")
    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True)) as con:
            problems = [row[0] for row in con.execute("PRAGMA quick_check")]
    except sqlite3.DatabaseError as exc:
        raise PathError(
            f"cannot use the study storage {path}: not a SQLite database, or a damaged one ({exc})"
        ) from None
    if problems != ["ok"]:
        raise PathError(f"cannot use the study storage {path}: the SQLite file is damaged ({problems[0]})")

    def read_only() -> sqlite3.Connection:
        return sqlite3.connect(f"file:{path}?mode=ro", uri=True)

    _check_tables(sqlalchemy.create_engine("sqlite://", creator=read_only), str(path), PathError)


def _engine(url: str) -> sqlalchemy.engine.Engine:
    import sqlalchemy

    try:
        return sqlalchemy.create_engine(url)
    except ImportError as exc:
        raise _no_driver(url, exc) from None
    except (sqlalchemy.exc.SQLAlchemyError, ValueError) as exc:
        raise ConfigError(f"cannot open the study storage {shown(url)}: {exc}") from None


def _no_driver(url: str, exc: ImportError) -> ConfigError:
    """The error for the storage at ``url`` whose database driver cannot be imported: for PostgreSQL's
    default driver, with the command that installs it (the optional extra ``postgres``)."""
    # Optuna re-raises SQLAlchemy's ImportError as its own, which says no more than "install one"
    reason = exc.__cause__ if isinstance(exc.__cause__, ImportError) else exc
    parsed = _parsed(url)
    if parsed.get_backend_name() == "postgresql" and parsed.get_driver_name() == "psycopg":
        return ConfigError(
            f"--storage {shown(url)} needs the PostgreSQL driver psycopg, which cannot be imported "
            f"({reason}): {POSTGRES_INSTALL}"
        )
    return ConfigError(
        f"cannot open the study storage {shown(url)}: its database driver is not installed ({reason})"
    )


def _check_tables(engine: sqlalchemy.engine.Engine, where: str, error: type[ConfigError]) -> None:
    """Refuse a database that is neither empty nor an Optuna study's (see :func:`check_storage`)."""
    import sqlalchemy

    # Optuna's schema, the one source of its tables' names and columns (it has no public name)
    from optuna.storages._rdb import models

    optuna_tables = models.BaseModel.metadata.tables
    try:
        with engine.connect() as con:
            found = sqlalchemy.inspect(con)
            tables = set(found.get_table_names())
            columns = {
                name: {c["name"] for c in found.get_columns(name)} for name in tables & set(optuna_tables)
            }
    except sqlalchemy.exc.SQLAlchemyError as exc:
        raise error(f"cannot use the study storage {where}: {_reason(exc)}") from None
    finally:
        engine.dispose()
    if not tables:
        return
    valid = "give a new or empty database, or one holding a bench tune's study"
    foreign = sorted(tables - set(optuna_tables) - {"alembic_version", LEASE_TABLE})
    if foreign:
        raise error(
            f"cannot use the study storage {where}: it is another program's database, not an Optuna "
            f"study (it holds the table(s) {', '.join(foreign)}); {valid}"
        )
    for name, present in sorted(columns.items()):
        table = optuna_tables[name]
        # Optuna's migrations add columns; the key columns (and the two tables' every column) never changed
        needed = {
            c.name for c in (table.columns if name in ("studies", "version_info") else table.primary_key)
        }
        if not needed <= present:
            raise error(
                f"cannot use the study storage {where}: its table {name} is not an Optuna study's (columns "
                f"{', '.join(sorted(present))}, where Optuna's has {', '.join(sorted(needed))}); {valid}"
            )
    for name in ("studies", "version_info"):
        if name not in tables:
            raise error(
                f"cannot use the study storage {where}: not an Optuna study (no table {name}); {valid}"
            )


def _reason(exc: BaseException) -> str:
    """What went wrong, in one line: the database's own message where SQLAlchemy or Optuna wraps one."""
    inner = getattr(exc, "orig", None) or exc.__cause__ or exc
    return " ".join(str(inner).split()) or type(inner).__name__


def open_storage(url: str) -> optuna.storages.RDBStorage:
    """Optuna's storage at ``url`` (a checked one, :func:`check_storage`), its tables created if new.

    Raises
    ------
    ConfigError
        If it cannot be opened (the message names the storage and says why).
    """
    import optuna
    import sqlalchemy.exc

    path = sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
    tries = 1
    while True:
        try:
            return optuna.storages.RDBStorage(url)
        except ImportError as exc:
            raise _no_driver(url, exc) from None
        except ValueError as exc:
            raise ConfigError(f"cannot open the study storage {shown(url)}: {exc}") from None
        except RuntimeError as exc:  # Optuna's refusal of a schema of another version
            raise ConfigError(f"cannot open the study storage {shown(url)}: {_reason(exc)}") from None
        except (sqlalchemy.exc.SQLAlchemyError, optuna.exceptions.StorageInternalError) as exc:
            if tries == _OPEN_TRIES:
                raise ConfigError(f"cannot open the study storage {shown(url)}: {_reason(exc)}") from None
            tries += 1
            time.sleep(0.5)


@contextlib.contextmanager
def storage_errors(url: str) -> Iterator[None]:
    """Turn a failure of the storage at ``url`` raised in the block (Optuna's ``StorageInternalError``,
    an SQLAlchemy error, a ``sqlite3.DatabaseError``) into a :class:`~common.errors.ConfigError` that
    names the storage and says what went wrong."""
    import optuna
    import sqlalchemy.exc

    try:
        yield
    except (
        optuna.exceptions.StorageInternalError,
        sqlalchemy.exc.SQLAlchemyError,
        sqlite3.DatabaseError,
    ) as exc:
        raise ConfigError(f"the study storage {shown(url)} failed: {_reason(exc)}") from None
