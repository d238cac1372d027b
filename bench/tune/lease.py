"""One driver at a time on a tune's study: a lease held in the study's database.

Why: a tune marks the trials a killed driver left ``RUNNING`` as failed and asks their candidates
again (:func:`bench.tune.study.recover`), which is right only for trials whose driver is gone. A
second driver on the same storage (another ``--out``, or another machine on a server database) would
take the first's running trials for abandoned ones, and two drivers asking at once would evaluate the
same candidates twice. So one driver at a time drives a study: the first takes its lease, a second
is refused (exit 2, naming the storage and the holder) while the holder lives, and takes over, and
recovers what the holder left running, once it is gone. Drivers started one after another thus share
a study exactly.

The lease is one row per study of the table :data:`~bench.tune.storage.LEASE_TABLE`: the holder's
random id, host, process id and output folder, and when it was last renewed, in the database's
clock (``now()``, as Optuna's trial heartbeats), so that drivers on machines whose clocks differ
agree. The holder renews it every :data:`RENEW_S` seconds from a background thread (a batch trains
for minutes, here or on Ray workers) and before every ask and tell (:meth:`StudyLease.require`). A
holder is gone when its lease has not been renewed for :data:`EXPIRY_S` seconds, or at once when it
ran on this machine and its process has ended (a killed tune rerun at once resumes). A driver that
finds its lease taken (it was stopped for longer than that, or could not reach the database) stops
without touching the study again.

Why not Optuna's facilities: its heartbeat (``RDBStorage(heartbeat_interval=...)`` with
``fail_stale_trials``) is kept per trial, so it knows nothing of a driver between two batches and
keeps no two drivers from asking at once, and Optuna has no lock on a study. The lease is taken
atomically on every database SQLAlchemy speaks, without a dialect's locking statement: an ``INSERT``
of the study's row, whose primary key lets exactly one of two drivers in, or, over a holder that is
gone, an ``UPDATE ... WHERE owner = <that holder>``, which exactly one of two drivers taking over at
once matches. A read-then-write (a study user attribute) would let both in.
"""

from __future__ import annotations

import contextlib
import functools
import os
import socket
import threading
import uuid
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

from bench.tune.storage import LEASE_TABLE, shown
from common.atomic import process_alive
from common.errors import ConfigError
from common.signals import shielded

if TYPE_CHECKING:
    import optuna
    import sqlalchemy

RENEW_S = 10.0
"""Seconds between two renewals of a held lease."""
EXPIRY_S = 60.0
"""A lease not renewed for this long is a gone driver's (six renewals missed)."""
_TRIES = 3
"""Attempts to take a lease that holders keep leaving and taking meanwhile."""


@dataclass(frozen=True)
class Holder:
    """A driver that holds, or asks for, a study's lease."""

    owner: str
    """A random id, one per lease taken."""
    host: str
    """The driver's machine (``socket.gethostname()``)."""
    pid: int
    """The driver's process id on ``host``."""
    out: str
    """The driver's output folder."""

    @classmethod
    def here(cls, out: Path) -> Holder:
        """This process, writing to ``out``."""
        return cls(uuid.uuid4().hex, socket.gethostname(), os.getpid(), str(out.resolve()))

    def gone(self, idle: float) -> bool:
        """Whether the driver has ended, its lease unrenewed for ``idle`` seconds."""
        if idle > EXPIRY_S:
            return True
        return self.host == socket.gethostname() and not process_alive(self.pid)

    def __str__(self) -> str:
        return f"pid {self.pid} on {self.host}, --out {self.out}"


@functools.cache
def lease_table() -> sqlalchemy.Table:
    """The table of the leases, one row per study."""
    import sqlalchemy as sa

    return sa.Table(
        LEASE_TABLE,
        sa.MetaData(),
        sa.Column("study_name", sa.String(512), primary_key=True),
        sa.Column("owner", sa.String(32), nullable=False),
        sa.Column("host", sa.String(255), nullable=False),
        sa.Column("pid", sa.Integer, nullable=False),
        sa.Column("out", sa.Text, nullable=False),
        # with its zone (PostgreSQL's timestamptz): drivers whose sessions have other zones agree
        sa.Column("renewed", sa.DateTime(timezone=True), nullable=False),
    )


def _seconds(since: datetime, now: datetime) -> float:
    """Seconds from ``since`` to ``now``, two times of the database's clock."""
    if (since.tzinfo is None) != (now.tzinfo is None):  # a column without zone: both local, as Optuna has it
        since, now = since.replace(tzinfo=None), now.replace(tzinfo=None)
    return (now - since).total_seconds()


class StudyLease:
    """The lease of the study ``study_name`` in ``storage`` for this driver, writing to ``out``.

    A context manager: entering takes the lease (:meth:`acquire`) and starts its renewals, leaving
    stops them and gives the lease back.
    """

    def __init__(self, storage: optuna.storages.RDBStorage, url: str, out: Path, study_name: str) -> None:
        self.storage = storage
        self.url = url
        self.study_name = study_name
        self.holder = Holder.here(out)
        self._lost = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> StudyLease:
        self.acquire()
        self._thread = threading.Thread(target=self._renewals, name="bench-tune-lease", daemon=True)
        self._thread.start()
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lease: free, or over a holder that is gone (:meth:`Holder.gone`).

        Raises
        ------
        ConfigError
            If another driver holds it (the message names the storage and the holder).
        """
        import sqlalchemy as sa

        table = lease_table()
        engine = self.storage.engine
        try:
            table.create(engine, checkfirst=True)
        except sa.exc.SQLAlchemyError:
            if not sa.inspect(engine).has_table(LEASE_TABLE):
                raise  # not the race of two drivers creating it at once
        mine = asdict(self.holder) | {"renewed": sa.func.now()}
        ours = table.c.study_name == self.study_name
        for _ in range(_TRIES):
            try:
                with engine.begin() as con:
                    con.execute(table.insert().values(study_name=self.study_name, **mine))
                return
            except sa.exc.IntegrityError:
                pass  # held, or left by a driver that is gone
            with engine.connect() as con:
                row = con.execute(sa.select(table).where(ours)).one_or_none()
                now = con.execute(sa.select(sa.func.now())).scalar_one()
            if row is None:
                continue  # given back between the two statements: ask again
            holder = Holder(row.owner, row.host, int(row.pid), row.out)
            idle = _seconds(row.renewed, now)
            if not holder.gone(idle):
                raise ConfigError(
                    f"the study in {shown(self.url)} is driven by another bench tune ({holder}, its lease "
                    f"renewed {max(idle, 0):.0f} s ago); one tune drives a study at a time: rerun when it "
                    f"has ended (one that died is taken over {EXPIRY_S:g} s after its last renewal, at once "
                    "on its own machine), or give another --storage"
                )
            with engine.begin() as con:
                taken = con.execute(table.update().where(ours, table.c.owner == holder.owner).values(**mine))
            if taken.rowcount == 1:
                return
        raise ConfigError(
            f"could not take the lease of the study in {shown(self.url)}: other tunes took it and gave it "
            "back meanwhile; rerun when they have ended"
        )

    def renew(self) -> bool:
        """Renew the lease now; ``False`` if another driver has taken it."""
        import sqlalchemy as sa

        if self._lost.is_set():
            return False
        table = lease_table()
        mine = (table.c.study_name == self.study_name) & (table.c.owner == self.holder.owner)
        with self.storage.engine.begin() as con:
            renewed = con.execute(table.update().where(mine).values(renewed=sa.func.now())).rowcount == 1
        if not renewed:
            self._lost.set()
        return renewed

    @property
    def held(self) -> bool:
        """Whether this driver still holds the lease (as of the last renewal)."""
        return not self._lost.is_set()

    def require(self) -> None:
        """Renew the lease before the driver writes to the study.

        Raises
        ------
        ConfigError
            If another driver has taken it: this one must not touch the study again.
        """
        if not self.renew():
            raise ConfigError(
                f"this tune lost the study in {shown(self.url)} to another driver: its lease went "
                f"{EXPIRY_S:g} s unrenewed (the process was stopped, or the database unreachable); it "
                "stopped without touching the study, whose new driver asks its running candidates again"
            )

    def _renewals(self) -> None:
        import sqlalchemy as sa

        while not self._stop.wait(RENEW_S):
            try:
                if not self.renew():
                    return
            except sa.exc.SQLAlchemyError:
                continue  # a passing failure: the lease lasts EXPIRY_S, the next renewal tries again

    def release(self) -> None:
        """Stop the renewals and give the lease back (a lease lost or not given back expires)."""
        import sqlalchemy as sa

        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._lost.is_set():
            return
        table = lease_table()
        mine = (table.c.study_name == self.study_name) & (table.c.owner == self.holder.owner)
        with shielded(), contextlib.suppress(sa.exc.SQLAlchemyError):
            with self.storage.engine.begin() as con:
                con.execute(table.delete().where(mine))
        self._lost.set()
