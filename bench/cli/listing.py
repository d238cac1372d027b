"""The ``bench list`` subcommand: what can be run (plants, controllers, presets, scenarios), and with
``bench list agents`` the TD3 agents of a model store.

Light to import: the store is read only by ``bench list agents``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.cli import options as cli_common

if TYPE_CHECKING:
    import pandas as pd

    from controllers.td3.store import ModelStore

AGENT_COLUMNS = (
    "label",
    "K",
    "lambda1",
    "lambda2",
    "w1",
    "w2",
    "trainer",
    "seed",
    "steps",
    "scenario",
    "hash",
)
"""The columns of ``bench list agents``: the label (what ``td3.agent=`` takes), the reward weights,
who trained it, its seed and training steps, its training scenario (``nominal``: the nominal plant),
and the first 12 hex digits of its configuration hash (``td3.agent=`` takes those too)."""
HASH_DIGITS = 12


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``list`` to the ``bench`` subcommands ``sub``; returns its parser."""
    listing = sub.add_parser(
        "list",
        parents=[
            cli_common.store(
                "with agents: the model store (default: $BENCH_MODEL_STORE, else the user store, then the "
                "shipped one)"
            )
        ],
        help="list plants, controllers, presets and scenarios; `bench list agents`: the stored agents",
    )
    listing.add_argument(
        "what",
        nargs="?",
        choices=("agents",),
        help="agents: the TD3 agents of the model store, one line each (label, weights, trainer, seed, "
        "steps, training scenario, hash)",
    )
    listing.add_argument("--plant", default=None, help="with agents: only this plant's")
    return listing


def run_cli(args: argparse.Namespace) -> int:
    """Run ``bench list`` for parsed ``args``; returns 0."""
    from common.errors import ConfigError

    if args.what == "agents":
        return _agents(args.plant, args.store)
    if args.plant is not None or args.store is not None:
        raise ConfigError(
            "--plant and --store choose the agents listed: bench list agents [--plant P] [--store DIR]"
        )
    _overview()
    return 0


def _overview() -> None:
    from bench.core.config import FALLBACK_STEPS, PLANT_STEPS, default_k
    from controllers import CONTROLLERS
    from controllers.td3.presets import DEFAULT_PRESETS, presets
    from plants import list_plants, make_plant
    from scenarios.library import describe_scenarios

    print("plants:")
    for name in list_plants():
        plant, steps = make_plant(name), PLANT_STEPS.get(name, FALLBACK_STEPS)
        preset = DEFAULT_PRESETS.get(name, "none")
        print(f"  {name:<14} {plant.description}  [K={default_k(name):g}, steps={steps}, preset={preset}]")
    print("controllers:")
    for entry in CONTROLLERS.values():
        kind = "model-based" if entry.model_based else "model-free"
        print(f"  {entry.name:<14} {entry.description} ({kind})")
    print("presets (the paper's Tables I-III: K, lambda1, lambda2, w1, w2 -> published Tr [s], SSE [%]):")
    for p in presets().values():
        weights = f"({p.K:g}, {p.lambda1:g}, {p.lambda2:g}, {p.w1:g}, {p.w2:g})"
        tr, sse = p.published.get("Tr"), p.published.get("SSE")
        print(f"  {p.name:<10} {p.plant:<13} {weights:<26} Tr={tr:g}  SSE={sse:g}")
    print("agents: bench list agents [--plant P] [--store DIR] lists the stored TD3 agents")
    print("scenarios (bench run --scenario, bench robust --scenario; or a .toml path):")
    for name, description in describe_scenarios().items():
        print(f"  {name:<16} {description}")


def agent_row(label: str, meta: dict[str, Any]) -> dict[str, Any]:
    """The row of ``bench list agents`` (:data:`AGENT_COLUMNS`) of a verified entry's metadata."""
    from controllers.td3.agent import scenario_label

    agent = meta["agent"]
    reward, scenario = agent["reward"], agent["scenario"]
    return {
        "label": label,
        **{k: reward[k] for k in ("K", "lambda1", "lambda2", "w1", "w2")},
        "trainer": agent["trainer"],
        "seed": agent["seed"],
        "steps": agent["total_steps"],
        "scenario": scenario_label(scenario, str(agent["plant"]["name"])) or "nominal",
        "hash": str(meta["agent_hash"])[:HASH_DIGITS],
    }


def agent_table(store: ModelStore, plant: str) -> tuple[pd.DataFrame, list[str]]:
    """The verified agents of ``plant`` in ``store`` as rows of :data:`AGENT_COLUMNS` (label order),
    and one line per damaged entry saying why it is refused (the store's own checks,
    :meth:`~controllers.td3.store.ModelStore.inventory`)."""
    import pandas as pd

    verified, damaged = store.inventory(plant)
    rows = [agent_row(key.label, meta) for key, meta in verified]
    return pd.DataFrame(rows, columns=list(AGENT_COLUMNS)), [f"{key.label}: {exc}" for key, exc in damaged]


def format_agents(table: pd.DataFrame) -> list[str]:
    """The lines of :func:`agent_table`'s ``table``: aligned columns, text to the left, numbers (4
    significant digits) to the right."""
    text = {"label", "trainer", "scenario", "hash"}
    cells = [
        [f"{v:.4g}" if isinstance(v, float) else str(v) for v in row] for row in table.itertuples(index=False)
    ]
    columns = list(table.columns)
    widths = [max(len(c), *(len(r[i]) for r in cells)) for i, c in enumerate(columns)]

    def line(values: list[str]) -> str:
        shown = [
            v.ljust(w) if c in text else v.rjust(w) for c, v, w in zip(columns, values, widths, strict=True)
        ]
        return "  ".join(shown).rstrip()

    return [line(columns), *(line(r) for r in cells)]


def _agents(plant: str | None, root: Path | None) -> int:
    from common.errors import ConfigError
    from common.paths import require
    from controllers.td3.store import ModelStore
    from controllers.td3.store_keys import parse_label
    from plants import list_plants

    # A store named to be listed must be there: an empty listing would read as "no agents stored"
    store = (
        ModelStore() if root is None else ModelStore(require(root, "model store (--store)", kind="folder"))
    )
    stored = store.plants()
    if plant is not None and plant not in {*stored, *list_plants()}:
        known = sorted({*stored, *list_plants()})
        raise ConfigError(f"unknown plant {plant!r}; valid: {', '.join(known)}")
    chosen = [plant] if plant is not None else stored
    print(f"agents in {store.describe()}:")
    listed = 0
    for name in chosen:
        table, damaged = agent_table(store, name)
        listed += len(table)
        if table.empty and not damaged and plant is None:
            continue
        designs = len({parse_label(name, label).name for label in table["label"]})
        print(f"{name}: {len(table)} agents of {designs} designs")
        if not table.empty:
            print("\n".join(f"  {line}" for line in format_agents(table)))
        for line in damaged:
            print(f"  damaged, left out: {line}")
    if not listed:
        print(f"  none; train one with: bench train --plant {plant or 'P'} [--set K=...]")
        return 0
    where = "" if root is None else f" --set td3.store={store.root}"
    print(
        f"run one with: bench run --plant {plant or 'P'} --controllers td3,place,lqr,mpc --set K=<its K> "
        f"--set td3.agent=<label or hash>{where}"
    )
    return 0
