"""A throwaway PostgreSQL server for the tests: Debian's ``postgresql`` binaries (``initdb``, ``pg_ctl``),
a cluster in a temporary folder, reached through a unix socket there (no TCP port is opened).

PostgreSQL refuses to run as root, so where the tests run as root the cluster belongs to the
``postgres`` system user (created by Debian's package) and its commands run through ``runuser``.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

START_S = 30
"""Seconds the server is given to start (``pg_ctl -w -t``), and any other command to end."""
SUPERUSER = "postgres"
"""The cluster's superuser (``initdb -U``), whom every URL names; the socket trusts every local user."""


def bindir() -> Path | None:
    """The folder of ``initdb`` and ``pg_ctl``: on ``PATH``, else Debian's
    ``/usr/lib/postgresql/<version>/bin`` (not on ``PATH``), the newest version; ``None`` where missing."""
    found = shutil.which("initdb")
    # resolved: a link on PATH (to Debian's folder) does not bring pg_ctl beside it
    folders = [Path(found).resolve().parent] if found is not None else []
    folders += sorted(
        (Path(p).parent for p in glob.glob("/usr/lib/postgresql/*/bin/initdb")),
        key=lambda d: int(d.parent.name) if d.parent.name.isdigit() else 0,
        reverse=True,
    )
    return next((d for d in folders if (d / "pg_ctl").is_file()), None)


def unavailable() -> str | None:
    """Why no server can be started here (``None`` where one can): a skip's reason."""
    if bindir() is None:
        return "PostgreSQL binaries (initdb, pg_ctl) not found: apt-get install postgresql"
    if os.geteuid() == 0 and shutil.which("runuser") is None:
        return "running as root, PostgreSQL needs another user and runuser (util-linux) is missing"
    if os.geteuid() == 0:
        try:
            import pwd

            pwd.getpwnam(SUPERUSER)
        except KeyError:
            return "running as root, PostgreSQL needs the system user postgres (Debian's postgresql has it)"
    return None


@dataclass
class Server:
    """A running throwaway cluster in ``root`` (``root/data``; its socket in ``root``)."""

    root: Path
    bin: Path

    def _run(self, *command: str) -> subprocess.CompletedProcess[str]:
        prefix = ["runuser", "-u", SUPERUSER, "--"] if os.geteuid() == 0 else []
        return subprocess.run(
            [*prefix, str(self.bin / command[0]), *command[1:]],
            capture_output=True,
            text=True,
            timeout=START_S + 10,
            check=True,
        )

    @property
    def data(self) -> str:
        """The cluster's data folder."""
        return str(self.root / "data")

    def url(self, database: str) -> str:
        """The SQLAlchemy URL of ``database`` on this server (its default driver, psycopg)."""
        return f"postgresql://{SUPERUSER}@/{database}?host={self.root}"

    def create_database(self, name: str) -> str:
        """A new, empty database ``name``; returns its URL."""
        import sqlalchemy as sa

        engine = sa.create_engine(self.url("postgres"), isolation_level="AUTOCOMMIT")
        try:
            with engine.connect() as con:
                con.execute(sa.text(f'create database "{name}"'))
        finally:
            engine.dispose()
        return self.url(name)

    def stop(self) -> None:
        """Stop the server at once (nothing in it is kept) and remove its folder."""
        try:
            self._run("pg_ctl", "stop", "-D", self.data, "-m", "immediate", "-w", "-t", str(START_S))
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


def start() -> Server:
    """A new cluster in a new temporary folder, started; raises ``RuntimeError`` (with the server's log)
    if it does not start within :data:`START_S` seconds."""
    found = bindir()
    assert found is not None, unavailable()
    # under /tmp, not pytest's tmp_path: a folder of root's, mode 0700, the postgres user cannot enter
    root = Path(tempfile.mkdtemp(prefix="bench-pg-"))
    if os.geteuid() == 0:
        shutil.chown(root, SUPERUSER)
    server = Server(root, found)
    log = root / "server.log"
    try:
        server._run("initdb", "-D", server.data, "-U", SUPERUSER, "--auth=trust", "--no-sync", "-E", "UTF8")
        # throwaway: no TCP, no durability (fsync off), the socket in the folder
        options = f"-k {root} -c listen_addresses='' -c fsync=off -c full_page_writes=off"
        server._run(
            "pg_ctl", "start", "-D", server.data, "-o", options, "-l", str(log), "-w", "-t", str(START_S)
        )
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        said = exc.stderr if isinstance(exc.stderr, str) else ""
        logged = log.read_text() if log.is_file() else ""
        shutil.rmtree(root, ignore_errors=True)
        raise RuntimeError(f"the test's PostgreSQL server did not start: {said}{logged}") from exc
    return server
