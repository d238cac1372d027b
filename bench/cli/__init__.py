"""The ``bench`` command line: the one place that turns errors into exit statuses. It may import every
part of ``bench``; nothing imports it.

``bench list`` shows what can be run; ``bench run`` runs controllers on a plant (one episode of a
scenario, by default the nominal one), prints the metric table and writes a run directory;
``bench robust`` runs them on many episodes of a scenario, judged on a specification. Bad input
exits with status 2 and a message that says what was wrong and what is valid, without a traceback
and without leaving a partial output directory.

Each subcommand's options and handler live in a module of its own: :mod:`bench.cli.listing`,
:mod:`bench.cli.run` (``run``, ``robust``), :mod:`bench.cli.train` (``train``, ``sweep``,
``reproduce``, ``perf``), :mod:`bench.cli.report` (``report``, ``check``), :mod:`bench.cli.tune`;
this module assembles them (:func:`main`, :func:`console`).
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
from collections.abc import Callable, Sequence

from bench.cli import listing as list_cli
from bench.cli import report as report_cli
from bench.cli import run as run_cli
from bench.cli import train as train_cli
from bench.cli import tune as tune_cli
from bench.cli.run import format_table

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_PIPE", "console", "format_table", "main"]

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_PIPE = 128 + 13
"""Standard output was closed before everything was written: 128 + SIGPIPE (13 on Linux and macOS)."""


Handler = Callable[[argparse.Namespace, Sequence[str]], int]
"""A subcommand: ``(parsed arguments, command line) -> exit status``."""


def parser() -> argparse.ArgumentParser:
    """The ``bench`` command line, every subcommand and option (the docs' reference is generated from it)."""
    top = argparse.ArgumentParser(
        prog="bench",
        description="Compare a learned response-shaping controller with classical ones on the same plants.",
    )
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    list_cli.add_parser(sub)
    run_cli.add_parsers(sub)
    train_cli.add_parsers(sub)
    report_cli.add_parsers(sub)
    train_cli.add_perf_parser(sub)
    tune_cli.add_parser(sub)
    return top


_COMMANDS: dict[str, Handler] = {
    "list": lambda args, argv: list_cli.run_cli(args),
    **run_cli.COMMANDS,
    **train_cli.COMMANDS,
    **report_cli.COMMANDS,
    "tune": tune_cli.run_cli,
}

PATH_ERRNOS = frozenset(
    {
        errno.ENOENT,
        errno.ENOTDIR,
        errno.EISDIR,
        errno.EEXIST,
        errno.ENOTEMPTY,
        errno.EACCES,
        errno.EPERM,
        errno.EROFS,
        errno.ENAMETOOLONG,
        errno.ELOOP,
        errno.EINVAL,
    }
)
"""``OSError`` numbers that mean a bad path (exit 2); others (a full disk, an I/O error) exit 1."""


def main(argv: Sequence[str] | None = None) -> int:
    """The ``bench`` command line as a function (:func:`console` is the script); returns the exit status.

    Exit status: 0 done, 1 failed (or ``bench check`` found a regression), 2 bad input (a value,
    name, path or damaged file; the message says what is valid), 128 + N after signal N (130 for
    Ctrl-C, 143 for SIGTERM; what was being written is removed, what was finished stays), 141 when
    standard output was closed early (``bench list | head -1``; nothing printed), from which
    :func:`console` ends the process by that signal.
    """
    from common.signals import exit_status, install_interrupt_handlers, signal_name

    install_interrupt_handlers()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            args = parser().parse_args(argv)
            return _dispatch(args, argv)
        finally:
            sys.stdout.flush()  # a reader that left early shows here, where it is handled, not at exit
    except KeyboardInterrupt as exc:
        print(f"bench: interrupted ({signal_name(exc)}); unfinished output was removed", file=sys.stderr)
        return exit_status(exc)
    except BrokenPipeError:
        return _reader_gone()


def _reader_gone() -> int:
    """Standard output was closed early (``bench list | head -1``): end quietly, as SIGPIPE would.

    The recipe of the Python documentation (``signal``, "Note on SIGPIPE"): the rest of the output
    goes to ``os.devnull``, so that the interpreter's final flush does not fail again. The status is
    the shell's for death by SIGPIPE, 141, which :func:`console` turns into that death: what
    ``yes | head -1`` and git do. Not 0, because the output was not all delivered (a script under
    ``set -o pipefail`` must not take a cut listing for a complete one); nothing is printed, because
    the reader chose to stop and nothing went wrong.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return EXIT_PIPE


def _dispatch(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from common.signals import WorkerDiedError
    from plants import ConfigError

    try:
        return int(_COMMANDS[args.command](args, argv))
    except BrokenPipeError:
        raise  # the reader of standard output left: not an error (main)
    except ConfigError as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        # The mechanisms in common/ turn the path problems they meet into PathError (above); this
        # catches one raised by a library (matplotlib, torch, pandas) on a path we gave it.
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"bench: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT if exc.errno in PATH_ERRNOS else EXIT_FAILED
    except WorkerDiedError as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except MemoryError:
        message = "out of memory; ask for fewer steps or agents, or a shorter horizon"
        print(f"bench: error: {message}", file=sys.stderr)
        return EXIT_FAILED


def console() -> None:
    """The ``bench`` console script: :func:`main`, then exit with its status.

    After an interrupt (once the clean-up has run) the process ends by the same signal, with its
    default action, as the shell convention asks of an interrupted program (the shell shows 130
    after Ctrl-C, 143 after SIGTERM; Python itself ends so after an unhandled ``KeyboardInterrupt``).
    A signal that arrives once the command has finished is ignored: the work is complete and stored.
    Likewise after standard output was closed early (status 141): the process ends by SIGPIPE, as
    ``yes | head -1`` does.
    """
    from common.signals import INTERRUPT_SIGNALS, exit_status

    status: int | None = None
    try:
        status = main()
    except KeyboardInterrupt as exc:  # arrived after main's own handler, before the line above ended
        status = exit_status(exc) if status is None else status
    finally:
        for signum in INTERRUPT_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)
    if status - 128 in (*INTERRUPT_SIGNALS, EXIT_PIPE - 128):
        sys.stdout.flush()
        sys.stderr.flush()
        signal.signal(status - 128, signal.SIG_DFL)
        os.kill(os.getpid(), status - 128)
    sys.exit(status)
