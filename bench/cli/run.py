"""The ``bench run`` and ``bench robust`` subcommands: their options (:func:`add_parsers`) and what
they print (:data:`COMMANDS`).

``bench run`` runs controllers on a plant (one episode of a scenario, by default the nominal one),
prints the metric table and writes a run directory; ``bench robust`` runs them on many episodes of a
scenario, judged on a specification. Light to import: each handler imports what it needs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from bench.cli import options as cli_common
from controllers.registry import SHOWN

if TYPE_CHECKING:
    import pandas as pd


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``run`` and ``robust`` to the ``bench`` subcommands ``sub``."""
    _run_parser(sub)
    _robust_parser(sub)


def _run_parser(sub: argparse._SubParsersAction) -> None:
    """``bench run``: controllers on one episode of a scenario (the nominal one by default)."""
    run = sub.add_parser(
        "run",
        parents=[
            cli_common.PLANT,
            cli_common.NO_PROGRESS,
            cli_common.steps("closed-loop horizon in samples (default: per plant)"),
            cli_common.overrides(
                "override a setting, e.g. K=2, plant.dt=0.01, lqr.Q=10,1, mpc.horizon=20 (repeatable)"
            ),
        ],
        help="run controllers on a plant and report the metrics",
    )
    run.add_argument(
        "--controllers", required=True, help="comma-separated controller names, e.g. place,lqr,mpc"
    )
    run.add_argument(
        "--out",
        type=cli_common.path,
        default=None,
        help="run directory to create (default: runs/<time>-<plant>)",
    )
    run.add_argument(
        "--preset", default=None, help="paper preset (see `bench list`): sets K, horizon, TD3 policy"
    )
    run.add_argument(
        "--scenario",
        default="nominal",
        help="scenario whose episode runs: a library name (see `bench list`) or a .toml path "
        "(default nominal)",
    )
    run.add_argument("--seed", default=None, help="seed of the scenario's episodes (default 0)")
    run.add_argument("--episode", default="0", help="index of the episode that runs (default 0)")
    run.add_argument(
        "--truth",
        action="append",
        default=[],
        metavar="plant.PARAM=VALUE",
        help="set a parameter of the simulated plant only, not of the design (replays a --vary episode)",
    )


def _robust_parser(sub: argparse._SubParsersAction) -> None:
    """``bench robust``: many episodes of a scenario, judged on a specification."""
    robust = sub.add_parser(
        "robust",
        parents=[
            cli_common.PLANT,
            cli_common.NO_PROGRESS,
            cli_common.overrides("override a setting of the design, as in bench run (repeatable)"),
            cli_common.steps("closed-loop horizon in samples (default: per plant)"),
        ],
        help="run controllers on many episodes of a scenario and judge each on a specification",
    )
    robust.add_argument(
        "--controllers", required=True, help=f"comma-separated controller names, e.g. {SHOWN}"
    )
    robust.add_argument(
        "--scenario", required=True, help="a library scenario (see `bench list`) or a .toml path"
    )
    robust.add_argument("--episodes", default="20", help="episodes per controller (default 20)")
    robust.add_argument("--seed", default=None, help="seed of the episodes (default 0)")
    robust.add_argument(
        "--spec",
        default=None,
        help='success specification, e.g. "Ts<=3,O<=10,SSE<=2" (default SSE<=2; every episode must also '
        "settle within the horizon and not diverge)",
    )
    robust.add_argument(
        "--vary",
        action="append",
        default=None,
        metavar="plant.PARAM=LO:HI:N",
        help="robustness grid: N values of a parameter of the simulated plant only, e.g. plant.zeta=0.1:1:10",
    )
    robust.add_argument("--preset", default=None, help="paper preset: sets K, horizon, TD3 policy")
    robust.add_argument(
        "--workers",
        default=None,
        help="processes that run the episodes (default 2; 1 with --set threads=N > 1); same results",
    )
    robust.add_argument(
        "--out",
        type=cli_common.path,
        default=None,
        help="folder to create (default: runs/<time>-robust-<plant>)",
    )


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
    from bench.core.config import resolve
    from bench.core.runner import default_out_dir, run
    from common.atomic import require_fresh

    config = resolve(
        args.plant,
        args.controllers,
        steps=args.steps,
        preset=args.preset,
        overrides=args.overrides,
        scenario=args.scenario,
        seed=args.seed,
        episode=args.episode,
        truth=args.truth,
    )
    out = args.out if args.out is not None else default_out_dir(config.plant)
    require_fresh(out)  # before the simulation, not only when writing
    command = cli_common.command_line(argv)
    progress = cli_common.progress(args)
    result = run(config, out, command=command, progress=progress)
    plant, episode = result.plant, result.episode
    assert episode is not None
    where = "" if config.scenario.name == "nominal" else f"scenario {config.scenario.name}, "
    if where:
        where += f"seed {config.seed}, episode {config.episode}; "
    print(
        f"plant {plant.name}: {where}x0={episode.x0.tolist()} -> y_ref={episode.reference.tolist()}, "
        f"K={config.target.K:g}, {config.steps} steps of {plant.dt:g} s"
    )
    print(format_table(result.metrics))
    assert result.out is not None
    cli_common.wrote(out, result.out, "metrics.csv, trajectories.csv, report.md, report.html")
    return 0


def _robust(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.core.runner import default_out_dir
    from bench.core.spec import DEFAULT_SPEC
    from bench.workflows.robust import WORKERS, format_robust, resolve_robust, robust
    from common.atomic import require_fresh

    config = resolve_robust(
        args.plant,
        args.controllers,
        scenario=args.scenario,
        episodes=args.episodes,
        seed=args.seed,
        spec=DEFAULT_SPEC if args.spec is None else args.spec,
        vary=args.vary,
        steps=args.steps,
        preset=args.preset,
        overrides=args.overrides,
        workers=WORKERS if args.workers is None else args.workers,
    )
    out = args.out if args.out is not None else default_out_dir(f"robust-{config.run.plant}")
    require_fresh(out)  # before the episodes, not only when writing
    progress = cli_common.progress(args)
    result, written = robust(config, out, command=cli_common.command_line(argv), progress=progress)
    print(format_robust(result))
    assert written is not None
    cli_common.wrote(
        out, written, "metrics.csv, summary.csv, episodes.csv, trajectories.csv.gz, report.md, report.html"
    )
    return 0


COMMANDS: dict[str, Callable[[argparse.Namespace, Sequence[str]], int]] = {"run": _run, "robust": _robust}
"""The handlers of this module's subcommands: ``(parsed arguments, command line) -> exit status``."""
