"""Signals: SIGTERM is handled like Ctrl-C, and short critical sections are shielded from both.

``bench`` turns SIGTERM into :class:`Terminated`, a ``KeyboardInterrupt``, so that one clean-up path
(the ``except BaseException`` of :mod:`common.atomic`, worker shut-down in sweeps) runs for both
signals, and the command line prints one line instead of a traceback.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
import threading
from collections.abc import Iterator
from multiprocessing.pool import Pool
from types import FrameType

INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; raised where Python raises ``KeyboardInterrupt`` for SIGINT."""

    signum = signal.SIGTERM


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated(f"signal {signal.Signals(signum).name}")


def install_terminate_handler() -> None:
    """Make SIGTERM raise :class:`Terminated` in the main thread (no-op elsewhere)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)


def _exit_quietly(signum: int, frame: FrameType | None) -> None:
    signal.signal(signum, signal.SIG_IGN)  # a second one must not cut the clean-up of the first
    raise SystemExit(128 + signum)


def init_worker() -> None:
    """Initialiser of a worker process: Ctrl-C (which reaches every process of the terminal's group)
    is left to the parent, which terminates the workers with SIGTERM; SIGTERM raises ``SystemExit``,
    so the worker's clean-up runs and it ends without printing a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_quietly)


@contextlib.contextmanager
def worker_pool(processes: int, *, start_method: str | None = None) -> Iterator[Pool]:
    """A ``multiprocessing.Pool`` of ``processes`` workers (initialised by :func:`init_worker`) that
    is closed and joined when the block ends, and terminated at once when it raises, an interrupt
    included: each worker gets SIGTERM and runs its clean-up.

    ``multiprocessing.Pool`` rather than ``concurrent.futures``: its ``terminate()`` stops running
    tasks, where ``ProcessPoolExecutor``'s workers would finish every queued task after an interrupt.
    ``start_method`` picks a context (``"fork"`` lets the workers inherit the parent's objects).
    """
    context = multiprocessing.get_context(start_method)
    pool = context.Pool(processes, initializer=init_worker)
    try:
        yield pool
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def exit_status(exc: KeyboardInterrupt) -> int:
    """The shell's status for death by the signal: 128 + its number (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def signal_name(exc: KeyboardInterrupt) -> str:
    """``SIGINT`` or ``SIGTERM``."""
    return signal.Signals(int(getattr(exc, "signum", signal.SIGINT))).name


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the block (a rename and its bookkeeping, a clean-up), so that
    it is never cut in half; a signal that arrives meanwhile is delivered when the block ends."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, INTERRUPT_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
