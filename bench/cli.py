"""The ``bench`` command line.

``bench list`` shows what can be run; ``bench run`` runs controllers on a plant, prints the metric
table and writes a run directory. Bad input exits with status 2 and a message that says what was
wrong and what is valid, without a traceback and without leaving a partial output directory.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bench",
        description="Compare a learned response-shaping controller with classical ones on the same plants.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser("list", help="list plants and controllers")
    run = sub.add_parser("run", help="run controllers on a plant and report the metrics")
    run.add_argument("--plant", required=True, help="plant name (see `bench list`)")
    run.add_argument(
        "--controllers", required=True, help="comma-separated controller names, e.g. place,lqr,mpc"
    )
    run.add_argument(
        "--steps", type=int, default=None, help="closed-loop horizon in samples (default: per plant)"
    )
    run.add_argument(
        "--out", type=Path, default=None, help="run directory to create (default: runs/<time>-<plant>)"
    )
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting, e.g. K=2, plant.dt=0.01, lqr.Q=10,1, mpc.horizon=20 (repeatable)",
    )
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser


def _list() -> int:
    from bench.config import FALLBACK_DEFAULTS, PLANT_DEFAULTS
    from controllers import CONTROLLERS
    from plants import list_plants, make_plant

    print("plants:")
    for name in list_plants():
        plant, d = make_plant(name), PLANT_DEFAULTS.get(name, FALLBACK_DEFAULTS)
        print(f"  {name:<14} {plant.description}  [default K={d.K:g}, steps={d.steps}]")
    print("controllers:")
    for entry in CONTROLLERS.values():
        kind = "model-based" if entry.model_based else "model-free"
        print(f"  {entry.name:<14} {entry.description} ({kind})")
    return 0


def format_table(metrics: pd.DataFrame) -> str:
    """The metric table as aligned text (NaN as a dash)."""
    cols = [
        "controller",
        "Tr",
        "Tr_10_90",
        "Ts",
        "O",
        "SSE",
        "CE_abs",
        "CE_sq",
        "IAE",
        "sat_frac",
        "step_ms_median",
        "failed_steps",
    ]
    table = metrics[cols].rename(
        columns={
            "Tr": "Tr[s]",
            "Tr_10_90": "Tr10-90[s]",
            "Ts": "Ts[s]",
            "O": "O[%]",
            "SSE": "SSE[%]",
            "step_ms_median": "ms/step",
        }
    )
    text = table.to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—")
    notes = [f"  {c}: {n}" for c, n in zip(metrics["controller"], metrics["notes"], strict=True) if n]
    return text + ("\nnotes:\n" + "\n".join(notes) if notes else "")


def _run(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.config import resolve
    from bench.runner import default_out_dir, run

    config = resolve(args.plant, args.controllers, steps=args.steps, overrides=args.overrides)
    out = args.out if args.out is not None else default_out_dir(config.plant)
    command = shlex.join(["bench", *argv])
    progress = not args.no_progress and sys.stderr.isatty()
    result = run(config, out, command=command, progress=progress)
    plant = result.plant
    print(
        f"plant {plant.name}: x0={list(plant.x0)} -> y_ref={list(plant.y_ref)}, K={config.spec.K:g}, "
        f"{config.steps} steps of {plant.dt:g} s"
    )
    print(format_table(result.metrics))
    print(f"wrote {out}/ (metrics.csv, trajectories.csv, report.md, report.html)")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``bench`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    from bench.harness import NonFiniteCommandError
    from plants import ConfigError

    try:
        if args.command == "list":
            return _list()
        return _run(args, argv)
    except ConfigError as exc:
        print(f"bench: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except NonFiniteCommandError as exc:
        print(f"bench: run failed: {exc}", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
