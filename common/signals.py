"""Signals: SIGTERM is handled like Ctrl-C, and short critical sections are shielded from both.

``bench`` turns SIGTERM into :class:`Terminated`, a ``KeyboardInterrupt``, so that one clean-up path
(the ``except BaseException`` of :mod:`common.atomic`, worker shut-down in sweeps) runs for both
signals, and the command line prints one line instead of a traceback.

Python runs a signal's handler in the main thread between two bytecodes, wherever it is, and an
exception raised inside a hook that the interpreter calls for its own bookkeeping is printed as
"Exception ignored in ..." and dropped. A fork runs such hooks in the parent (``logging`` releases
its lock there), so a Ctrl-C that came while ``bench sweep`` forked its manager or a worker was lost,
and the sweep trained to its end. Processes are therefore started under :func:`shielded`, which
holds interrupts back in this module's handlers (:func:`install_interrupt_handlers`,
:func:`init_worker`), not only in the signal mask: the mask is the main thread's, and the kernel
gives a signal the main thread blocks to another thread (tqdm's monitor, a pool's), after which its
Python handler runs in the main thread all the same.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from multiprocessing.managers import SyncManager
from multiprocessing.pool import AsyncResult, Pool
from multiprocessing.process import BaseProcess
from types import FrameType
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

INTERRUPT_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_held: list[int] | None = None
"""The interrupts that arrived during the :func:`shielded` block under way (``None`` outside one),
which this module's handlers record here instead of acting on them."""


class Terminated(KeyboardInterrupt):
    """SIGTERM arrived; raised where Python raises ``KeyboardInterrupt`` for SIGINT."""

    signum = signal.SIGTERM


def _hold(signum: int) -> bool:
    """Record ``signum`` for the end of the shielded block under way; ``False`` outside one."""
    if _held is None:
        return False
    _held.append(signum)
    return True


def _interrupt(signum: int, frame: FrameType | None) -> None:
    if _hold(signum):
        return
    if signum == signal.SIGTERM:
        raise Terminated(f"signal {signal.Signals(signum).name}")
    raise KeyboardInterrupt


def install_interrupt_handlers() -> None:
    """Make SIGTERM raise :class:`Terminated` and SIGINT ``KeyboardInterrupt`` (as Python's own
    handler does) in the main thread, both held back by :func:`shielded` (no-op elsewhere). SIGINT
    is left alone where Python found it ignored (a background job of a shell)."""
    if threading.current_thread() is not threading.main_thread():
        return
    signal.signal(signal.SIGTERM, _interrupt)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupt)


def _exit_quietly(signum: int, frame: FrameType | None) -> None:
    if _hold(signum):
        return
    signal.signal(signum, signal.SIG_IGN)  # a second one must not cut the clean-up of the first
    raise SystemExit(128 + signum)


def _forget_parent_block() -> None:
    global _held
    _held = None  # a process forked inside a shielded block is not inside it


os.register_at_fork(after_in_child=_forget_parent_block)


def _take_interrupts() -> None:
    """Initialiser of a process started under :func:`shielded`, which it inherits in its signal
    mask: it gets interrupts again (one sent to it meanwhile arrives now)."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, INTERRUPT_SIGNALS)


def init_worker() -> None:
    """Initialiser of a worker process: Ctrl-C (which reaches every process of the terminal's group)
    is left to the parent, which terminates the workers with SIGTERM; SIGTERM raises ``SystemExit``,
    so the worker's clean-up runs and it ends without printing a traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _exit_quietly)
    _take_interrupts()


class WorkerDiedError(RuntimeError):
    """A worker process of :func:`worker_pool` ended while the pool was open: the task it held is lost."""


POLL_S = 0.5
"""Seconds between two looks at the workers while a :class:`WorkerPool` waits for results."""


class WorkerPool:
    """A ``multiprocessing.Pool`` whose waits notice a worker that died (:class:`WorkerDiedError`).

    ``multiprocessing.Pool`` replaces a worker that dies (a crash in native code that aborts it, an
    out-of-memory kill) and never completes the task that worker held, so its ``map`` would wait for
    good (``concurrent.futures`` raises ``BrokenProcessPool`` instead, but cannot stop running tasks:
    :func:`worker_pool`). Every wait here looks at the workers every :data:`POLL_S` s; a worker of
    the pool never ends while the pool is open, so one that has an exit status died.

    Parameters
    ----------
    pool : multiprocessing.pool.Pool
    workers : list of multiprocessing.process.BaseProcess
        The pool's processes, as it started them.
    """

    def __init__(self, pool: Pool, workers: list[BaseProcess]) -> None:
        self.pool = pool
        self.workers = workers

    def check(self) -> None:
        """Raise :class:`WorkerDiedError` where a worker has ended (call it between waits)."""
        for process in self.workers:
            code = process.exitcode
            if code is not None:
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit status {code}"
                raise WorkerDiedError(
                    f"a worker process (pid {process.pid}) died ({how}) and took its task with it, so "
                    "the work stopped here; native code that crashed (a solver, torch) or an "
                    "out-of-memory kill does this. What was finished is kept: rerun to resume"
                )

    def map(self, func: Callable[[T], R], items: Iterable[T], chunksize: int = 1) -> list[R]:
        """``Pool.map``, raising :class:`WorkerDiedError` instead of waiting for a lost task."""
        return self._get(self.pool.map_async(func, items, chunksize))

    def imap_unordered(self, func: Callable[[T], R], items: Iterable[T]) -> Iterator[R]:
        """``Pool.imap_unordered``, raising :class:`WorkerDiedError` instead of waiting for a lost task."""
        results = self.pool.imap_unordered(func, items)
        while True:
            try:
                yield results.next(timeout=POLL_S)
            except multiprocessing.TimeoutError:
                self.check()
            except StopIteration:
                return

    def apply_async(self, func: Callable[..., R], args: tuple[Any, ...] = ()) -> AsyncResult[R]:
        """``Pool.apply_async``; a caller that waits on the result calls :meth:`check` between waits."""
        return self.pool.apply_async(func, args)

    def apply(self, func: Callable[..., R], args: tuple[Any, ...] = ()) -> R:
        """``Pool.apply``, raising :class:`WorkerDiedError` instead of waiting for a lost task."""
        return self._get(self.pool.apply_async(func, args))

    def _get(self, result: AsyncResult[R]) -> R:
        """``result.get()``, looking at the workers every :data:`POLL_S` s while it is not ready."""
        while not result.ready():
            result.wait(POLL_S)
            if not result.ready():
                self.check()
        return result.get()


@contextlib.contextmanager
def worker_pool(processes: int, *, start_method: str | None = None) -> Iterator[WorkerPool]:
    """A ``multiprocessing.Pool`` of ``processes`` workers (initialised by :func:`init_worker`) that
    is closed and joined when the block ends, and terminated at once when it raises, an interrupt
    included: each worker gets SIGTERM and runs its clean-up. It comes as a :class:`WorkerPool`,
    whose waits raise :class:`WorkerDiedError` where a worker dies rather than wait for its task.

    ``multiprocessing.Pool`` rather than ``concurrent.futures``: its ``terminate()`` stops running
    tasks, where ``ProcessPoolExecutor``'s workers would finish every queued task after an interrupt.
    ``start_method`` picks a context (``"fork"`` lets the workers inherit the parent's objects). The
    pool is made under :func:`shielded` (an interrupt meanwhile terminates it once it is made), so
    that an interrupt is neither lost in a fork nor leaves workers behind a half-made pool.
    """
    context = multiprocessing.get_context(start_method)
    before = set(multiprocessing.active_children())
    pool: Pool | None = None
    try:
        with shielded():
            pool = context.Pool(processes, initializer=init_worker)
            workers = [p for p in multiprocessing.active_children() if p not in before]
        yield WorkerPool(pool, workers)
        pool.close()
    except BaseException:
        if pool is not None:
            _terminate(pool, before)
        raise
    finally:
        if pool is not None:
            pool.join()


TERM_AGAIN_S = 0.5
"""Seconds between the SIGTERMs that the workers of a terminated pool get until they are gone."""


def _terminate(pool: Pool, before: set[BaseProcess]) -> None:
    """``pool.terminate()``, while the processes started since ``before`` (its workers) get SIGTERM
    again every :data:`TERM_AGAIN_S` until it returns.

    ``terminate()`` takes the lock of the pool's task queue, keeps it and waits for every worker; a
    worker waiting for that lock ends only by its SIGTERM. If that came just before the worker
    began to wait, CPython's lock looks for signals only when its wait is interrupted, so the
    worker never saw it and both waited for good: a few pools in a hundred, made and terminated at
    once in a loop here, as a sweep interrupted while it starts is. The next SIGTERM interrupts
    the wait; a worker in its clean-up ignores the rest (:func:`init_worker`).
    """
    done = threading.Event()

    def term_again() -> None:
        while not done.wait(TERM_AGAIN_S):
            for process in multiprocessing.active_children():
                if process not in before:
                    process.terminate()

    helper = threading.Thread(target=term_again, name="worker_pool-terminate", daemon=True)
    helper.start()
    try:
        pool.terminate()
    finally:
        done.set()
        helper.join()


def picklable(value: object) -> bool:
    """Whether ``value`` can travel to a worker of :func:`worker_pool` (a plant or designer made in
    a script, with a lambda in it, cannot: its callers then do the work in this process)."""
    import pickle

    try:
        pickle.dumps(value)
    except (pickle.PicklingError, TypeError, AttributeError):
        return False
    return True


def start_method() -> str | None:
    """``"fork"`` where the platform has it (the workers import nothing again), else the default."""
    return "fork" if "fork" in multiprocessing.get_all_start_methods() else None


@contextlib.contextmanager
def sync_manager(*, start_method: str | None = None) -> Iterator[SyncManager]:
    """A started ``multiprocessing`` manager (``multiprocessing.Manager()``: queues and the like that
    workers of :func:`worker_pool` share), shut down when the block ends. Started under
    :func:`shielded` as the pool is; its server process ignores SIGINT (``multiprocessing`` sees to
    that) and ends on SIGTERM."""
    manager = SyncManager(ctx=multiprocessing.get_context(start_method))
    started = False
    try:
        with shielded():
            manager.start(_take_interrupts)
            started = True
        yield manager
    finally:
        if started:
            manager.shutdown()


def exit_status(exc: KeyboardInterrupt) -> int:
    """The shell's status for death by the signal: 128 + its number (130 for SIGINT, 143 for SIGTERM)."""
    return 128 + int(getattr(exc, "signum", signal.SIGINT))


def signal_name(exc: KeyboardInterrupt) -> str:
    """``SIGINT`` or ``SIGTERM``."""
    return signal.Signals(int(getattr(exc, "signum", signal.SIGINT))).name


@contextlib.contextmanager
def shielded() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back for the block (a rename and its bookkeeping, the start of a
    process, a clean-up), so that it is never cut in half; a signal that arrives meanwhile is
    delivered when the block ends, to the handler then in force.

    Held by this module's handlers where they are installed (the command line and its workers),
    whichever thread the kernel gives the signal to; another handler (Python's own for SIGINT,
    SIGTERM's default action) is held by the main thread's signal mask only, which a signal gets
    past through any other thread. A block inside another one is part of it. No-op outside the main
    thread, where no handler runs.
    """
    global _held
    if threading.current_thread() is not threading.main_thread() or _held is not None:
        yield
        return
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, ())  # the mask as it is, to restore
    _held = []
    try:
        signal.pthread_sigmask(signal.SIG_BLOCK, INTERRUPT_SIGNALS)
        yield
    finally:
        held, _held = _held or [], None  # no call in between, so no handler runs in between
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a signal the mask held is handled here
        for signum in dict.fromkeys(held):
            signal.raise_signal(signum)
