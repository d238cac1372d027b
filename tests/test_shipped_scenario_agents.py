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
from controllers.td3.store import DEFAULT_STORE, ModelStore
from controllers.td3.store_keys import parse_label

SHIPPED = (("first_order", "table1-1"), ("second_order", "table2-2"), ("pendulum", "table3-3"))
"""Plant and default preset of every shipped ``combined``-trained population (seeds 0-4)."""
SCENARIO_FILE = Path(__file__).parents[1] / "scenarios" / "library" / "combined.toml"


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
        # The load is drawn per episode (issue 17): uniform size within the bound's share, uniform time
        # in a share of the horizon, as the file says.
        load = scenario["load"]
        assert load["size"]["distribution"] == toml["load"]["size"]["distribution"] == "uniform"
        assert load["size"]["spread"] == [toml["load"]["size"]["spread"]] == [0.3]
        assert load["time_unit"] == toml["load"]["time_unit"] == "horizon"
        assert load["time"]["center"] == toml["load"]["time"]["center"] == 0.5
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
    # Trained under a load drawn per episode (issue 17), the combined-trained agent carries no learned
    # offset any more: on the nominal re-runs it meets SSE <= 2 % as the nominal-trained agent does
    # (the agents trained under the old fixed load failed every nominal re-run, SSE 7.5 %). Measured at
    # 100 episodes (results/robustness/first_order/): both 100 % nominal; under combined 14 % and 12 %.
    assert success["nominal", trained] >= 0.9 and success["nominal", nominal] >= 0.9
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "| td3 (trained: combined) |" in report and "| td3 (trained: nominal) |" in report
