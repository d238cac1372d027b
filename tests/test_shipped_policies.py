"""The policies shipped in ``models/``, evaluated under the paper's test conditions.

Each preset is run through the same harness and metrics as every controller, for the preset's test
horizon (its episode length), and compared with the paper's published figures at the tolerances
docs/tutorials/reproduce.md states for the reproduction
(:data:`bench.workflows.reproduce.TOLERANCES`: Tr and Ts within +-20 %,
O within +-5 points, SSE within +-1 point on the linear plants and at most the paper's + 1 point on
the pendulum). Where a shipped policy (seed 0, the default trainer) misses one of them the miss is
listed in ``KNOWN_MISSES`` with its size, rather than hidden behind a wider tolerance.
"""

from __future__ import annotations

import functools

import pytest

from bench.core.config import resolve
from bench.core.runner import run
from bench.workflows.reproduce import TOLERANCES, plant_class
from controllers.td3.presets import get_preset

PRESETS = ("table1-1", "table1-3", "table2-2", "table2-4", "table3-3")
"""Presets whose shipped policy is compared with the paper here."""
KNOWN_MISSES = {
    ("table2-4", "Ts"): "1.85 s against the paper's 1.2 s: +54 %",
    ("table3-3", "Tr"): "1.0 s against the paper's 1.45 s: -31 %",
    ("table3-3", "O"): "35 % against the paper's 0 %: +35 points",
}
"""Figures of the shipped seed-0 policies outside the documented tolerance, as measured."""


@functools.cache
def _evaluate(name: str):
    preset = get_preset(name)
    return run(resolve(preset.plant, "td3", preset=name)).metrics.iloc[0]


def _holds(name: str, metric: str) -> bool:
    preset = get_preset(name)
    tolerance = TOLERANCES[plant_class(preset.plant)][metric]
    return tolerance.holds(float(_evaluate(name)[metric]), preset.published[metric])


@pytest.mark.parametrize("name", PRESETS)
def test_shipped_policies_match_the_paper_within_the_readme_tolerances(name):
    preset = get_preset(name)
    judged = set(preset.published) & set(TOLERANCES[plant_class(preset.plant)])
    assert {"Tr", "SSE"} <= judged  # published for every entry
    for metric in sorted(judged - {metric for n, metric in KNOWN_MISSES if n == name}):
        assert _holds(name, metric), (metric, _evaluate(name).to_dict())


def test_the_known_misses_are_still_outside_the_tolerance():
    # A policy retrained or re-selected into the tolerance should leave KNOWN_MISSES (and be judged).
    for (name, metric), what in KNOWN_MISSES.items():
        assert not _holds(name, metric), what


def test_pendulum_policy_swings_from_upright_to_hanging_within_the_papers_error():
    m = _evaluate("table3-3")
    assert m.SSE <= get_preset("table3-3").published["SSE"], m.to_dict()  # 14.01 % of pi; ours 0.09 %


def test_every_preset_ships_five_population_seeds_and_auto_takes_the_stored_default():
    import json

    from controllers.td3.presets import presets
    from controllers.td3.store import DEFAULT_STORE, DEFAULTS_FILE, ModelStore
    from controllers.td3.store_keys import ModelKey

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
