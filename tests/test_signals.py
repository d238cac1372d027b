"""Interrupts and the processes of a sweep (``common.signals``).

Each case runs in a process of its own, with ``bench``'s handlers installed as the command line
installs them, and a second thread, as ``bench sweep`` has one (tqdm's monitor): the kernel gives
a signal that the main thread blocks to that thread. A signal is sent from an at-fork hook of the
parent, and the hook goes on for a moment: that is a Ctrl-C that arrives while a process is forked,
whose handler then runs inside the hook, where Python drops what it raises. The last case is a
worker that does not see its first SIGTERM.
"""

from __future__ import annotations

import faulthandler
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

CHILD = textwrap.dedent(
    """
    import multiprocessing, os, signal, sys, threading, time
    from common.signals import install_interrupt_handlers, shielded, sync_manager, worker_pool

    install_interrupt_handlers()
    threading.Thread(target=time.sleep, args=(60,), daemon=True).start()
    case, signum = sys.argv[1], int(sys.argv[2])
    forks = [0]

    def send(at_fork):
        forks[0] += 1
        if forks[0] == at_fork:
            os.kill(os.getpid(), signum)
            time.sleep(0.2)  # the handler runs here, if it is not held back

    def miss_one_sigterm(marker):
        missed = []

        def handler(signum, frame):
            if missed:
                raise SystemExit(128 + signum)
            missed.append(signum)  # as one that came just before the worker began to wait

        signal.signal(signal.SIGTERM, handler)
        open(marker, "w").close()
        time.sleep(60)

    try:
        if case == "missed-sigterm":
            with worker_pool(1) as pool:
                pool.apply_async(miss_one_sigterm, (sys.argv[3],))
                while not os.path.exists(sys.argv[3]):
                    time.sleep(0.01)
                raise KeyboardInterrupt
        elif case == "shielded":
            with shielded():
                send(1)
                print("the block ran to its end")
        else:
            os.register_at_fork(after_in_parent=lambda: send(int(case)))
            with sync_manager() as manager, worker_pool(2) as pool:
                manager.Queue()
                print("not interrupted:", pool.apply(abs, (-3,)))
        print("the interrupt was lost")
    except KeyboardInterrupt as exc:
        print("raised", type(exc).__name__)
    print("processes left:", len(multiprocessing.active_children()))
    """
)


def _child(case: str, signum: int, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", CHILD, case, str(int(signum)), *args],
        capture_output=True,
        text=True,
        timeout=30,
    )


@pytest.mark.parametrize(
    ("at_fork", "signum", "raised"),
    [
        (1, signal.SIGINT, "KeyboardInterrupt"),
        (2, signal.SIGTERM, "Terminated"),
        (3, signal.SIGINT, "KeyboardInterrupt"),
    ],
    ids=["manager", "first-worker", "second-worker"],
)
def test_an_interrupt_while_the_manager_or_a_worker_is_forked_is_raised_and_leaves_no_process(
    at_fork, signum, raised
):
    done = _child(str(at_fork), signum)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == [f"raised {raised}", "processes left: 0"], done.stderr
    assert "Exception ignored" not in done.stderr, done.stderr


@pytest.mark.parametrize(
    ("signum", "raised"),
    [(signal.SIGINT, "KeyboardInterrupt"), (signal.SIGTERM, "Terminated")],
    ids=["SIGINT", "SIGTERM"],
)
def test_a_shielded_block_runs_to_its_end_and_the_signal_is_raised_after_it(signum, raised):
    done = _child("shielded", signum)
    assert done.stdout.splitlines() == ["the block ran to its end", f"raised {raised}", "processes left: 0"]
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_a_worker_that_missed_its_sigterm_gets_another_until_it_is_gone(tmp_path):
    """What a SIGTERM that came just before a worker began to wait for the pool's lock did: the
    worker went on waiting, and ``Pool.terminate()`` waited for it (``common.signals._terminate``)."""
    done = _child("missed-sigterm", signal.SIGTERM, str(tmp_path / "started"))
    assert done.stdout.splitlines() == ["raised KeyboardInterrupt", "processes left: 0"], done.stderr
    assert done.returncode == 0 and done.stderr == "", done.stderr


def _crash_on(item: int) -> int:
    """A task that kills its worker as native code that crashes does (glibc's abort), on item 1."""
    if item == 1:
        faulthandler.disable()  # pytest's, inherited by the fork: no stack dump on the abort
        os.abort()
    return item


@pytest.mark.parametrize("how", ["map", "imap_unordered", "apply"])
def test_a_worker_that_dies_raises_worker_died_instead_of_waiting_for_its_task(how):
    """``multiprocessing.Pool`` replaces a dead worker and never completes the task it held: a plain
    ``Pool.map`` waited for good (a design tune on the pendulum, one worker aborted by a heap check).
    Each wait of :class:`common.signals.WorkerPool` raises, and the pool's processes are gone."""
    from common.signals import POLL_S, WorkerDiedError, worker_pool

    before = set(multiprocessing.active_children())
    start = time.monotonic()
    with pytest.raises(WorkerDiedError, match=r"died \(killed by SIGABRT\).*rerun to resume"):
        with worker_pool(2, start_method="fork") as pool:
            if how == "map":
                pool.map(_crash_on, [0, 1, 2])
            elif how == "imap_unordered":
                list(pool.imap_unordered(_crash_on, [0, 1, 2]))
            else:
                pool.apply(_crash_on, (1,))
    assert time.monotonic() - start < 20 * POLL_S
    assert set(multiprocessing.active_children()) <= before


def test_the_pool_returns_what_its_workers_computed():
    from common.signals import worker_pool

    with worker_pool(2, start_method="fork") as pool:
        assert pool.map(abs, [-1, -2, 3]) == [1, 2, 3]
        assert sorted(pool.imap_unordered(abs, [-4, 5])) == [4, 5]
        assert pool.apply(abs, (-6,)) == 6


def test_the_command_line_reports_a_dead_worker_in_one_line_with_status_1(monkeypatch, capsys):
    import bench.cli as cli
    from common.signals import WorkerDiedError

    def crash(args, argv):
        raise WorkerDiedError("a worker process (pid 1) died (killed by SIGABRT)")

    monkeypatch.setitem(cli._COMMANDS, "list", crash)
    assert cli.main(["list"]) == cli.EXIT_FAILED
    assert capsys.readouterr().err == "bench: error: a worker process (pid 1) died (killed by SIGABRT)\n"
