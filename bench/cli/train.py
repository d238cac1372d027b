"""The subcommands that train agents or evaluate stored ones in bulk: ``bench train``, ``bench sweep``,
``bench reproduce`` and ``bench perf``: their options (:func:`add_parsers`) and what they print
(:data:`COMMANDS`).

Light to import (no torch): each handler imports what it needs.
"""

from __future__ import annotations

import argparse
import shlex
from collections.abc import Callable, Sequence

from bench.cli import options as cli_common


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``train``, ``sweep`` and ``reproduce`` to the ``bench`` subcommands ``sub`` (``perf``:
    :func:`add_perf_parser`, listed later in ``bench --help``)."""
    _train_parser(sub)
    _sweep_parser(sub)
    _reproduce_parser(sub)


def _train_parser(sub: argparse._SubParsersAction) -> None:
    """``bench train``: TD3 agents of one configuration, stored."""
    train = sub.add_parser(
        "train",
        parents=[
            cli_common.PLANT,
            cli_common.NO_PROGRESS,
            cli_common.steps(
                "environment steps (default: the preset's, else 150000); another length is stored apart"
            ),
            cli_common.THREADS,
            cli_common.store("model store directory (default: $BENCH_MODEL_STORE, else the user store)"),
            cli_common.overrides(
                "K=2, reward.lambda1=0.5 (lambda1, lambda2, w1, w2), episode.steps=400 (random_init, "
                "init_low, init_high), observation=integral (the error's integral observed too) or "
                "increment (the action moves the command), a hyperparameter (actor_lr=3e-4) or the plant "
                "(plant.wn=2); repeatable"
            ),
        ],
        help="train TD3 agents of one configuration (any plant, K and weights, or a preset) and store them",
    )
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
        "--workers",
        type=cli_common.integer,
        default=1,
        help="with --trainer population: processes, each training its share of the seeds single-threaded "
        "(needs --threads 1), to the same bits as one process (default 1)",
    )
    train.add_argument(
        "--scenario",
        default=None,
        help="train under a scenario (domain randomisation): a library name (see `bench list`) or a .toml "
        "path; each training episode draws its truth, start, reference and disturbances from it (the "
        "design name gets +<scenario>); default: the nominal plant",
    )


def _sweep_parser(sub: argparse._SubParsersAction) -> None:
    """``bench sweep``: presets x seeds, trained where missing, evaluated."""
    sweep = sub.add_parser(
        "sweep",
        parents=[
            cli_common.NO_PROGRESS,
            cli_common.steps(
                "training steps per agent (default: the preset's); another length is another agent, stored "
                "and evaluated apart"
            ),
            cli_common.store("model store (default: $BENCH_MODEL_STORE, else the user store)"),
        ],
        help="train what is missing for presets x seeds, evaluate, summarise",
    )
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
        "--out", type=cli_common.path, default=None, help="output directory (default: runs/<time>-sweep)"
    )


def _reproduce_parser(sub: argparse._SubParsersAction) -> None:
    """``bench reproduce``: the paper's tables from the stored agents."""
    reproduce = sub.add_parser(
        "reproduce",
        parents=[
            cli_common.NO_PROGRESS,
            cli_common.store("model store (default: $BENCH_MODEL_STORE, else the user store)"),
            cli_common.steps(
                "training steps of the agents evaluated (default: the preset's); another length is "
                "another agent, stored and evaluated apart"
            ),
        ],
        help="the paper's Tables I-III: TD3 from the store beside the paper and classical designs",
    )
    reproduce.add_argument("--table", required=True, help="I, II, III or all")
    reproduce.add_argument("--seeds", default="0,1,2,3,4", help="comma-separated seeds (default 0,1,2,3,4)")
    reproduce.add_argument(
        "--trainer", default="population", help="whose stored agents (default population; sb3)"
    )
    reproduce.add_argument(
        "--out", type=cli_common.path, default=None, help="output directory (default: runs/<time>-reproduce)"
    )


def add_perf_parser(sub: argparse._SubParsersAction) -> None:
    """``bench perf``: training throughput of both trainers."""
    perf = sub.add_parser("perf", help="measure performance figures (training throughput)")
    perf.add_argument("what", help="what to measure: training")
    perf.add_argument(
        "--population", type=cli_common.integer, default=64, help="agents trained together (default 64)"
    )
    perf.add_argument(
        "--steps", type=cli_common.integer, default=2000, help="environment steps per agent and round"
    )
    perf.add_argument(
        "--rounds", type=cli_common.integer, default=3, help="alternating rounds of both trainers (median)"
    )
    perf.add_argument(
        "--threads", type=cli_common.integer, default=1, help="torch threads of both trainers (default 1)"
    )
    perf.add_argument("--plant", default="first_order", help="plant (default first_order)")
    perf.add_argument("--preset", default="table1-1", help="preset (default table1-1)")


def _train(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.core.config import agent_run
    from bench.workflows.sweep import TRAINERS, parse_seeds
    from bench.workflows.training import resolve_training, train_and_store, train_population_and_store
    from common import validate
    from plants import ConfigError

    if args.trainer not in TRAINERS:
        raise ConfigError(f"unknown trainer {args.trainer!r}; valid: {', '.join(TRAINERS)}")
    workers = validate.threads(args.workers, "--workers")
    if workers > 1 and args.trainer != "population":
        raise ConfigError(f"--workers {workers} shards a population: it needs --trainer population")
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
    progress = cli_common.progress(args)
    command = cli_common.command_line(argv)
    if args.trainer == "population":
        stored = train_population_and_store(requests, command=command, progress=progress, workers=workers)
    else:
        stored = [train_and_store(r, command=command, progress=progress) for r in requests]
    for request, (where, meta, kept) in zip(requests, stored, strict=True):
        config = request.config
        print(
            f"seed {config.seed}: trained {meta['steps']} steps, {meta['episodes']} episodes in "
            f"{meta['training_seconds']:.1f} s ({meta['steps_per_second']:.0f} steps/s per agent, "
            f"{config.threads} thread(s)); mean return of the last 10 episodes: "
            f"{meta['final_return_mean10']}"
        )
        if kept:
            print(f"kept {where}/ (identical agent already stored; this training was discarded)")
        else:
            print(f"stored {where}/ (model.zip, metadata.json, curve.csv)")
        label = f"agent {request.key.label} (hash {config.hash()[:12]})"
        print(f"{label}; run it with: {agent_run(config, request.key.label, store=args.store).command()}")
        if config.scenario is not None:
            robust = ["bench", "robust", "--plant", config.plant_name, "--scenario", args.scenario]
            robust += ["--controllers", f"td3,td3@{request.key.label}", "--set", f"K={config.K:g}"]
            if args.store is not None:
                robust += ["--set", f"td3@{request.key.label}.store={args.store}"]
            print(f"beside the nominal agent, on its scenario: {shlex.join(robust)}")
    store = requests[0].store
    if len(store.layers) > 1:  # where no store was named: say where the agents went, and why there
        print(
            f"agents go to the user store {store.root} where no --store is given; the shipped store "
            f"{store.layers[1]} is read after it, never written"
        )
    return 0


def _sweep(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.core.runner import default_out_dir
    from bench.workflows.sweep import evaluate, make_plan, train_missing, write_sweep
    from common.atomic import require_fresh

    plan = make_plan(
        presets_arg=args.presets,
        table=args.table,
        seeds=args.seeds,
        trainer=args.trainer,
        controllers=args.controllers,
        store=args.store,
        steps=args.steps,
        command=cli_common.command_line(argv),
    )
    out = args.out if args.out is not None else default_out_dir("sweep")
    require_fresh(out)  # before the long part, not only when writing
    progress = cli_common.progress(args)
    trained = train_missing(plan, executor=args.executor, address=args.address, progress=progress)
    total = len(plan.keys())
    print(f"{total} agents: {len(trained)} trained now, {total - len(trained)} found stored")
    results = evaluate(plan)
    written = write_sweep(plan, results, out, command=cli_common.command_line(argv))
    cli_common.wrote(out, written, "results.csv, summary.csv, config.json")
    return 0


def _reproduce(args: argparse.Namespace, argv: Sequence[str]) -> int:
    from bench.core.runner import default_out_dir
    from bench.workflows.reproduce import CLASSICAL, reproduce, write_reproduction
    from bench.workflows.sweep import make_plan
    from common.atomic import require_fresh

    plan = make_plan(
        presets_arg=None,
        table=args.table,
        seeds=args.seeds,
        trainer=args.trainer,
        controllers=",".join(("td3", *CLASSICAL)),
        store=args.store,
        steps=args.steps,
        command=cli_common.command_line(argv),
    )
    out = args.out if args.out is not None else default_out_dir("reproduce")
    require_fresh(out)  # before the long part, not only when writing
    progress = cli_common.progress(args)
    result = reproduce(plan, progress=progress)
    written = write_reproduction(result, out, command=cli_common.command_line(argv))
    cmp = result.comparison
    print(
        f"{len(plan.keys())} agents: {result.trained} trained now, {len(plan.keys()) - result.trained} stored"
    )
    for table, rows in cmp.groupby("table", sort=False):
        judged = rows[rows["verdict"] != "not judged"]
        print(f"Table {table}: {(judged['verdict'] == 'match').sum()} of {len(judged)} judged metrics match")
    columns = ["preset", "metric", "paper", "median", "low", "high", "verdict"]
    print(cmp[columns].to_string(index=False, float_format=lambda v: f"{v:.4g}", na_rep="—"))
    cli_common.wrote(out, written, "report.md, report.html, metrics.csv, comparison.csv, trajectories.csv.gz")
    return 0


def _perf(args: argparse.Namespace) -> int:
    from bench.workflows.training import measure_training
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


COMMANDS: dict[str, Callable[[argparse.Namespace, Sequence[str]], int]] = {
    "train": _train,
    "sweep": _sweep,
    "reproduce": _reproduce,
    "perf": lambda args, argv: _perf(args),
}
"""The handlers of this module's subcommands: ``(parsed arguments, command line) -> exit status``."""
