"""Where the tasks of ``bench sweep`` and ``bench tune`` run: the executors' names, and a Ray session.

``local`` runs them on this machine (processes for a sweep, this process for a tune); ``ray`` sends
them to Ray workers (the optional extra ``.[ray]``): those of a local Ray instance started for the
command and shut down after it, or of a running cluster named by its address.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from common import validate
from common.errors import ConfigError
from common.limits import MAX_THREADS

EXECUTORS = ("local", "ray")
RAY_INSTALL = "pip install -c constraints.txt -e '.[ray]'"
"""The command that installs Ray at the pinned version."""
CONNECT_TIMEOUT = 5.0
"""Seconds to wait for a Ray cluster's address to accept a connection before it is refused (Ray's
own client retries an address where nothing listens for minutes)."""
_ADDRESS = re.compile(
    r"(?P<scheme>ray://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?)"
    r":(?P<port>[0-9]{1,5})"
)


@dataclass(frozen=True)
class RayAddress:
    """A running Ray cluster's address (``--address``): ``HOST:PORT`` (its head node's GCS, as
    ``ray start --head`` prints it) or ``ray://HOST:PORT`` (its Ray Client server)."""

    host: str
    """A host name, an IPv4 address or a bracketed IPv6 address (``[::1]``)."""
    port: int
    """In ``[1, 65535]``."""
    client: bool = False
    """``ray://``: through Ray Client."""

    @classmethod
    def parse(cls, value: object, key: str = "--address") -> RayAddress:
        """The address written in ``value``; :class:`ConfigError` naming ``key`` where it is not one."""
        written = validate.text(value, key)
        found = _ADDRESS.fullmatch(written)
        if found is None:
            raise ConfigError(
                f"{key} must be a Ray cluster address, HOST:PORT or ray://HOST:PORT (e.g. ray://head:10001), "
                f"got {written!r}"
            )
        port = validate.integer(found["port"], f"the port of {key} {written}", low=1, high=65535)
        return cls(found["host"], port, found["scheme"] is not None)

    def __str__(self) -> str:
        return f"{'ray://' if self.client else ''}{self.host}:{self.port}"

    def reachable(self, timeout: float = CONNECT_TIMEOUT) -> None:
        """Check that something accepts a TCP connection at the address within ``timeout`` seconds.

        Raises
        ------
        ConfigError
            Naming the address and why not (refused, timed out, unknown host).
        """
        try:
            with socket.create_connection((self.host.strip("[]"), self.port), timeout=timeout):
                pass
        except TimeoutError:
            raise ConfigError(
                f"cannot reach the Ray cluster at --address {self}: no answer within {timeout:g} s"
            ) from None
        except OSError as exc:
            reason = exc.strerror or str(exc)
            raise ConfigError(f"cannot reach the Ray cluster at --address {self}: {reason}") from None


def check_executor(name: str) -> str:
    """``name`` if it is an executor, else :class:`ConfigError` listing the valid ones."""
    if name not in EXECUTORS:
        raise ConfigError(f"unknown executor {name!r}; valid: {', '.join(EXECUTORS)}")
    return name


def check_address(kind: str, address: str | None) -> str | None:
    """``--address`` for the executor ``kind``: ``None`` as it is; else refused without ``ray``, and
    checked for its form (:class:`RayAddress`; nothing is connected to), returned as written there.

    Raises
    ------
    ConfigError
        On an address without ``--executor ray``, or one that is not ``HOST:PORT`` or ``ray://HOST:PORT``.
    """
    if address is None:
        return None
    if kind != "ray":
        raise ConfigError("--address is the address of a Ray cluster: give it with --executor ray")
    return str(RayAddress.parse(address))


def import_ray() -> ModuleType:
    """The ``ray`` module; :class:`ConfigError` with the install command where Ray is not installed."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray: {RAY_INSTALL}") from None
    return ray


@contextmanager
def ray_session(address: str | None, num_cpus: int) -> Iterator[ModuleType]:
    """Ray, connected for the block: to the cluster at ``address`` (:class:`RayAddress`), or to a
    local instance of ``num_cpus`` CPUs started here (no dashboard, workers' output not forwarded)
    and shut down when the block ends. A session already connected (e.g. by a caller's ``ray.init``,
    or an enclosing ``ray_session``) is used as it is and left open.

    An address is checked before Ray is asked to connect: it must be well formed and accept a TCP
    connection within :data:`CONNECT_TIMEOUT` seconds (:meth:`RayAddress.reachable`), and a failure
    of Ray's connection is a :class:`ConfigError` naming the address.

    The caller's SIGTERM handler stays in force (:mod:`common.signals`): ``ray.init`` replaces it (its
    own exits at once, its core worker's aborts the process), so it is put back, and what it raises
    is raised (Ray's ``wait`` and ``get`` turn an exception raised by a signal handler into a plain
    ``KeyboardInterrupt``). So SIGTERM runs the caller's clean-up as Ctrl-C does, and ends as SIGTERM.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    try:
        _init(ray, address, num_cpus)
    except BaseException:
        if previous is not None:  # ray.init may have replaced it before it failed
            signal.signal(signal.SIGTERM, previous)
        raise
    raised: list[BaseException] = []

    def relay(signum: int, frame: Any) -> None:
        assert callable(previous)
        try:
            previous(signum, frame)
        except BaseException as exc:
            raised.append(exc)
            raise

    if previous is not None:
        signal.signal(signal.SIGTERM, relay if callable(previous) else previous)
    try:
        yield ray
    except KeyboardInterrupt as exc:
        if raised and exc is not raised[-1]:
            raise raised[-1] from None
        raise
    finally:
        ray.shutdown()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _init(ray: ModuleType, address: str | None, num_cpus: int) -> None:
    """``ray.init`` of :func:`ray_session`; an address is checked first, and a failure to connect to it
    is a :class:`ConfigError` naming it (Ray's own reason after it)."""
    if address is None:
        ray.init(include_dashboard=False, log_to_driver=False, num_cpus=num_cpus)
        return
    cluster = RayAddress.parse(address)
    cluster.reachable()
    try:
        with _one_gcs_attempt():
            ray.init(include_dashboard=False, log_to_driver=False, address=str(cluster))
    except (ConnectionError, RuntimeError, ValueError) as exc:
        ray.shutdown()
        lines = str(exc).strip().splitlines()
        reason = lines[0] if lines else type(exc).__name__
        raise ConfigError(f"cannot connect to the Ray cluster at --address {cluster}: {reason}") from None


_GCS_ATTEMPTS = "RAY_gcs_server_port_wait_time_s"
"""Ray's knob of how many times a driver tries the GCS of an address (``ray/_private/node.py``: 20 by
default; one try at a port that answers but is not a GCS took about 40 s on the development machine)."""


@contextmanager
def _one_gcs_attempt() -> Iterator[None]:
    """One try at the GCS of an address for the block, unless the user set :data:`_GCS_ATTEMPTS`:
    an address that accepts connections but is not a Ray cluster fails in one try's time, not in
    twenty. The environment is put back after the block."""
    if _GCS_ATTEMPTS in os.environ:
        yield
        return
    os.environ[_GCS_ATTEMPTS] = "1"
    try:
        yield
    finally:
        os.environ.pop(_GCS_ATTEMPTS, None)


def cancel(ray: ModuleType, refs: Iterable[Any]) -> None:
    """Cancel Ray tasks, the running ones too (``force``: their worker processes are killed)."""
    for ref in refs:
        ray.cancel(ref, force=True)


@dataclass(frozen=True)
class TuneExecutor:
    """Where the batches of ``bench tune`` run (:func:`tune_executor`); not part of a tune's identity:
    a study may be resumed with another executor."""

    kind: str = "local"
    """``local`` (one batch after another in this process) or ``ray``."""
    address: str | None = None
    """A running Ray cluster's address (``None``: a local Ray instance started for the tune)."""
    workers: int = 1
    """Batches in flight at once (``ray``; the local executor runs one)."""

    def session(self, threads: int) -> contextlib.AbstractContextManager[ModuleType | None]:
        """The block in which the batches run: a :func:`ray_session` of ``workers * threads`` CPUs
        (``ray``), or nothing to connect (``local``: ``None``)."""
        if self.kind == "ray":
            return ray_session(self.address, self.workers * threads)
        return contextlib.nullcontext()


def tune_executor(
    kind: str = "local", address: str | None = None, workers: int | None = None, *, threads: int = 1
) -> TuneExecutor:
    """Validate ``--executor``, ``--address`` and ``--workers`` of ``bench tune`` (``threads``: each
    batch's torch threads; the default workers are this machine's CPUs over them, at least 1). With
    ``ray`` Ray must be importable (:func:`import_ray`).

    Nothing is connected to: an address is checked for its form only (:class:`RayAddress`); whether
    it answers is checked when the session opens (:func:`ray_session`).

    Raises
    ------
    ConfigError
        On ``threads`` outside ``[1, MAX_THREADS]``, an unknown executor, an address or workers without
        ``ray``, an address that is not ``HOST:PORT`` or ``ray://HOST:PORT``, workers outside
        ``[1, MAX_THREADS]``, or ``ray`` where Ray is not installed (with the command that installs it).
    """
    threads = validate.threads(threads, "--threads")
    check_executor(kind)
    address = check_address(kind, address)
    if workers is None:
        workers = max(1, (os.cpu_count() or 1) // threads)
    elif kind != "ray":
        raise ConfigError("--workers is the number of batches in flight on Ray: give it with --executor ray")
    workers = validate.integer(workers, "--workers", low=1, high=MAX_THREADS)
    if kind == "ray":
        import_ray()
    return TuneExecutor(kind, address, workers)
