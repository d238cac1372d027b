"""Where the tasks of ``bench sweep`` and ``bench tune`` run: the executors' names, and a Ray session.

``local`` runs them on this machine (processes for a sweep, this process for a tune); ``ray`` sends
them to Ray workers (the optional extra ``.[ray]``): those of a local Ray instance started for the
command and shut down after it, or of a running cluster named by its address.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from common.errors import ConfigError

EXECUTORS = ("local", "ray")
RAY_INSTALL = "pip install -c constraints.txt -e '.[ray]'"
"""The command that installs Ray at the pinned version."""


def check_executor(name: str) -> str:
    """``name`` if it is an executor, else :class:`ConfigError` listing the valid ones."""
    if name not in EXECUTORS:
        raise ConfigError(f"unknown executor {name!r}; valid: {', '.join(EXECUTORS)}")
    return name


def import_ray() -> ModuleType:
    """The ``ray`` module; :class:`ConfigError` with the install command where Ray is not installed."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray: {RAY_INSTALL}") from None
    return ray


@contextmanager
def ray_session(address: str | None, num_cpus: int) -> Iterator[ModuleType]:
    """Ray, connected for the block: to the cluster at ``address``, or to a local instance of
    ``num_cpus`` CPUs started here (no dashboard, workers' output not forwarded) and shut down when
    the block ends. A session already connected (e.g. by a caller's ``ray.init``) is used as it is
    and left open.

    The caller's SIGTERM handler stays in force (:mod:`common.signals`): ``ray.init`` replaces it (its
    own exits at once, its core worker's aborts the process), so it is put back, and what it raises
    is raised (Ray's ``wait`` and ``get`` turn an exception raised by a signal handler into a plain
    ``KeyboardInterrupt``). So SIGTERM runs the caller's clean-up as Ctrl-C does, and ends as SIGTERM.
    """
    ray = import_ray()
    if ray.is_initialized():
        yield ray
        return
    where: dict[str, Any] = {"address": address} if address else {"num_cpus": num_cpus}
    main = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM) if main else None
    ray.init(include_dashboard=False, log_to_driver=False, **where)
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


def tune_executor(
    kind: str = "local", address: str | None = None, workers: int | None = None, *, threads: int = 1
) -> TuneExecutor:
    """Validate ``--executor``, ``--address`` and ``--workers`` of ``bench tune`` (``threads``: each
    batch's torch threads; the default workers are this machine's CPUs over them, at least 1). With
    ``ray`` Ray must be importable (:func:`import_ray`).

    Raises
    ------
    ConfigError
        On an unknown executor, an address or workers without ``ray``, workers outside
        ``[1, MAX_THREADS]``, or ``ray`` where Ray is not installed (with the command that installs it).
    """
    import os

    from common import validate
    from common.limits import MAX_THREADS

    check_executor(kind)
    if address is not None:
        if kind != "ray":
            raise ConfigError("--address is the address of a Ray cluster: give it with --executor ray")
        address = validate.text(address, "--address")
    if workers is None:
        workers = max(1, (os.cpu_count() or 1) // threads)
    elif kind != "ray":
        raise ConfigError("--workers is the number of batches in flight on Ray: give it with --executor ray")
    workers = validate.integer(workers, "--workers", low=1, high=MAX_THREADS)
    if kind == "ray":
        import_ray()
    return TuneExecutor(kind, address, workers)
