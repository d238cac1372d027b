"""The policies shipped in ``models/``, evaluated under the paper's test conditions.

Each preset is run through the same harness and metrics as every controller, for the preset's test
horizon (its episode length), and compared with the paper's published figure at the tolerance the
project promises.
"""

from __future__ import annotations

import pytest

from bench.config import resolve
from bench.runner import run
from controllers.td3.presets import get_preset

# preset: (relative tolerance on Tr, SSE ceiling in % of the step)
CASES = {
    "table1-1": (0.20, 1.0),
    "table1-3": (0.20, 1.0),
    "table2-2": (0.30, get_preset("table2-2").published["SSE"] + 1.0),
    "table2-4": (0.30, get_preset("table2-4").published["SSE"] + 1.0),
}


def _evaluate(name: str):
    preset = get_preset(name)
    return run(resolve(preset.plant, "td3", preset=name)).metrics.iloc[0]


@pytest.mark.parametrize("name", list(CASES))
def test_linear_plant_policies_match_the_papers_rise_time_and_error(name):
    tolerance, sse_max = CASES[name]
    m = _evaluate(name)
    assert m.Tr == pytest.approx(get_preset(name).published["Tr"], rel=tolerance), m.to_dict()
    assert m.SSE <= sse_max, m.to_dict()


def test_pendulum_policy_swings_from_upright_to_hanging_within_the_papers_error():
    m = _evaluate("table3-3")
    assert m.SSE <= get_preset("table3-3").published["SSE"], m.to_dict()  # 14.01 % of pi


def test_every_preset_ships_five_population_seeds_and_auto_takes_the_stored_default():
    import json

    from controllers.td3.presets import presets
    from controllers.td3.store import DEFAULT_STORE, DEFAULTS_FILE, ModelKey, ModelStore

    store = ModelStore()
    for name, preset in presets().items():
        for seed in range(5):
            meta = store.metadata(ModelKey(preset.plant, name, seed, "population"))
            assert meta["trainer"] == "population" and meta["steps"] == preset.total_steps
    defaults = json.loads((DEFAULT_STORE / DEFAULTS_FILE).read_text())
    for name, entry in defaults.items():
        plant = get_preset(name).plant
        assert store.preferred_trainer(plant, name, 0) == entry["trainer"]
        # Both are stored for these presets, so the default is a real choice between two policies.
        assert store.directory(ModelKey(plant, name, 0, "sb3")).exists()
    assert store.preferred_trainer("first_order", "table1-2", 0) == "population"  # no SB3 policy


def test_defaults_file_decides_which_trainer_auto_evaluates(tmp_path):
    import json
    import shutil

    from controllers.td3.store import DEFAULT_STORE, DEFAULTS_FILE

    source = DEFAULT_STORE / "first_order" / "table1-1"
    shutil.copytree(source, tmp_path / "first_order" / "table1-1")

    def tr_sse(*extra: str) -> tuple[float, float]:
        overrides = [f"td3.store={tmp_path}", *extra]
        m = run(resolve("first_order", "td3", preset="table1-1", overrides=overrides)).metrics.iloc[0]
        return float(m.Tr_10_90), float(m.IAE)

    sb3, population = tr_sse("td3.trainer=sb3"), tr_sse("td3.trainer=population")
    assert sb3 != population
    assert tr_sse() == sb3  # no defaults file: the reference
    (tmp_path / DEFAULTS_FILE).write_text(json.dumps({"table1-1": {"trainer": "population"}}))
    assert tr_sse() == population


def test_a_malformed_defaults_file_is_reported_with_exit_2(tmp_path, capsys):
    import shutil

    from bench.cli import main
    from controllers.td3.store import DEFAULT_STORE, DEFAULTS_FILE

    shutil.copytree(DEFAULT_STORE / "first_order" / "table1-1", tmp_path / "first_order" / "table1-1")
    args = ["run", "--plant", "first_order", "--controllers", "td3", "--set", f"td3.store={tmp_path}"]
    for text in ('["not", "an object"', '["a list"]', '{"table1-1": "sb3"}'):
        (tmp_path / DEFAULTS_FILE).write_text(text)
        assert main([*args, "--out", str(tmp_path / "run"), "--no-progress"]) == 2, text
        assert DEFAULTS_FILE in capsys.readouterr().err and not (tmp_path / "run").exists()
