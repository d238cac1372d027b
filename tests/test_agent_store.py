"""Agents in the store and on the command line: the shipped agents by label and by hash, their
migration, a run whose K no agent has, a plant defined here trained and run as td3, the store's
environment variable, the user store new agents go to, and one design per design name."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from bench.cli import main
from controllers.td3.agent import design_name, from_legacy, from_preset
from controllers.td3.settings import TD3Hyperparameters
from controllers.td3.store import DEFAULT_STORE, ModelStore, migrate
from controllers.td3.store_keys import ModelKey
from controllers.td3.store_roots import STORE_ENV, USER_STORE_ENV, default_root, user_root
from plants import make_plant

TINY = ["--steps", "600", "--set", "learning_starts=100"]
"""A training of a second that still makes gradient steps."""


def test_a_shipped_agents_configuration_is_its_presets_and_its_format_1_record_converts_to_it():
    store = ModelStore(DEFAULT_STORE)
    key = ModelKey("pendulum", "table3-3", 2, "population")
    meta = store.metadata(key)
    made = from_preset(make_plant("pendulum"), "table3-3", seed=2, trainer="population")
    assert meta["agent"] == made.to_dict() and meta["agent_hash"] == made.hash()
    assert from_legacy(meta["config"]) == made and made.preset_name() == "table3-3"
    assert meta["label"] == "table3-3/population-seed2"


def test_migration_turns_a_format_1_entry_into_the_shipped_one(tmp_path):
    key = ModelKey("first_order", "table1-1", 0, "sb3")
    source = ModelStore(DEFAULT_STORE).directory(key)
    target = ModelStore(tmp_path).directory(key)
    shutil.copytree(source, target)
    meta = json.loads((target / "metadata.json").read_text())
    old = {k: v for k, v in meta.items() if k not in ("agent", "agent_hash", "label")} | {"format": 1}
    (target / "metadata.json").write_text(json.dumps(old))
    assert migrate(tmp_path) == [target] and migrate(tmp_path) == []
    assert ModelStore(tmp_path).metadata(key) == meta
    assert (target / "model.zip").read_bytes() == (source / "model.zip").read_bytes()


def _run(*extra: str, out) -> list[str]:
    args = ["run", "--plant", "first_order", "--controllers", "td3", "--out", str(out), "--no-progress"]
    assert main([*args, *extra]) == 0
    return pd.read_csv(out / "metrics.csv")["IAE"].tolist()


def test_shipped_agents_load_by_label_and_by_hash(tmp_path):
    meta = ModelStore(DEFAULT_STORE).metadata(ModelKey("first_order", "table1-1", 0, "sb3"))
    default = _run(out=tmp_path / "default")  # table1-1, sb3 (the store's defaults.json), seed 0
    assert _run("--set", "td3.agent=table1-1/sb3-seed0", out=tmp_path / "label") == default
    assert _run("--set", f"td3.agent={meta['agent_hash'][:10]}", out=tmp_path / "hash") == default
    assert _run("--set", f"td3.agent={meta['config_hash']}", out=tmp_path / "old") == default  # format 1's
    config = json.loads((tmp_path / "label" / "config.json").read_text())
    assert config["designs"]["td3"]["label"] == "table1-1/sb3-seed0"


def test_a_run_at_a_k_no_agent_has_exits_2_with_the_train_command(tmp_path, capsys):
    args = ["run", "--plant", "first_order", "--controllers", "td3,place", "--set", "K=2"]
    assert main([*args, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no stored TD3 agent of plant first_order (as this run sets it) is trained for K = 2" in err
    assert "table1-1 (K = 4)" in err and "bench train --plant first_order --set K=2 --seed 0" in err
    assert not (tmp_path / "run").exists() and "Traceback" not in err
    # An agent named explicitly is refused as well where its K is not the run's.
    explicit = [*args, "--set", "td3.agent=table1-1/sb3-seed0", "--out", str(tmp_path / "run")]
    assert main(explicit) == 2
    assert "was trained for K = 4, the run asks for K = 2" in capsys.readouterr().err


@pytest.fixture
def tank(leaky_tank):
    return leaky_tank("leaky_tank")


def test_a_plant_defined_here_is_trained_and_run_as_td3(tank, tmp_path, capsys):
    store = tmp_path / "store"
    train = ["train", "--plant", tank, "--set", "K=2", "--set", "reward.lambda1=0.5", "--seed", "0,1"]
    assert main([*train, *TINY, "--trainer", "population", "--store", str(store), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert out.count("stored ") == 2 and "--set td3.agent=k2-" in out
    run = [
        "run",
        "--plant",
        tank,
        "--controllers",
        "td3,place",
        "--set",
        "K=2",
        "--set",
        f"td3.store={store}",
    ]
    assert main([*run, "--set", "td3.steps=600", "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    assert list(metrics["controller"]) == ["td3", "place"] and metrics["IAE"].notna().all()
    design = json.loads((tmp_path / "run" / "config.json").read_text())["designs"]["td3"]
    assert design["K"] == 2 and design["reward"]["lambda1"] == 0.5 and design["seed"] == 0
    # Seed 1 of the same design is its neighbour in the store.
    assert main([*run, "--set", "td3.steps=600", "--set", "td3.seed=1", "--out", str(tmp_path / "r1")]) == 0


def test_the_store_environment_variable_is_honoured(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(STORE_ENV, str(tmp_path / "mine"))
    assert default_root() == tmp_path / "mine" and ModelStore().root == tmp_path / "mine"
    train = ["train", "--plant", "first_order", "--set", "K=3", *TINY, "--no-progress"]
    assert main(train) == 0
    assert "stored " + str(tmp_path / "mine" / "first_order") in capsys.readouterr().out
    run = ["run", "--plant", "first_order", "--controllers", "td3", "--set", "K=3", "--set", "td3.steps=600"]
    assert main([*run, "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    monkeypatch.delenv(STORE_ENV)
    assert default_root() == user_root() and ModelStore().layers == (user_root(), DEFAULT_STORE)


def test_without_a_store_new_agents_go_to_the_user_store_read_before_the_shipped_one(
    tmp_path, monkeypatch, capsys
):
    user = tmp_path / "user"
    monkeypatch.setenv(USER_STORE_ENV, str(user))
    shipped = sorted(DEFAULT_STORE.glob("*/*/*"))
    assert main(["train", "--plant", "first_order", "--set", "K=3", *TINY, "--no-progress"]) == 0
    out = capsys.readouterr().out
    (entry,) = user.glob("first_order/*/*")
    assert f"stored {entry}/" in out and f"agents go to the user store {user} where no --store" in out
    assert sorted(DEFAULT_STORE.glob("*/*/*")) == shipped  # the shipped store is never written
    run = ["run", "--plant", "first_order", "--controllers", "td3", "--set", "K=3", "--set", "td3.steps=600"]
    assert main([*run, "--out", str(tmp_path / "mine"), "--no-progress"]) == 0
    assert _run(out=tmp_path / "shipped")  # the shipped agents are still found, after the user's
    assert main(["list", "agents", "--plant", "first_order"]) == 0
    labels = [row["label"] for row in _listed(capsys.readouterr().out)["first_order"]]
    assert f"{entry.parent.name}/{entry.name}" in labels and "table1-1/sb3-seed0" in labels
    # A store named explicitly is read alone: its maintainers add to the shipped store so.
    assert ModelStore(tmp_path / "other").layers == (tmp_path / "other",)
    assert ModelStore(DEFAULT_STORE).layers == (DEFAULT_STORE,)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "K=-1"], "K must be a finite number > 0, got '-1'"),
        (["--set", "reward.w1=nan"], "reward.w1 must be a finite number >= 0, got 'nan'"),
        (["--set", "reward.bogus=1"], "unknown training setting 'reward.bogus'; valid: K, reward.K"),
        (["--set", "episode.init_low=-1"], "need episode.random_init=true"),
        (["--label", "a/b"], "--label must be 1 to 64 letters"),
        (["--label", "table1-2"], "is a paper preset's name"),
        (["--preset", "table1-1", "--label", "table1-1", "--set", "K=3"], "is the paper preset's name, but"),
        (["--plant", "nope"], "unknown plant 'nope'; valid: first_order"),
    ],
)
def test_bad_training_input_exits_2_and_writes_nothing(tmp_path, capsys, extra, message):
    args = ["train", "--plant", "first_order", *TINY, "--store", str(tmp_path / "s"), "--no-progress"]
    assert main([*args, *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not (tmp_path / "s").exists()


@pytest.mark.parametrize(
    ("agent", "message"),
    [
        ("table1-1/foo-seed0", "is not a label <name>/<trainer>-seed<S>[-steps<N>]"),
        ("0123abcd", "no stored agent of plant 'first_order'"),
        ("nothing-here", "no trained TD3 policy nothing-here/population-seed0"),
        ("929da8b", "and a hash prefix needs at least 8 hex digits (got 7)"),
    ],
)
def test_a_td3_agent_that_names_nothing_exits_2(tmp_path, capsys, agent, message):
    args = ["run", "--plant", "first_order", "--controllers", "td3", "--set", f"td3.agent={agent}"]
    assert main([*args, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    assert message in capsys.readouterr().err and not (tmp_path / "run").exists()


def _listed(out: str) -> dict[str, list[dict[str, str]]]:
    """The rows of ``bench list agents`` per plant, cells by column name (labels hold no spaces)."""
    tables: dict[str, list[dict[str, str]]] = {}
    plant, header = "", []
    for line in out.splitlines():
        if not line.startswith(" ") and ": " in line and " agents of " in line:
            plant, header = line.split(":")[0], []
            tables[plant] = []
        elif line.startswith("  label "):
            header = line.split()
        elif header and line.startswith("  ") and not line.startswith("  damaged"):
            tables[plant].append(dict(zip(header, line.split(), strict=True)))
    return tables


TINY_TRAIN = ["train", "--plant", "first_order", "--set", "K=2", "--set", "reward.w1=0.5", *TINY]
TINY_TRAIN += ["--trainer", "population", "--no-progress"]
"""One tiny agent of a design no preset has."""


@pytest.fixture(scope="module")
def tiny_store(tmp_path_factory):
    """A store holding the one agent of :data:`TINY_TRAIN`."""
    store = tmp_path_factory.mktemp("tiny") / "store"
    assert main([*TINY_TRAIN, "--store", str(store)]) == 0
    return store


def test_training_an_agent_already_stored_keeps_it_and_says_so(tiny_store, capsys):
    (trained,) = tiny_store.glob("first_order/*/*")
    first = (trained / "metadata.json").read_bytes()
    assert main([*TINY_TRAIN, "--store", str(tiny_store)]) == 0
    out = capsys.readouterr().out
    assert f"\nkept {trained}/ (identical agent already stored" in out and "\nstored " not in out
    assert (trained / "metadata.json").read_bytes() == first


def test_list_agents_shows_each_stored_agent_from_its_metadata_and_leaves_out_a_damaged_one(
    tiny_store, tmp_path, capsys
):
    store = tmp_path / "store"
    shutil.copytree(tiny_store, store)
    (trained,) = store.glob("first_order/*/*")
    shipped = ModelStore(DEFAULT_STORE).directory(ModelKey("first_order", "table1-1", 0, "sb3"))
    broken = ModelStore(store).directory(ModelKey("first_order", "table1-1", 0, "sb3"))
    shutil.copytree(shipped, broken)
    with (broken / "model.zip").open("ab") as damaged:  # its SHA-256 no longer matches
        damaged.write(b"\0")
    assert main(["list", "agents", "--store", str(store)]) == 0
    out = capsys.readouterr().out
    rows = _listed(out)["first_order"]
    meta = json.loads((trained / "metadata.json").read_text())
    label = f"{trained.parent.name}/{trained.name}"
    assert rows == [
        {
            "label": label,
            "K": "2",
            "lambda1": f"{meta['agent']['reward']['lambda1']:.4g}",
            "lambda2": f"{meta['agent']['reward']['lambda2']:.4g}",
            "w1": "0.5",
            "w2": f"{meta['agent']['reward']['w2']:.4g}",
            "trainer": "population",
            "seed": "0",
            "steps": "600",
            "scenario": "nominal",
            "hash": meta["agent_hash"][:12],
        }
    ]
    assert label.startswith("k2-") and label.endswith("/population-seed0-steps600")
    assert "damaged, left out: table1-1/sb3-seed0: model file" in out and "corrupted" in out
    assert main(["list", "--store", str(store)]) == 2  # --store chooses agents: only with `agents`


def test_list_agents_of_the_shipped_store_counts_every_entry_folder(capsys):
    assert main(["list", "agents"]) == 0
    tables = _listed(capsys.readouterr().out)
    folders = {
        plant.name: sorted(
            f"{entry.parent.name}/{entry.name}"
            for entry in plant.glob("*/*")
            if entry.is_dir() and not entry.name.startswith(".") and not entry.parent.name.startswith(".")
        )
        for plant in DEFAULT_STORE.iterdir()
        if plant.is_dir() and not plant.name.startswith((".", "_"))
    }
    assert {"first_order", "second_order", "pendulum"} <= set(folders)
    assert {plant: sorted(r["label"] for r in rows) for plant, rows in tables.items()} == folders
    assert len(folders["pendulum"]) >= 30  # the paper's Table III, 6 designs x 5 seeds at least
    assert main(["list", "agents", "--plant", "nope"]) == 2


def test_a_short_hash_of_a_second_agent_says_a_hash_needs_8_digits(tmp_path, capsys):
    args = ["run", "--plant", "first_order", "--controllers", "td3,td3@929da8b", "--out", str(tmp_path / "r")]
    assert main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "a hash prefix needs at least 8 hex digits (got 7)" in err and err.count("\n") == 1
    assert "bench train" not in err and not (tmp_path / "r").exists()


def test_a_run_that_misses_an_agent_of_its_k_says_what_differs_and_how_to_pick_it(
    tiny_store, tmp_path, capsys
):
    (trained,) = tiny_store.glob("first_order/*/*")
    label = f"{trained.parent.name}/{trained.name}"
    run = ["run", "--plant", "first_order", "--controllers", "td3", "--set", "K=2"]
    run += ["--set", f"td3.store={tiny_store}", "--set", "td3.trainer=sb3", "--out", str(tmp_path / "r")]
    assert main([*run, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"stored at K = 2: {label} (differs in trainer population, pick with" in err
    assert "steps 600, pick with --set td3.steps=600" in err and f"or --set td3.agent={label})" in err
    assert "--set td3.trainer=population; steps" in err and err.count("\n") == 1
    assert not (tmp_path / "r").exists()


def test_list_agents_of_a_plant_with_only_damaged_entries_lists_them(tmp_path, capsys):
    where = ModelStore(tmp_path).directory(ModelKey("first_order", "table1-1", 0, "sb3"))
    shutil.copytree(ModelStore(DEFAULT_STORE).directory(ModelKey("first_order", "table1-1", 0, "sb3")), where)
    with (where / "model.zip").open("ab") as damaged:
        damaged.write(b"\0")
    for plant in ([], ["--plant", "first_order"]):
        assert main(["list", "agents", "--store", str(tmp_path), *plant]) == 0
        out = capsys.readouterr().out
        assert "first_order: 0 agents of 0 designs" in out
        assert "damaged, left out: table1-1/sb3-seed0: model file" in out and "corrupted" in out


@pytest.mark.parametrize(
    ("label", "extra", "differs"),
    [
        ("tune-Trle0.35-Ole2-SSEle0.5-d7aec763-t18", ["--set", "K=2"], ["reward.K (stored: 8.3", "new: 2)"]),
        (
            "table1-1+combined",
            ["--set", "K=3"],
            ["scenario (stored: combined, new: none", "reward.K (stored: 4"],
        ),
    ],
)
def test_a_label_of_a_shipped_design_is_refused_for_another_design(label, extra, differs, capsys):
    args = ["train", "--plant", "first_order", *TINY, *extra, "--label", label, "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"the design name {label!r} of plant first_order is taken by another design" in err
    assert all(d in err for d in differs) and err.count("\n") == 1 and "Traceback" not in err
    assert not user_root().exists()  # refused before the training: nothing written


def test_a_label_holds_one_design_in_the_user_store_and_other_seeds_of_it(tmp_path, capsys):
    store = tmp_path / "store"
    train = [
        "train",
        "--plant",
        "first_order",
        *TINY,
        "--label",
        "mine",
        "--store",
        str(store),
    ]
    assert main([*train, "--set", "K=2", "--no-progress"]) == 0
    assert (
        main([*train, "--set", "K=2", "--seed", "1", "--no-progress"]) == 0
    )  # the same design: another seed
    capsys.readouterr()
    assert main([*train, "--seed", "2", "--set", "K=3", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert (
        "the design name 'mine' of plant first_order is taken" in err
        and "reward.K (stored: 2, new: 3)" in err
    )
    assert sorted(p.name for p in (store / "first_order" / "mine").iterdir()) == [
        "sb3-seed0-steps600",
        "sb3-seed1-steps600",
    ]


def test_a_user_scenario_of_a_shipped_scenarios_name_is_its_own_design(tmp_path, capsys):
    """A scenario named ``combined`` that is noise only is not the library's ``combined``: trained
    with the preset it is stored under ``table1-1+combined-<digest>`` (its content's identity), and
    given the shipped design name ``table1-1+combined`` as a label it is refused, the whole
    training-scenario record compared, not its name."""
    noise = 'name = "combined"\ndescription = "noise only"\n\n[noise]\nstd = 0.02\nrelative = false\n'
    (tmp_path / "mine.toml").write_text(noise)
    args = [
        "train",
        "--plant",
        "first_order",
        "--preset",
        "table1-1",
        "--scenario",
        str(tmp_path / "mine.toml"),
    ]
    assert main([*args, "--steps", "1200", "--no-progress"]) == 0
    (stored,) = (user_root() / "first_order").iterdir()
    assert stored.name.startswith("table1-1+combined-") and len(stored.name) == len("table1-1+combined-") + 8
    capsys.readouterr()
    assert main([*args, "--steps", "1200", "--label", "table1-1+combined", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "the design name 'table1-1+combined' of plant first_order is taken" in err
    assert "scenario.load (stored: {kind, relative, size, time, time_unit}, new: null)" in err
    assert err.count("\n") == 1
    assert [p.name for p in (user_root() / "first_order").iterdir()] == [stored.name]  # nothing more written


def test_a_preset_with_other_hyperparameters_is_named_as_its_own_design(tmp_path):
    # The preset's reward and episode rule with another learning_starts: not the preset's design, so
    # it takes the k<K>-<hash> name (and never the folder of the shipped table1-1 agents).
    plant = make_plant("first_order")
    changed = from_preset(plant, "table1-1", hyper=TD3Hyperparameters(learning_starts=100))
    plain = from_preset(plant, "table1-1")
    assert design_name(plain, preset="table1-1") == "table1-1"
    name = design_name(changed, preset="table1-1")
    assert name == f"k{changed.K:g}-{changed.design_hash()[:8]}" and name != "table1-1"


@pytest.mark.parametrize("make", ["missing", "file"])
def test_list_agents_of_a_store_that_is_not_a_folder_says_what_it_is(tmp_path, capsys, make):
    root = tmp_path / "store"
    if make == "file":
        root.write_text("not a store")
    assert main(["list", "agents", "--store", str(root)]) == 2
    err = capsys.readouterr().err
    said = "is missing" if make == "missing" else "is a file; a folder is needed"
    assert err.count("\n") == 1 and f"model store (--store) {root} {said}" in err
    assert root.exists() == (make == "file")  # nothing created
