"""The ``bench`` command line.

``bench list`` shows what can be run; ``bench run`` runs controllers on a plant (one episode of a
scenario, by default the nominal one), prints the metric table and writes a run directory;
``bench robust`` runs them on many episodes of a scenario, judged on a specification. Bad input
exits with status 2 and a message that says what was wrong and what is valid, without a traceback
and without leaving a partial output directory.
"""

from __future__ import annotations

import argparse
import errno
import os
import shlex
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pandas as pd

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1
EXIT_PIPE = 128 + 13
"""Standard output was closed before everything was written: 128 + SIGPIPE (13 on Linux and macOS)."""


def _path(text: str) -> Path:
    """An argparse ``type`` for paths, through the one validator (argparse then exits 2)."""
    from common import validate
    from common.errors import ConfigError

    try:
        return validate.path(text, "it")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="bench",
        description="Compare a learned response-shaping controller with classical ones on the same plants.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from bench import list_cli

    list_cli.add_parser(sub)
    run = sub.add_parser("run", help="run controllers on a plant and report the metrics")
    run.add_argument("--plant", required=True, help="plant name (see `bench list`)")
    run.add_argument(
        "--controllers", required=True, help="comma-separated controller names, e.g. place,lqr,mpc"
    )
    run.add_argument(
        "--steps", type=int, default=None, help="closed-loop horizon in samples (default: per plant)"
    )
    run.add_argument(
        "--out", type=_path, default=None, help="run directory to create (default: runs/<time>-<plant>)"
    )
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting, e.g. K=2, plant.dt=0.01, lqr.Q=10,1, mpc.horizon=20 (repeatable)",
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
    run.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    _robust_parser(sub)
    train = sub.add_parser(
        "train",
        help="train TD3 agents of one configuration (any plant, K and weights, or a preset) and store them",
    )
    train.add_argument("--plant", required=True, help="plant name (see `bench list`)")
    train.add_argument(
        "--preset",
        default=None,
        help="start from a paper preset, e.g. table1-1 (see `bench list`); default: the plant's K with the "
        "documented defaults",
    )
    train.add_argument(
        "--label",
        default=None,
        help="name of the design in the store (default: the preset's, or k<K>-<hash>)",
    )
    train.add_argument(
        "--seed", default="0", help="training seed, or seeds a,b,... trained one by one (sb3) or together"
    )
    train.add_argument(
        "--trainer", default="sb3", help="sb3 (the reference, default) or population (all seeds at once)"
    )
    train.add_argument(
        "--steps",
        type=int,
        default=None,
        help="environment steps (default: the preset's, else 150000); another length is stored apart",
    )
    train.add_argument("--threads", type=int, default=1, help="torch threads (default 1; recorded)")
    train.add_argument(
        "--scenario",
        default=None,
        help="train under a scenario (domain randomisation): a library name (see `bench list`) or a .toml "
        "path; each training episode draws its truth, start, reference and disturbances from it (the "
        "design name gets +<scenario>); default: the nominal plant",
    )
    train.add_argument(
        "--store",
        type=_path,
        default=None,
        help="model store directory (default: $BENCH_MODEL_STORE, else models/)",
    )
    train.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="K=2, reward.lambda1=0.5 (lambda1, lambda2, w1, w2), episode.steps=400 (random_init, init_low, "
        "init_high), a hyperparameter (actor_lr=3e-4) or the plant (plant.wn=2); repeatable",
    )
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    sweep = sub.add_parser("sweep", help="train what is missing for presets x seeds, evaluate, summarise")
    chosen = sweep.add_mutually_exclusive_group(required=True)
    chosen.add_argument("--presets", default=None, help="comma-separated presets, e.g. table1-1,table1-3")
    chosen.add_argument("--table", default=None, help="I, II, III or all")
    sweep.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds (default 0,1,2,3,4)")
    sweep.add_argument("--trainer", default="population", help="population (default) or sb3")
    sweep.add_argument("--executor", default="local", help="local processes (default) or ray")
    sweep.add_argument(
        "--address", default=None, help="address of a running Ray cluster (with --executor ray)"
    )
    sweep.add_argument("--controllers", default="td3,place,lqr,mpc", help="controllers evaluated per preset")
    sweep.add_argument(
        "--steps",
        type=int,
        default=None,
        help="training steps per agent (default: the preset's); another length is another agent, stored and "
        "evaluated apart",
    )
    sweep.add_argument(
        "--store", type=_path, default=None, help="model store (default: $BENCH_MODEL_STORE, else models/)"
    )
    sweep.add_argument(
        "--out", type=_path, default=None, help="output directory (default: runs/<time>-sweep)"
    )
    sweep.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    reproduce = sub.add_parser(
        "reproduce",
        help="the paper's Tables I-III: TD3 from the store beside the paper and classical designs",
    )
    reproduce.add_argument("--table", required=True, help="I, II, III or all")
    reproduce.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds (default 0,1,2,3,4)")
    reproduce.add_argument(
        "--trainer", default="population", help="whose stored agents (default population; sb3)"
    )
    reproduce.add_argument(
        "--store", type=_path, default=None, help="model store (default: $BENCH_MODEL_STORE, else models/)"
    )
    reproduce.add_argument(
        "--steps",
        type=int,
        default=None,
        help="training steps of the agents evaluated (default: the preset's); another length is "
        "another agent, stored and evaluated apart",
    )
    reproduce.add_argument(
        "--out", type=_path, default=None, help="output directory (default: runs/<time>-reproduce)"
    )
    reproduce.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    report = sub.add_parser("report", help="render the reports of a run, robust or reproduction folder again")
    report.add_argument("dir", type=_path, help="a folder written by bench run, robust or reproduce")
    report.add_argument("--title", default=None, help="report title (default: from the contents)")
    check = sub.add_parser("check", help="compare a run's metric table with a baseline (regressions: exit 1)")
    check.add_argument("dir", type=_path, help="a run directory written by bench run (or a metrics CSV)")
    check.add_argument("--baseline", type=_path, required=True, help="a baseline metric table")
    check.add_argument("--tolerances", type=_path, default=None, help="JSON/TOML file of abs/rel tolerances")
    check.add_argument("--controllers", default=None, help="compare only these controllers, e.g. lqr,mpc")
    perf = sub.add_parser("perf", help="measure performance figures (training throughput)")
    perf.add_argument("what", help="what to measure: training")
    perf.add_argument("--population", type=int, default=64, help="agents trained together (default 64)")
    perf.add_argument("--steps", type=int, default=2000, help="environment steps per agent and round")
    perf.add_argument("--rounds", type=int, default=3, help="alternating rounds of both trainers (median)")
    perf.add_argument("--threads", type=int, default=1, help="torch threads of both trainers (default 1)")
    perf.add_argument("--plant", default="first_order", help="plant (default first_order)")
    perf.add_argument("--preset", default="table1-1", help="preset (default table1-1)")
    from bench import tune_cli

    tune_cli.add_parser(sub)
    return parser


def _robust_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    robust = sub.add_parser(
        "robust", help="run controllers on many episodes of a scenario and judge each on a specification"
    )
    robust.add_argument("--plant", required=True, help="plant name (see `bench list`)")
    robust.add_argument(
        "--controllers", required=True, help="comma-separated controller names, e.g. td3,pid,place,lqr,mpc"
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
        default=None,
        metavar="plant.PARAM=LO:HI:N",
        help="robustness grid: N values of a parameter of the simulated plant only, e.g. plant.zeta=0.1:1:10",
    )
    robust.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a setting of the design, as in bench run (repeatable)",
    )
    robust.add_argument("--preset", default=None, help="paper preset: sets K, horizon, TD3 policy")
    robust.add_argument(
        "--steps", type=int, default=None, help="closed-loop horizon in samples (default: per plant)"
    )
    robust.add_argument(
        "--workers",
        default=None,
        help="processes that run the episodes (default 2; 1 with --set threads=N > 1); same results",
    )
    robust.add_argument(
        "--out", type=_path, default=None, help="folder to create (default: runs/<time>-robust-<plant>)"
    )
    robust.add_argument("--no-progress", action="store_true", help="hide the progress bar")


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
    command = shlex.join(["bench", *argv])
    progress = not args.no_progress and sys.stderr.isatty()
    result = run(config, out, command=command, progress=progress)
    plant, episode = result.plant, result.episode
    assert episode is not None
    where = "" if config.scenario.name == "nominal" else f"scenario {config.scenario.name}, "
    if where:
        where += f"seed {config.seed}, episode {config.episode}; "
    print(
        f"plant {plant.name}: {where}x0={episode.x0.tolist()} -> y_ref={episode.reference.tolist()}, "
        f"K={config.spec.K:g}, {config.steps} steps of {plant.dt:g} s"
    )
    print(format_table(result.metrics))
    assert result.out is not None
    _wrote(out, result.out, "metrics.csv, trajectories.csv, report.md, report.html")
    return 0


def _robust(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.robust import WORKERS, format_robust, resolve_robust, robust
    from bench.runner import default_out_dir
    from bench.spec import DEFAULT_SPEC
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
    progress = not args.no_progress and sys.stderr.isatty()
    result, written = robust(config, out, command=shlex.join(["bench", *argv]), progress=progress)
    print(format_robust(result))
    assert written is not None
    _wrote(
        out, written, "metrics.csv, summary.csv, episodes.csv, trajectories.csv.gz, report.md, report.html"
    )
    return 0


def _wrote(asked: Path, published: Path, files: str) -> None:
    """Say where the results went, and why if that is not where they were asked for."""
    if published != asked:
        print(f"note: {asked} was created by another command meanwhile; these results went to {published}")
    print(f"wrote {published}/ ({files})")


def _train(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.sweep import TRAINERS, parse_seeds
    from bench.training import resolve_training, train_and_store, train_population_and_store
    from controllers.td3.agent import run_command
    from plants import ConfigError

    if args.trainer not in TRAINERS:
        raise ConfigError(f"unknown trainer {args.trainer!r}; valid: {', '.join(TRAINERS)}")
    requests = [
        resolve_training(
            args.plant,
            args.preset,
            seed=seed,
            steps=args.steps,
            threads=args.threads,
            store=args.store,
            overrides=args.overrides,
            trainer=args.trainer,
            label=args.label,
            scenario=args.scenario,
        )
        for seed in parse_seeds(args.seed, "--seed")
    ]
    progress = not args.no_progress and sys.stderr.isatty()
    command = shlex.join(["bench", *argv])
    if args.trainer == "population":
        stored = train_population_and_store(requests, command=command, progress=progress)
    else:
        stored = [train_and_store(r, command=command, progress=progress) for r in requests]
    for request, (where, meta) in zip(requests, stored, strict=True):
        config = request.config
        print(
            f"seed {config.seed}: trained {meta['steps']} steps, {meta['episodes']} episodes in "
            f"{meta['training_seconds']:.1f} s ({meta['steps_per_second']:.0f} steps/s per agent, "
            f"{config.threads} thread(s)); mean return of the last 10 episodes: "
            f"{meta['final_return_mean10']}"
        )
        print(f"stored {where}/ (model.zip, metadata.json, curve.csv)")
        label = f"agent {request.key.label} (hash {config.hash()[:12]})"
        print(f"{label}; run it with: {run_command(config, request.key)}")
        if config.scenario is not None:
            robust = ["bench", "robust", "--plant", config.plant_name, "--scenario", args.scenario]
            robust += ["--controllers", f"td3,td3@{request.key.label}", "--set", f"K={config.K:g}"]
            if args.store is not None:
                robust += ["--set", f"td3@{request.key.label}.store={args.store}"]
            print(f"beside the nominal agent, on its scenario: {shlex.join(robust)}")
    return 0


def _reproduce(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.reproduce import CLASSICAL, reproduce, write_reproduction
    from bench.runner import default_out_dir
    from bench.sweep import make_plan
    from common.atomic import require_fresh

    plan = make_plan(
        presets_arg=None,
        table=args.table,
        seeds=args.seeds,
        trainer=args.trainer,
        controllers=",".join(("td3", *CLASSICAL)),
        store=args.store,
        steps=args.steps,
        command=shlex.join(["bench", *argv]),
    )
    out = args.out if args.out is not None else default_out_dir("reproduce")
    require_fresh(out)  # before the long part, not only when writing
    progress = not args.no_progress and sys.stderr.isatty()
    result = reproduce(plan, progress=progress)
    written = write_reproduction(result, out, command=shlex.join(["bench", *argv]))
    cmp = result.comparison
    print(
        f"{len(plan.keys())} agents: {result.trained} trained now, {len(plan.keys()) - result.trained} stored"
    )
    for table, rows in cmp.groupby("table", sort=False):
        judged = rows[rows["verdict"] != "not judged"]
        print(f"Table {table}: {(judged['verdict'] == 'match').sum()} of {len(judged)} judged metrics match")
    columns = ["preset", "metric", "paper", "median", "low", "high", "verdict"]
    print(cmp[columns].to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—"))
    _wrote(out, written, "report.md, report.html, metrics.csv, comparison.csv, trajectories.csv.gz")
    return 0


def _report(args: argparse.Namespace) -> int:
    import reports
    from plants import ConfigError

    if not args.dir.is_dir():
        raise ConfigError(
            f"{args.dir} is not a directory; give a folder written by bench run, robust, tune or reproduce"
        )
    if reports.is_reproduction(args.dir):
        written = reports.render_reproduction(args.dir, title=args.title)
    elif reports.is_robust(args.dir):
        written = reports.render_robust(args.dir, title=args.title)
    elif reports.is_tune(args.dir):
        written = reports.render_tune(args.dir, title=args.title)
    else:
        written = reports.render(args.dir, title=args.title)
    print(f"rendered {len(written)} files in {args.dir}/: " + ", ".join(p.name for p in written[-2:]))
    return 0


def _check(args: argparse.Namespace) -> int:
    from bench.check import check, format_report

    result = check(args.dir, args.baseline, tolerances=args.tolerances, controllers=args.controllers)
    print(format_report(result))
    return 0 if result.ok else EXIT_FAILED


def _perf(args: argparse.Namespace) -> int:
    from bench.training import measure_training
    from plants import ConfigError

    if args.what != "training":
        raise ConfigError(f"unknown measurement {args.what!r}; valid: training")
    result = measure_training(
        plant=args.plant,
        preset=args.preset,
        population=args.population,
        steps=args.steps,
        rounds=args.rounds,
        threads=args.threads,
        progress=print,
    )
    print(f"sb3: {result.sb3_median:.0f} steps/s (median)")
    rate, size = result.population_median, result.population
    print(f"population: {rate:.0f} aggregate agent-steps/s (median, P={size})")
    print(f"ratio: {result.ratio:.1f}")
    return 0


def _sweep(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.runner import default_out_dir
    from bench.sweep import evaluate, make_plan, train_missing, write_sweep
    from common.atomic import require_fresh

    plan = make_plan(
        presets_arg=args.presets,
        table=args.table,
        seeds=args.seeds,
        trainer=args.trainer,
        controllers=args.controllers,
        store=args.store,
        steps=args.steps,
        command=shlex.join(["bench", *argv]),
    )
    out = args.out if args.out is not None else default_out_dir("sweep")
    require_fresh(out)  # before the long part, not only when writing
    progress = not args.no_progress and sys.stderr.isatty()
    trained = train_missing(plan, executor=args.executor, address=args.address, progress=progress)
    total = len(plan.keys())
    print(f"{total} agents: {len(trained)} trained now, {total - len(trained)} found stored")
    results = evaluate(plan)
    written = write_sweep(plan, results, out, command=shlex.join(["bench", *argv]))
    _wrote(out, written, "results.csv, summary.csv, config.json")
    return 0


def _list(args: argparse.Namespace) -> int:
    from bench.list_cli import run_cli

    return run_cli(args)


def _tune(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.tune_cli import run_cli

    return run_cli(args, argv)


_COMMANDS = {
    "list": lambda args, argv: _list(args),
    "run": _run,
    "robust": _robust,
    "train": _train,
    "sweep": _sweep,
    "reproduce": _reproduce,
    "report": lambda args, argv: _report(args),
    "check": lambda args, argv: _check(args),
    "perf": lambda args, argv: _perf(args),
    "tune": lambda args, argv: _tune(args, argv),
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
    from common.signals import exit_status, install_terminate_handler, signal_name

    install_terminate_handler()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        try:
            args = _parser().parse_args(argv)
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


if __name__ == "__main__":
    console()
