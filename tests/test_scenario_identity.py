"""What identifies a scenario (:mod:`scenarios.library`): its content, not its ``name``.

A user's file named like a library scenario but with other content is never shown or stored as the
library's: the store label, the robust folder's scenario (its rows, title and nominal counterparts),
the name a report gives an agent trained under it, and a tune's scenario all read one identity. A
scenario is validated once, as every command reads it back, before any work.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.workflows.training import resolve_training
from common.errors import ConfigError
from controllers.td3.agent import scenario_field, scenario_label
from scenarios.library import identified, library_names, load_scenario, scenario_identity

COMBINED = (Path(__file__).parents[1] / "scenarios" / "library" / "combined.toml").read_text(encoding="utf-8")


def _file(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("name", library_names())
def test_every_library_scenario_is_itself_on_every_plant(name):
    scenario = load_scenario(name)
    for plant in ("first_order", "pendulum"):
        identity = scenario_identity(scenario.for_plant(plant), plant)
        assert identity.library and str(identity) == name
        assert identified(scenario, plant).name == name
    assert scenario_identity(load_scenario("nominal")).nominal


def test_the_shipped_agents_trained_under_a_scenario_keep_their_library_names():
    # Their labels (table1-1+combined, ...) and "td3 (trained: combined)" in the shipped reports stay.
    models = Path(__file__).parents[1] / "models"
    found = sorted(models.glob("*/*+*/*/metadata.json"))
    assert found
    for path in found:
        agent = json.loads(path.read_text())["agent"]
        plant, design = path.parts[-4], path.parts[-3]
        assert scenario_label(agent["scenario"], plant) == design.partition("+")[2]


def test_a_user_combined_with_other_content_gets_its_digest_in_the_store_label(tmp_path):
    noise_only = _file(tmp_path, "mine", 'name = "combined"\n[noise]\nstd = 0.02\n')
    label = resolve_training("first_order", "table1-1", scenario=noise_only, store=tmp_path / "s").key.name
    assert re.fullmatch(r"table1-1\+combined-[0-9a-f]{8}", label)
    # The library's own content under another description and file is the library scenario.
    copy = _file(tmp_path, "copy", COMBINED.replace("description =", 'description = "mine" #'))
    same = resolve_training("first_order", "table1-1", scenario=copy, store=tmp_path / "s").key.name
    assert same == "table1-1+combined"
    # A name the library does not have stands for no shipped content: kept as it is.
    own = _file(tmp_path, "own", 'name = "windy"\n[noise]\nstd = 0.02\n')
    assert resolve_training("first_order", "table1-1", scenario=own, store=tmp_path / "s").key.name == (
        "table1-1+windy"
    )


def test_an_agent_trained_under_a_user_combined_is_not_shown_as_trained_on_combined(tmp_path):
    scenario = load_scenario(_file(tmp_path, "mine", 'name = "combined"\n[noise]\nstd = 0.02\n'))
    shown = scenario_label(scenario_field(scenario, "first_order"), "first_order")
    assert shown is not None and shown.startswith("combined-") and shown != "combined"
    assert (
        scenario_label(scenario_field(load_scenario("combined"), "first_order"), "first_order") == "combined"
    )
    assert scenario_label(None, "first_order") is None


def test_a_user_nominal_with_mismatch_is_not_the_library_nominal(tmp_path, capsys):
    mismatch = _file(tmp_path, "nominal", '[truth]\n"*" = { distribution = "uniform", spread = 0.3 }\n')
    out = tmp_path / "out"
    args = ["robust", "--plant", "first_order", "--controllers", "pid", "--scenario", mismatch]
    assert main([*args, "--episodes", "3", "--out", str(out), "--no-progress"]) == 0
    title = capsys.readouterr().out.splitlines()[0]
    config = json.loads((out / "config.json").read_text())
    name = config["scenario"]["name"]
    assert re.fullmatch(r"nominal-[0-9a-f]{8}", name) and title.startswith(f"scenario {name} on first_order")
    metrics = pd.read_csv(out / "metrics.csv")
    assert sorted(set(metrics["scenario"])) == sorted(["nominal", name])  # the nominal counterparts ran
    summary = pd.read_csv(out / "summary.csv")
    assert summary.loc[summary["metric"] == "IAE", "degradation"].notna().all()


def test_a_user_scenario_named_nominal_with_the_nominal_content_is_the_nominal(tmp_path):
    plain = load_scenario(_file(tmp_path, "plain", 'name = "nominal"\n'))
    assert (
        scenario_identity(plain, "first_order").nominal and identified(plain, "first_order").name == "nominal"
    )


def test_a_scenario_without_description_is_taken_by_every_command_before_any_work(tmp_path):
    from bench.tune import resolve_tune

    bare = _file(tmp_path, "bare", '[truth]\n"*" = { distribution = "uniform", spread = 0.1 }\n')
    request = resolve_training("first_order", scenario=bare, store=tmp_path / "s")
    assert request.config.training_scenario() is not None  # reads back from the agent's record
    plan = resolve_tune(
        "first_order",
        "SSE<=2",
        budget=1,
        batch=1,
        out=tmp_path / "tune",
        store=tmp_path / "s",
        steps_per_candidate=2000,
        scenario=bare,
        episodes=2,
        train_scenario=bare,
    )
    assert plan.scenario is not None and plan.scenario.model().description == ""
    assert plan.template.training_scenario() is not None
    assert not (tmp_path / "tune").exists()


def test_a_scenario_is_checked_to_read_back_from_its_stored_form(tmp_path):
    # A white load's stored form has time = 0: it must read back (an agent's record, a tune's plan).
    white = load_scenario(_file(tmp_path, "white", '[load]\nkind = "white"\nsize = 0.1\n'))
    stored = {k: v for k, v in white.to_dict().items() if k != "source"}
    assert scenario_field(white, "first_order") is not None and stored["load"]["time"] == 0.0
    with pytest.raises(ConfigError, match=r"load\.time applies to a step or impulse"):
        load_scenario(_file(tmp_path, "timed", '[load]\nkind = "white"\nsize = 0.1\ntime = 2\n'))


def test_an_override_s_section_is_named_by_its_full_key(tmp_path, capsys):
    wide = _file(tmp_path, "wide", "[plants.pendulum]\nreference = { spread = 0.5 }\n")
    out = tmp_path / "out"
    args = ["robust", "--plant", "pendulum", "--controllers", "pid", "--scenario", wide, "--episodes", "40"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "(plants.pendulum.reference) is too large for 'pendulum'" in err and "(reference)" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "command",
    [
        ["robust", "--controllers", "pid", "--episodes", "3"],
        ["train", "--steps", "3000"],
        ["tune", "--spec", "SSE<=2", "--steps", "3000", "--scenario", "{file}"],
        ["tune", "--spec", "SSE<=2", "--steps", "3000", "--train-scenario", "{file}"],
    ],
)
def test_every_command_refuses_a_scenario_the_same_way_naming_the_file_before_any_work(
    tmp_path, capsys, command
):
    wide = _file(tmp_path, "wide", "[plants.pendulum]\nreference = { spread = 3.0 }\n")
    words = [word.format(file=wide) for word in command]
    if "--scenario" not in words and "--train-scenario" not in words:
        words += ["--scenario", wide]
    out = ["--out", str(tmp_path / "out")] if command[0] != "train" else []
    store = ["--store", str(tmp_path / "store")] if command[0] != "robust" else []
    assert main([words[0], "--plant", "pendulum", *words[1:], *out, *store]) == 2
    err = capsys.readouterr().err
    assert f"scenario file {wide}: episode 0's reference" in err
    assert "(plants.pendulum.reference) is too large for 'pendulum'" in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "store").exists()
