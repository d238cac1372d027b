"""The ``bench report`` and ``bench check`` subcommands: render a folder's reports again, and compare a
run's metric table with a baseline: their options (:func:`add_parsers`) and what they print
(:data:`COMMANDS`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence

from bench.cli import options as cli_common

EXIT_REGRESSION = 1
"""``bench check`` found a regression."""


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``report`` and ``check`` to the ``bench`` subcommands ``sub``."""
    _report_parser(sub)
    _check_parser(sub)


def _report_parser(sub: argparse._SubParsersAction) -> None:
    """``bench report``: the reports of a folder, rendered again."""
    report = sub.add_parser(
        "report", help="render the reports of a run, robust, tune, comparison or reproduction folder again"
    )
    report.add_argument(
        "dir", type=cli_common.path, help="a folder written by bench run, robust, tune or reproduce"
    )
    report.add_argument("--title", default=None, help="report title (default: from the contents)")


def _check_parser(sub: argparse._SubParsersAction) -> None:
    """``bench check``: a run's metric table against a baseline."""
    check = sub.add_parser("check", help="compare a run's metric table with a baseline (regressions: exit 1)")
    check.add_argument(
        "dir", type=cli_common.path, help="a run directory written by bench run (or a metrics CSV)"
    )
    check.add_argument("--baseline", type=cli_common.path, required=True, help="a baseline metric table")
    check.add_argument(
        "--tolerances", type=cli_common.path, default=None, help="JSON/TOML file of abs/rel tolerances"
    )
    check.add_argument("--controllers", default=None, help="compare only these controllers, e.g. lqr,mpc")


def _report(args: argparse.Namespace) -> int:
    import reports
    from common import paths
    from common.errors import PathError

    try:
        paths.require(args.dir, "folder", kind="folder")
    except PathError as exc:
        raise PathError(f"{exc}; give a folder written by bench run, robust, tune or reproduce") from None
    if reports.is_reproduction(args.dir):
        written = reports.render_reproduction(args.dir, title=args.title)
    elif reports.is_robust(args.dir):
        written = reports.render_robust(args.dir, title=args.title)
    elif reports.is_comparison(args.dir):  # before is_tune: a comparison folder holds tune.json too
        written = reports.render_comparison(args.dir, title=args.title)
    elif reports.is_tune(args.dir):
        written = reports.render_tune(args.dir, title=args.title)
    else:
        written = reports.render(args.dir, title=args.title)
    print(f"rendered {len(written)} files in {args.dir}/: " + ", ".join(p.name for p in written[-2:]))
    return 0


def _check(args: argparse.Namespace) -> int:
    from bench.workflows.check import check, format_report

    result = check(args.dir, args.baseline, tolerances=args.tolerances, controllers=args.controllers)
    print(format_report(result))
    return 0 if result.ok else EXIT_REGRESSION


COMMANDS: dict[str, Callable[[argparse.Namespace, Sequence[str]], int]] = {
    "report": lambda args, argv: _report(args),
    "check": lambda args, argv: _check(args),
}
"""The handlers of this module's subcommands: ``(parsed arguments, command line) -> exit status``."""
