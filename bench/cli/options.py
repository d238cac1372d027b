"""What the ``bench`` subcommand modules share: the options several subcommands take (as argparse
parent parsers), the path type of their options, the progress rule, the recorded command line and
the line that says where results went.

Light to import (no pandas, torch or Gymnasium): ``bench --help`` builds every parser.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path


def _parent(*arguments: tuple[tuple[str, ...], dict[str, object]]) -> argparse.ArgumentParser:
    parent = argparse.ArgumentParser(add_help=False)
    for flags, settings in arguments:
        parent.add_argument(*flags, **settings)  # type: ignore[arg-type]
    return parent


PLANT = _parent((("--plant",), {"required": True, "help": "plant name (see `bench list`)"}))
"""The parent parser of the subcommands that act on one plant (``parents=[PLANT]``): one declaration."""
NO_PROGRESS = _parent((("--no-progress",), {"action": "store_true", "help": "hide the progress bars"}))
"""The parent parser of the subcommands with a progress bar: one declaration of ``--no-progress``."""


def path(text: str) -> Path:
    """An argparse ``type`` for paths, through the one validator (argparse then exits 2)."""
    from common import validate
    from common.errors import ConfigError

    try:
        return validate.path(text, "it")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def integer(text: str) -> int:
    """An argparse ``type`` for integers, through the one validator: plain ASCII digits, so that
    ``1_0`` and digits of other scripts are refused as :func:`common.validate.integer` refuses them
    (``int`` reads them as 10 and 1). The range is checked where the value is used."""
    from common import validate
    from common.errors import ConfigError

    try:
        return validate.integer(text, "the value")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def overrides(help_text: str) -> argparse.ArgumentParser:
    """The parent parser of ``--set KEY=VALUE`` (repeatable, into ``args.overrides``): one declaration
    of the option, with the help of the keys the subcommand takes."""
    settings: dict[str, object] = {
        "dest": "overrides",
        "action": "append",
        "default": [],
        "metavar": "KEY=VALUE",
    }
    return _parent((("--set",), settings | {"help": help_text}))


def store(help_text: str) -> argparse.ArgumentParser:
    """The parent parser of ``--store DIR`` (a model store, through the one path validator)."""
    return _parent((("--store",), {"type": path, "default": None, "help": help_text}))


def steps(help_text: str) -> argparse.ArgumentParser:
    """The parent parser of ``--steps N`` (``None`` where not given: the subcommand's default)."""
    return _parent((("--steps",), {"type": integer, "default": None, "help": help_text}))


THREADS = _parent(
    (("--threads",), {"type": integer, "default": 1, "help": "torch threads (default 1; recorded)"})
)
"""The parent parser of ``--threads N`` of the subcommands that train."""


def command_line(argv: Sequence[str]) -> str:
    """The command as the user typed it (recorded in what it writes)."""
    return shlex.join(["bench", *argv])


def progress(args: argparse.Namespace) -> bool:
    """Whether to show progress bars: not with ``--no-progress``, and only on a terminal."""
    return not args.no_progress and sys.stderr.isatty()


def wrote(asked: Path, published: Path, files: str) -> None:
    """Say where the results went, and why if that is not where they were asked for."""
    if published != asked:
        print(f"note: {asked} was created by another command meanwhile; these results went to {published}")
    print(f"wrote {published}/ ({files})")
