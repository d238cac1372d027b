"""The model store: an agent's identity (key with its training length, configuration hash), what a
save may replace, concurrent saves, and the verification of what is loaded against the run."""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import stat
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.workflows.sweep import SweepPlan, _tasks, missing
from common.atomic import is_temporary
from common.stored import sha256
from controllers.td3.presets import get_preset
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.store import DEFAULT_STORE, ModelStore, config_hash
from controllers.td3.store_keys import ModelKey, ModelStoreError
from controllers.td3.train import preset_config
from plants import make_plant

SHIPPED = ModelKey("first_order", "table1-1", 0, "sb3")
"""A shipped full-length agent, copied into the test stores (never modified in place)."""
TINY = ["--steps", "300", "--set", "learning_starts=100"]
"""A training of a few seconds that still makes gradient steps."""


def _copy_shipped(root: Path, key: ModelKey = SHIPPED) -> Path:
    source = ModelStore(DEFAULT_STORE).directory(key)
    target = ModelStore(root).directory(key)
    shutil.copytree(source, target)
    return target


def _run_td3(root: Path, out: Path, *extra: str) -> int:
    args = ["run", "--plant", "first_order", "--controllers", "td3", "--set", f"td3.store={root}"]
    return main([*args, *extra, "--out", str(out), "--no-progress"])


# --- 1: a shorter training is another agent; the metadata records the command that ran -----------


def test_a_short_reproduction_never_replaces_a_stored_full_length_agent(tmp_path, capsys):
    store = tmp_path / "store"
    full = ModelKey("first_order", "table1-1", 0, "population")
    shipped = _copy_shipped(store, full)
    before = {p.name: p.read_bytes() for p in shipped.iterdir()}
    args = ["reproduce", "--table", "I", "--seeds", "0", "--steps", "1100", "--store", str(store)]
    assert main([*args, "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    assert "7 agents: 7 trained now, 0 stored" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in shipped.iterdir()} == before  # untouched, byte for byte
    short = ModelStore(store).metadata(ModelKey("first_order", "table1-1", 0, "population", 1100))
    assert short["steps"] == 1100 and short["agent"]["total_steps"] == 1100
    assert short["provenance"]["command"].startswith("bench reproduce --table I --seeds 0 --steps 1100")
    # The reproduction evaluated the agents of 1100 steps, not the full-length one beside them.
    metrics = pd.read_csv(tmp_path / "out" / "metrics.csv")
    assert len(metrics[metrics["controller"] == "td3"]) == 7


def test_the_key_of_a_full_length_training_is_the_shipped_layout():
    from controllers.td3.store_keys import model_key

    full = get_preset("table1-1").total_steps
    assert model_key("first_order", "table1-1", 0, "sb3", full) == model_key("first_order", "table1-1", 0)
    assert ModelStore(Path("S")).directory(model_key("first_order", "table1-1", 3, "population", None)) == (
        Path("S/first_order/table1-1/population-seed3")
    )
    short = model_key("first_order", "table1-1", 3, "population", 2000)
    assert ModelStore(Path("S")).directory(short) == Path("S/first_order/table1-1/population-seed3-steps2000")
    assert "--steps 2000" in short.remake()


# --- 2: what a save may replace -------------------------------------------------------------------


class _Model:
    """Anything with SB3's ``save(path)``: writes ``payload``."""

    def __init__(self, payload: bytes) -> None:
        self.payload = payload

    def save(self, path: Path) -> None:
        Path(path).write_bytes(self.payload)


def _metadata(steps: int = 1100, **plant_params: float) -> dict[str, object]:
    plant = make_plant("first_order")
    if plant_params:
        from bench.core.config import apply_plant_overrides

        plant = apply_plant_overrides(plant, plant_params)
    settings = TrainSettings("table1-1", 0, steps, 1, TD3Hyperparameters())
    config = preset_config(plant, settings).to_dict()
    return {"agent": config, "agent_hash": config_hash(config), "steps": steps}


CURVE = pd.DataFrame({"episode": [1], "steps": [1000], "return": [-5.0]})
KEY = ModelKey("first_order", "table1-1", 0, "sb3", 1100)


def test_a_save_of_the_same_configuration_keeps_the_stored_agent(tmp_path):
    store = ModelStore(tmp_path)
    where = store.save(KEY, _Model(b"first"), _metadata(), CURVE)
    assert store.save(KEY, _Model(b"second"), _metadata(), CURVE) == where
    assert (where / "model.zip").read_bytes() == b"first" and store.verify(KEY)["steps"] == 1100
    assert not [p for p in where.parent.iterdir() if is_temporary(p.name)]


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_an_agent_folder_and_its_files_follow_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        where = ModelStore(tmp_path).save(KEY, _Model(b"agent"), _metadata(), CURVE)
    finally:
        os.umask(old)
    assert stat.S_IMODE(where.stat().st_mode) == 0o777 & ~mask
    for name in ("model.zip", "metadata.json", "curve.csv"):
        assert stat.S_IMODE((where / name).stat().st_mode) == 0o666 & ~mask


def test_a_save_of_another_configuration_is_refused_and_says_what_differs(tmp_path):
    store = ModelStore(tmp_path)
    where = store.save(KEY, _Model(b"first"), _metadata(), CURVE)
    with pytest.raises(ModelStoreError) as caught:
        store.save(KEY, _Model(b"other"), _metadata(a=5.0), CURVE)
    message = str(caught.value)
    assert str(where) in message and "plant.params.a (stored: 2, new: 5)" in message
    assert "another store (--store DIR)" in message and f"remove {where}" in message
    assert (where / "model.zip").read_bytes() == b"first"


def test_a_save_of_another_design_under_a_design_name_is_refused_unless_its_entries_are_damaged(tmp_path):
    store = ModelStore(tmp_path)
    where = store.save(KEY, _Model(b"first"), _metadata(), CURVE)
    other = ModelKey("first_order", "table1-1", 1, "sb3", 1100)
    meta = _metadata(a=5.0)
    meta["agent"]["seed"] = 1  # type: ignore[index]
    meta["agent_hash"] = config_hash(meta["agent"])  # type: ignore[arg-type]
    with pytest.raises(ModelStoreError) as caught:
        store.save(other, _Model(b"other"), meta, CURVE)
    message = str(caught.value)
    assert (
        f"({where.parent} holds {KEY.label})" in message and "plant.params.a (stored: 2, new: 5)" in message
    )
    assert not store.directory(other).exists()
    (where / "model.zip").write_bytes(b"firs")  # a damaged entry binds nothing
    assert store.save(other, _Model(b"other"), meta, CURVE) == store.directory(other)


def test_a_save_under_a_key_of_another_length_is_refused(tmp_path):
    # What overwrote the shipped agents: a 1100-step agent saved under the full-length key.
    store = ModelStore(tmp_path)
    with pytest.raises(ModelStoreError, match="the key is"):
        store.save(ModelKey("first_order", "table1-1", 0, "sb3"), _Model(b"x"), _metadata(), CURVE)
    assert not store.directory(ModelKey("first_order", "table1-1", 0, "sb3")).exists()


@pytest.mark.parametrize("damage", ["model", "metadata", "curve", "empty"])
def test_a_damaged_entry_is_replaced_by_a_save(tmp_path, damage):
    store = ModelStore(tmp_path)
    where = store.save(KEY, _Model(b"first"), _metadata(), CURVE)
    if damage == "model":
        (where / "model.zip").write_bytes(b"firs")
    elif damage == "metadata":
        (where / "metadata.json").write_text("[]")
    elif damage == "curve":
        (where / "curve.csv").write_text("episode,steps,return\n1,10")
    else:
        shutil.rmtree(where)
        where.mkdir()
    store.save(KEY, _Model(b"second"), _metadata(), CURVE)
    assert (where / "model.zip").read_bytes() == b"second" and store.verify(KEY)["steps"] == 1100
    assert sorted(p.name for p in where.parent.iterdir()) == [where.name]


def test_bench_train_refuses_before_training_where_another_configuration_is_stored(tmp_path, capsys):
    store = tmp_path / "store"
    shipped = _copy_shipped(store)
    before = sha256(shipped / "model.zip")
    args = ["train", "--plant", "first_order", "--preset", "table1-1", "--seed", "0", "--store", str(store)]
    assert main([*args, "--set", "plant.a=5", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "plant.params.a (stored: 2, new: 5)" in err and "Traceback" not in err
    assert sha256(shipped / "model.zip") == before


# --- 6: concurrent saves and duplicate requests ----------------------------------------------------


def _save_many(root: str, seeds: list[int], payload: bytes, times: int) -> None:
    store = ModelStore(Path(root))
    for _ in range(times):
        for seed in seeds:
            key = ModelKey("first_order", "table1-1", seed, "sb3", 1100)
            meta = _metadata()
            meta["agent"]["seed"] = seed  # type: ignore[index]
            meta["agent_hash"] = config_hash(meta["agent"])  # type: ignore[arg-type]
            store.save(key, _Model(payload), meta, CURVE)


def _race(root: Path, jobs: list[tuple[list[int], bytes]], times: int) -> None:
    context = multiprocessing.get_context("fork")
    workers = [context.Process(target=_save_many, args=(str(root), s, p, times)) for s, p in jobs]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=120)
    assert [w.exitcode for w in workers] == [0] * len(workers)


def test_two_processes_saving_one_key_at_once_leave_one_valid_entry(tmp_path):
    _race(tmp_path, [([0], b"one"), ([0], b"two")], times=300)
    store = ModelStore(tmp_path)
    assert store.verify(KEY)["steps"] == 1100
    assert (store.directory(KEY) / "model.zip").read_bytes() in (b"one", b"two")
    assert [p.name for p in store.directory(KEY).parent.iterdir()] == [KEY.folder]


def test_processes_saving_different_keys_of_one_preset_lose_none(tmp_path):
    _race(tmp_path, [([0, 1, 2], b"a"), ([2, 1, 0], b"b"), ([1, 0, 2], b"c")], times=60)
    store = ModelStore(tmp_path)
    for seed in (0, 1, 2):
        assert store.verify(ModelKey("first_order", "table1-1", seed, "sb3", 1100))["seed"] == seed
    assert len(list(store.directory(KEY).parent.iterdir())) == 3


def test_duplicate_keys_of_a_sweep_are_trained_once(tmp_path):
    plan = SweepPlan(("table1-1", "table1-1"), (0,), "population", ("td3",), ModelStore(tmp_path), 1100)
    assert plan.keys() == [ModelKey("first_order", "table1-1", 0, "population", 1100)]
    assert missing(plan) == plan.keys()
    assert _tasks(plan.keys() * 2, "population") == [plan.keys()]
    assert _tasks(plan.keys() * 2, "sb3") == [plan.keys()]


# --- 2 (loading): the agent must be the one the run asks for ---------------------------------------


def test_an_agent_trained_on_another_plant_is_refused_by_run(tmp_path, capsys):
    store = tmp_path / "S"
    args = ["train", "--plant", "first_order", "--preset", "table1-1", "--seed", "0", *TINY]
    plant = ["--set", "plant.a=5", "--set", "plant.dt=0.2"]
    assert main([*args, *plant, "--store", str(store), "--no-progress"]) == 0
    capsys.readouterr()
    # Another learning_starts than the preset's: its own design name (k<K>-<hash>), named to the run
    (design,) = (store / "first_order").iterdir()
    agent = f"td3.agent={design.name}/sb3-seed0-steps300"
    assert _run_td3(store, tmp_path / "wrong", "--set", agent) == 2
    err = capsys.readouterr().err
    where = design / "sb3-seed0-steps300"
    assert f"model in {where} was trained on a different plant" in err
    assert "dt = 0.2 (the run: 0.05)" in err and "params.a = 5 (the run: 2)" in err
    assert "--set plant.a=5" in err and "Traceback" not in err and not (tmp_path / "wrong").exists()
    # On its own plant it runs, from another initial state too: x0 is the test condition, not identity.
    on_its_plant = [*plant, "--set", "plant.x0=0.5", "--set", agent]
    assert _run_td3(store, tmp_path / "right", *on_its_plant) == 0


@pytest.mark.parametrize(
    ("record", "rehash", "expected"),
    [
        ("agent", False, "does not hash to its recorded agent_hash"),
        ("agent", True, "its format-1 configuration and its agent configuration differ in reward.K"),
        ("config", False, "does not hash to its recorded config_hash"),
        ("config", True, "its format-1 configuration and its agent configuration differ in reward.K"),
        ("new agent", True, "K = 2 (preset table1-1: 4)"),
    ],
)
def test_an_edited_configuration_or_hash_is_refused(tmp_path, capsys, record, rehash, expected):
    # A migrated entry keeps its format-1 record ("config", "config_hash") beside its configuration
    # ("agent", "agent_hash"): an edit of either, rehashed or not, is caught; an entry trained now has
    # no format-1 record, and a consistent edit of its K is caught by the run's check of the preset.
    where = _copy_shipped(tmp_path)
    meta = json.loads((where / "metadata.json").read_text())
    if record == "new agent":
        del meta["config"], meta["config_hash"]
    if record == "config":
        meta["config"]["preset"]["K"] = 2.0
        meta["config_hash"] = config_hash(meta["config"]) if rehash else meta["config_hash"]
    else:
        meta["agent"]["reward"]["K"] = 2.0
        meta["agent_hash"] = config_hash(meta["agent"]) if rehash else meta["agent_hash"]
    (where / "metadata.json").write_text(json.dumps(meta))
    assert _run_td3(tmp_path, tmp_path / "out", "--set", "td3.trainer=sb3") == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err


def test_a_hash_edited_to_another_value_is_refused(tmp_path, capsys):
    where = _copy_shipped(tmp_path)
    meta = json.loads((where / "metadata.json").read_text())
    (where / "metadata.json").write_text(json.dumps(meta | {"agent_hash": "0" * 64}))
    assert _run_td3(tmp_path, tmp_path / "out", "--set", "td3.trainer=sb3") == 2
    assert "does not hash to its recorded agent_hash" in capsys.readouterr().err


# --- 13: damaged store files are refused with what is wrong ---------------------------------------


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        ("model.zip is a directory", "expected a file, found a directory"),
        ("metadata is []", "expected an object at the top"),
        ("curve is cut", "curve.csv: the last line is incomplete"),
        ("format 99", "metadata format 99, this version reads format 2"),
    ],
)
def test_damaged_model_folders_exit_2_with_what_is_wrong(tmp_path, capsys, damage, message):
    where = _copy_shipped(tmp_path)
    if damage == "model.zip is a directory":
        (where / "model.zip").unlink()
        (where / "model.zip").mkdir()
    elif damage == "metadata is []":
        (where / "metadata.json").write_text("[]")
    elif damage == "curve is cut":
        text = (where / "curve.csv").read_text()
        (where / "curve.csv").write_text(text[:-8])
    else:
        meta = json.loads((where / "metadata.json").read_text())
        (where / "metadata.json").write_text(json.dumps(meta | {"format": 99}))
    assert _run_td3(tmp_path, tmp_path / "out", "--set", "td3.trainer=sb3") == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


def test_a_damaged_defaults_file_exits_2(tmp_path, capsys):
    _copy_shipped(tmp_path)
    (tmp_path / "defaults.json").write_text("[]")
    assert _run_td3(tmp_path, tmp_path / "out") == 2
    assert "defaults.json: expected an object at the top" in capsys.readouterr().err


def test_the_train_command_of_a_scenario_trained_design_is_the_one_that_made_the_shipped_agent():
    """``<preset>+<scenario>``: the suggested command is the preset's with ``--scenario``, the options
    recorded in the shipped agent's provenance (its seeds were trained together, one of them is this)."""
    import json
    import shlex

    from controllers.td3.store import DEFAULT_STORE
    from controllers.td3.store_keys import model_key

    def options(command: str) -> dict[str, str]:
        words = [w for w in shlex.split(command) if w != "--no-progress"][2:]
        return dict(zip(words[::2], words[1::2], strict=True))

    key = model_key("first_order", "table1-1+combined", 3, "population")
    entry = DEFAULT_STORE / "first_order" / "table1-1+combined" / "population-seed3" / "metadata.json"
    recorded = options(json.loads(entry.read_text())["provenance"]["command"])
    recorded.pop("--store", None)  # where it was stored (the shipped store, models/), not what made it
    suggested = options(key.remake())
    assert suggested.pop("--seed") in recorded.pop("--seed").split(",")
    assert suggested == recorded
