"""The TD3 agent: presets, the SB3 extension, seeded reproducibility, a short real training, the store."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from bench.cli import main
from controllers.td3.agent import from_preset
from controllers.td3.observation import ErrorObserver, scale_action
from controllers.td3.presets import get_preset, list_presets, presets
from controllers.td3.settings import TD3Hyperparameters, TrainSettings
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import ModelKey, ModelStoreError
from controllers.td3.train import build_model, make_env, train
from plants import ConfigError, make_plant

SHORT = 1500
"""Steps of the quick trainings: 1000 random steps, then 500 gradient steps."""


def test_every_table_entry_is_a_preset_with_the_papers_numbers():
    assert len(presets()) == 7 + 7 + 6
    assert list_presets("pendulum") == [f"table3-{i}" for i in range(1, 7)]
    p = get_preset("table2-3")
    assert (p.plant, p.K, p.lambda1, p.lambda2, p.w1, p.w2) == ("second_order", 6.0, 1.0, 0.0, 1.0, 0.0001)
    assert dict(p.published) == {"Tr": 1.6, "Ts": 3.8, "O": 19.0, "SSE": 0.3, "CE": 42.68}
    assert "Ts" not in get_preset("table1-1").published  # Table I gives no settling time
    assert (p.episodes, p.episode_steps, p.random_init) == (150, 1000, False)
    pend = get_preset("table3-3")
    assert (pend.episodes, pend.episode_steps, pend.random_init) == (1000, 200, True)


def test_unknown_or_mismatched_presets_are_refused():
    with pytest.raises(ConfigError, match="valid: table1-1"):
        get_preset("table9-9")
    with pytest.raises(ConfigError, match="is for plant 'first_order'"):
        get_preset("table1-1", "pendulum")


def test_networks_and_learning_rates_are_the_papers():
    model = build_model(make_env(from_preset(make_plant("first_order"), "table1-1")), TD3Hyperparameters(), 0)
    model.learn(total_timesteps=1010)  # past learning_starts, so SB3 has run its learning-rate update
    assert model.actor.optimizer.param_groups[0]["lr"] == 1e-4
    assert model.critic.optimizer.param_groups[0]["lr"] == 1e-3
    widths = [m.out_features for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
    assert widths == [16, 32, 16, 1]
    for q in model.critic.q_networks:
        assert [m.out_features for m in q if isinstance(m, torch.nn.Linear)] == [16, 32, 16, 1]
        assert sum(isinstance(m, torch.nn.ReLU) for m in q) == 3
    assert (model.tau, model.gamma, model.batch_size, model.buffer_size) == (0.001, 0.99, 128, 100_000)
    assert (model.policy_delay, model.target_policy_noise, model.target_noise_clip) == (2, 0.2, 0.5)


def _params(model) -> list[np.ndarray]:
    return [p.detach().numpy().copy() for p in model.policy.parameters()]


def test_seeded_training_is_bit_reproducible():
    plant = make_plant("first_order")
    runs = [train(plant, TrainSettings("table1-1", seed=s, total_steps=SHORT)) for s in (3, 3, 4)]
    same = zip(_params(runs[0].model), _params(runs[1].model), strict=True)
    assert all(np.array_equal(a, b) for a, b in same)
    assert runs[0].curve.equals(runs[1].curve) and runs[0].config_hash == runs[1].config_hash
    assert not np.array_equal(_params(runs[0].model)[0], _params(runs[2].model)[0])


def _episode_return(model, plant, preset) -> float:
    """Return of one deterministic episode (the presets used here start from the paper's fixed x0)."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(make_env(from_preset(plant, preset)))
    mean, _ = evaluate_policy(model, env, n_eval_episodes=1, deterministic=True)
    return float(mean)


def test_a_short_real_training_beats_the_untrained_policy():
    plant, preset = make_plant("first_order"), get_preset("table1-1")
    untrained = build_model(make_env(from_preset(plant, preset)), TD3Hyperparameters(), 0)
    trained = train(plant, TrainSettings("table1-1", seed=0, total_steps=4000)).model
    before, after = _episode_return(untrained, plant, preset), _episode_return(trained, plant, preset)
    assert after > before + 0.2 * abs(before), (before, after)


def _train_cli(preset: str, store, *extra: str) -> int:
    plant = get_preset(preset).plant
    args = ["train", "--plant", plant, "--preset", preset, "--store", str(store), "--no-progress", *extra]
    return main(args)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    assert _train_cli("table1-3", root, "--steps", str(SHORT)) == 0
    return ModelStore(root)


KEY = ModelKey("first_order", "table1-3", 0, steps=SHORT)
"""The agent of the fixture ``store``: a short training is stored apart from the full-length one."""


def test_training_stores_model_metadata_and_curve(store):
    meta = store.metadata(KEY)
    assert meta["steps"] == SHORT and meta["threads"] == 1 and meta["seed"] == 0 and meta["trainer"] == "sb3"
    assert len(meta["agent_hash"]) == 64 and meta["steps_per_second"] > 0 and meta["label"] == KEY.label
    assert meta["provenance"]["packages"]["stable-baselines3"] != "not installed"
    curve = store.curve(KEY)
    assert list(curve.columns) == ["episode", "steps", "return"] and len(curve) == 1


def test_stored_policy_runs_through_the_harness_with_the_training_observation(store, tmp_path):
    out = tmp_path / "run"
    args = [
        "run",
        "--plant",
        "first_order",
        "--preset",
        "table1-3",
        "--controllers",
        "td3,place",
        "--set",
        f"td3.store={store.root}",
        "--set",
        f"td3.steps={SHORT}",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(args) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["target"]["K"] == 1.0 and config["steps"] == 1000
    assert config["designs"]["td3"]["preset"] == "table1-3"
    assert (out / "training_curves.csv").exists() and (out / "figures" / "training.png").exists()
    # The controller's first command is the policy's action on the env's first observation.
    model, _ = store.load(KEY)
    plant = make_plant("first_order")
    obs = ErrorObserver(plant, 1.0).reset(np.array(plant.x0), np.array(plant.y_ref))
    u0 = scale_action(plant, model.predict(obs, deterministic=True)[0])
    first = (out / "trajectories.csv").read_text().splitlines()[1].split(",")
    header = (out / "trajectories.csv").read_text().splitlines()[0].split(",")
    assert float(first[header.index("u_cmd")]) == pytest.approx(float(u0[0]), abs=1e-12)


def _run_td3(root, capsys) -> tuple[int, str]:
    code = main(
        [
            "run",
            "--plant",
            "first_order",
            "--preset",
            "table1-3",
            "--controllers",
            "td3",
            "--set",
            f"td3.store={root}",
            "--set",
            f"td3.steps={SHORT}",
            "--out",
            str(root / "out"),
            "--no-progress",
        ]
    )
    return code, capsys.readouterr().err


def test_missing_policy_says_which_train_command_makes_one(tmp_path, capsys):
    code, err = _run_td3(tmp_path, capsys)
    assert code == 2 and f"bench train --plant first_order --preset table1-3 --seed 0 --steps {SHORT}" in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("damage", ["flip", "truncate", "metadata"])
def test_corrupted_truncated_or_mismatched_models_are_refused(store, tmp_path, capsys, damage):
    import shutil

    root = tmp_path / "copy"
    shutil.copytree(store.root, root)
    where = ModelStore(root).directory(KEY)
    blob = bytearray((where / "model.zip").read_bytes())
    if damage == "flip":
        blob[len(blob) // 2] ^= 0xFF
        (where / "model.zip").write_bytes(bytes(blob))
    elif damage == "truncate":
        (where / "model.zip").write_bytes(bytes(blob[: len(blob) // 2]))
    else:
        meta = json.loads((where / "metadata.json").read_text())
        meta["preset"] = "table1-1"
        (where / "metadata.json").write_text(json.dumps(meta))
    code, err = _run_td3(root, capsys)
    assert code == 2 and "Traceback" not in err
    assert ("mismatched" if damage == "metadata" else "corrupted or truncated") in err
    with pytest.raises(ModelStoreError):
        ModelStore(root).load(KEY)


@pytest.mark.slow
def test_full_training_of_table1_1_meets_the_papers_rise_time(tmp_path):
    from bench.core.config import resolve
    from bench.core.runner import run

    assert _train_cli("table1-1", tmp_path) == 0
    config = resolve("first_order", "td3", preset="table1-1", overrides=[f"td3.store={tmp_path}"])
    m = run(config).metrics.iloc[0]
    assert m.Tr == pytest.approx(0.55, rel=0.2) and m.SSE <= 1.0
    assert math.isfinite(m.Ts)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--plant", "first_order", "--preset", "table9-1"], "valid: table1-1"),
        (["--plant", "pendulum", "--preset", "table1-1"], "is for plant 'first_order'"),
        (["--plant", "first_order", "--preset", "table1-1", "--steps", "0"], "--steps must be"),
        (["--plant", "first_order", "--preset", "table1-1", "--threads", "0"], "threads must be"),
        (["--plant", "first_order", "--preset", "table1-1", "--set", "actor_lr=-1"], "actor_lr must be"),
        (
            ["--plant", "first_order", "--preset", "table1-1", "--set", "colour=red"],
            "unknown training setting",
        ),
    ],
)
def test_bad_training_input_exits_2_and_stores_nothing(tmp_path, capsys, args, message):
    assert main(["train", *args, "--store", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []
