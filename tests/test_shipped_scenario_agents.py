"""The scenario-trained agents shipped in ``models/``: found by label, verified, trained under
``combined`` (and otherwise the nominal agent's configuration), and evaluated by ``bench robust``
beside the nominal-trained agent of the same preset, trainer and seed."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from controllers.td3.agent import from_dict
from controllers.td3.store import DEFAULT_STORE, ModelStore, parse_label

SHIPPED = (("first_order", "table1-1"), ("second_order", "table2-2"), ("pendulum", "table3-3"))
"""Plant and default preset of every shipped ``combined``-trained population (seeds 0-4)."""
SCENARIO_FILE = Path(__file__).parents[1] / "bench" / "scenarios" / "combined.toml"


@pytest.mark.parametrize(("plant", "preset"), SHIPPED)
def test_a_shipped_combined_trained_agent_verifies_and_records_its_scenario(plant: str, preset: str) -> None:
    store = ModelStore(DEFAULT_STORE)
    toml = tomllib.loads(SCENARIO_FILE.read_text(encoding="utf-8"))
    for seed in range(5):
        meta = store.verify(parse_label(plant, f"{preset}+combined/population-seed{seed}"))
        config = from_dict(meta["agent"])
        assert config.hash() == meta["agent_hash"]  # verify checked the model's SHA-256 too
        assert meta["provenance"]["command"].startswith(
            f"bench train --plant {plant} --preset {preset} --scenario combined --trainer population"
        )
        scenario = meta["agent"]["scenario"]
        # What the library file says, read here with tomllib rather than through the scenario loader.
        assert scenario["name"] == toml["name"] == "combined"
        assert scenario["load"]["size"] == [toml["load"]["size"]] and scenario["load"]["time"] == 5.0
        assert scenario["noise"]["std"] == [toml["noise"]["std"]] and scenario["initial"]["spread"] == [0.5]
        assert scenario["truth"]["*"]["spread"] == toml["truth"]["*"]["spread"] == 0.3
        # The nominal agent of the same preset, trainer and seed differs only in the scenario.
        nominal = store.verify(parse_label(plant, f"{preset}/population-seed{seed}"))["agent"]
        assert nominal["scenario"] is None
        assert {k: v for k, v in meta["agent"].items() if k != "scenario"} == {
            k: v for k, v in nominal.items() if k != "scenario"
        }


def test_bench_robust_evaluates_the_shipped_combined_trained_agent_by_label(tmp_path: Path) -> None:
    from bench.cli import main

    nominal, trained = "td3@table1-1/population-seed0", "td3@table1-1+combined/population-seed0"
    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--scenario", "combined", "--episodes", "10"]
    args += ["--controllers", f"{nominal},{trained}", "--workers", "1", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    designs = json.loads((out / "config.json").read_text(encoding="utf-8"))["designs"]
    meta = ModelStore(DEFAULT_STORE).verify(parse_label("first_order", "table1-1+combined/population-seed0"))
    assert designs[trained]["label"] == "table1-1+combined/population-seed0"
    assert designs[trained]["agent_hash"] == meta["agent_hash"]
    assert (
        designs[trained]["training_scenario"] == "combined" and designs[nominal]["training_scenario"] is None
    )
    metrics = pd.read_csv(out / "metrics.csv")
    success = metrics.groupby(["scenario", "controller"])["success"].mean()
    # Measured at 100 episodes for seeds 0-4 (README): under combined the nominal-trained agent fails
    # every episode (SSE 26 %: the load step) and the combined-trained one meets SSE <= 2 % in every
    # one, and the other way round on the nominal re-runs, where the combined-trained agent's offset
    # for the load it learned is left uncancelled (SSE 7.5 %). Margins of 100 points; 10 episodes here.
    assert success["combined", trained] >= 0.9 and success["combined", nominal] <= 0.1
    assert success["nominal", trained] <= 0.1 and success["nominal", nominal] >= 0.9
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "| td3 (trained: combined) |" in report and "| td3 (trained: nominal) |" in report
