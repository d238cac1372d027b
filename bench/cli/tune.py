"""The ``bench tune`` subcommand: its options (:func:`add_parser`) and what it prints (:func:`run_cli`).

Light to import (no torch, Optuna or pandas): ``bench --help`` builds every parser.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import Any

from bench.cli import options as cli_common


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``tune`` to the ``bench`` subcommands ``sub``; returns its parser."""
    tune = sub.add_parser(
        "tune",
        parents=[
            cli_common.PLANT,
            cli_common.NO_PROGRESS,
            cli_common.steps(
                "training steps per candidate (default: the paper's budget for the plant, else 150000)"
            ),
            cli_common.THREADS,
            cli_common.store(
                "model store of the best agents (default: $BENCH_MODEL_STORE, else the user store)"
            ),
            cli_common.overrides(
                "pin a searched parameter (K=4, lambda1=0), episode.steps=N, observation=integral (every "
                "candidate observes the error's integral; never searched), a hyperparameter "
                "(learning_starts=500) or the plant (plant.wn=2); repeatable"
            ),
        ],
        help="find reward weights (K, lambda1, lambda2, w1, w2) whose TD3 agent meets a design specification",
    )
    tune.add_argument(
        "--controllers",
        default=None,
        help="tune each of these controllers to the spec with the same budget, judged alike, and compare "
        "them (e.g. td3,pid,place,lqr,mpc: one study each in the same storage, one folder each in --out); "
        "default: TD3 alone, in --out itself",
    )
    tune.add_argument(
        "--spec",
        required=True,
        help="the specification, e.g. 'Tr<=0.35,O<=2,SSE<=0.5' (metrics Tr, Tr_10_90, Ts, O, SSE, CE_abs, "
        "CE_sq, IAE, sat_frac)",
    )
    tune.add_argument(
        "--budget",
        type=cli_common.integer,
        default=64,
        help="candidates to complete in the study (default 64)",
    )
    tune.add_argument(
        "--batch",
        type=cli_common.integer,
        default=16,
        help="candidates trained together as one population (default 16)",
    )
    tune.add_argument(
        "--storage",
        default=None,
        help="SQLAlchemy URL of the study: a new or empty database, or a tune's (default: "
        "sqlite:///<out>/study.db); rerun to resume; one tune drives a study at a time",
    )
    tune.add_argument(
        "--seed",
        type=cli_common.integer,
        default=0,
        help="training seed of every candidate (the first of --seeds), sampler seed and seed of the "
        "--scenario episodes (default 0)",
    )
    tune.add_argument(
        "--seeds",
        type=cli_common.integer,
        default=1,
        help="training seeds per candidate, --seed to --seed + N - 1, 1 to 16 (default 1); a candidate "
        "meets the spec on at least --fraction of them (of its seed x episode runs with --scenario)",
    )
    tune.add_argument(
        "--out",
        type=cli_common.path,
        default=None,
        help="output folder (default: runs/tune/<plant>/<spec>); rerun to resume",
    )
    tune.add_argument(
        "--scenario",
        default=None,
        help="judge each candidate on the episodes of this scenario (a library name, see `bench list`, or "
        "a .toml path), drawn from --seed as bench robust draws them (default: the nominal test condition)",
    )
    tune.add_argument("--episodes", default=None, help="episodes of --scenario per candidate (default 20)")
    tune.add_argument(
        "--fraction",
        default=None,
        help="share of the judged episodes of --scenario (or, with --seeds N > 1, of the training seeds) "
        "that must meet the spec, in (0, 1] (default 0.9; with 3 seeds that is ceil(2.7) = all 3)",
    )
    tune.add_argument(
        "--train-scenario",
        default=None,
        help="train the candidates under this scenario, as bench train --scenario (default: nominal plant)",
    )
    tune.add_argument(
        "--executor",
        default="local",
        help="where batches run: local (default: one after another here) or ray (Ray workers, one "
        "population each, the study held by this process)",
    )
    tune.add_argument(
        "--address", default=None, help="address of a running Ray cluster (with --executor ray)"
    )
    tune.add_argument(
        "--workers",
        type=cli_common.integer,
        default=None,
        help="batches in flight with --executor ray (default: this machine's CPUs / --threads)",
    )
    return tune


def _tune_options(args: argparse.Namespace, argv: Sequence[str]) -> dict[str, Any]:
    """The keyword arguments that a single tune (:func:`bench.tune.tune`) and a comparison
    (:func:`bench.tune.comparison.compare`) take alike from ``bench tune``'s options."""
    return {
        "budget": args.budget,
        "batch": args.batch,
        "storage": args.storage,
        "seed": args.seed,
        "out": args.out,
        "overrides": args.overrides,
        "steps_per_candidate": args.steps,
        "progress": cli_common.progress(args),
        "threads": args.threads,
        "store": args.store,
        "command": cli_common.command_line(argv),
        "scenario": args.scenario,
        "episodes": args.episodes,
        "fraction": args.fraction,
        "train_scenario": args.train_scenario,
        "seeds": args.seeds,
    }


def run_cli(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Run ``bench tune`` for parsed ``args`` (``argv``: the command line, recorded); returns 0."""
    if args.controllers is not None:
        return _run_comparison(args, argv)
    from bench.tune import BEST_FILE, TRIALS_FILE, tune
    from controllers.td3.store import ModelStore

    result = tune(
        args.plant,
        args.spec,
        **_tune_options(args, argv),
        executor=args.executor,
        address=args.address,
        workers=args.workers,
    )
    complete = result.trials[result.trials["state"] == "COMPLETE"]
    feasible = int(complete["feasible"].astype(bool).sum())
    rate = (
        ""
        if result.agent_steps_per_s != result.agent_steps_per_s
        else f", {result.agent_steps_per_s:.0f} agent-steps/s"
    )
    timing = f"{result.new} new, {result.seconds:.1f} s{rate}"
    print(f"{len(complete)} candidates ({timing}), {feasible} meet the spec")
    best = result.best
    if best is not None:
        weights = ", ".join(f"{k} = {v:g}" for k, v in best["weights"].items())
        shown = ", ".join(f"{k} = {v:.4g}" for k, v in best["metrics"].items() if isinstance(v, float))
        print(f"best: trial {best['trial']} ({best['verdict']}): {weights}")
        print(f"      {shown}")
        if best.get("scenario") is not None:
            share = "none" if best["success"] is None else f"{best['success']:.0%}"
            print(
                f"      on {best['scenario']}: {share} of {best['episodes_judged']} judged episodes meet the "
                f"spec (required: {best['fraction']:g}); beside the others: {best['robust_command']}"
            )
        if best.get("seeds") is not None:
            ce = ", ".join(
                "-" if r["metrics"]["CE_abs"] is None else f"{r['metrics']['CE_abs']:.4g}"
                for r in best["per_seed"]
            )
            print(
                f"      on its seeds {', '.join(map(str, best['seeds']))}: {best['seeds_met']} of "
                f"{len(best['seeds'])} agents meet the spec alone; CE_abs per seed {ce}"
            )
        if best["label"]:
            where = best["store"] or f"the default model store ({ModelStore().describe()})"
            stored = best["label"] if not best.get("labels") else ", ".join(best["labels"])
            print(f"      stored as {stored} in {where}; evaluate with: {best['run_command']}")
    done = (result.out / "report.md").is_file()  # written once the budget is complete
    robust = ", best-robust/" if (result.out / "best-robust").is_dir() else ""
    finished = f", importances, best-run/{robust}, report.md, report.html" if done else ""
    print(f"wrote {result.out}/ ({TRIALS_FILE}, {BEST_FILE}{finished})")
    return 0


def _run_comparison(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``bench tune --controllers ...``: every controller's tune, then one line per controller."""
    from bench.core.executors import tune_executor
    from bench.tune.comparison import compare

    result = compare(
        args.plant,
        args.spec,
        args.controllers,
        **_tune_options(args, argv),
        executor=tune_executor(args.executor, args.address, args.workers, threads=args.threads),
    )
    for line in result.summary():
        print(line)
    print(f"wrote {result.out}/")
    return 0
