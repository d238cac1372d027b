"""Training under a scenario (domain randomisation): the agent's training episodes are the scenario's
training draws (the one ``draw_episodes``, stream TRAINING, the agent's seed), the agent is stored
apart from the nominal one, nominal training is unchanged, and ``td3,td3@LABEL`` runs both agents in
one ``bench robust``."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pandas as pd
import pytest

from bench.workflows.training import resolve_training, train_population_and_store
from controllers.td3.agent import from_preset
from controllers.td3.env import ResponseShapingEnv
from controllers.td3.population import train_population
from controllers.td3.settings import TD3Hyperparameters
from controllers.td3.store import ModelStore
from controllers.td3.train import curve_columns, train_agent
from plants import make_plant
from scenarios.episodes import TRAINING, draw_episodes
from scenarios.library import load_scenario

SHORT = ["learning_starts=200", "episode.steps=250"]
"""A real but short training: 1500 steps, six episodes of 250 steps, learning from step 200."""
STEPS = 1500


def _weights(model) -> str:
    digest = hashlib.sha256()
    for tensor in model.policy.state_dict().values():
        digest.update(tensor.detach().numpy().tobytes())
    return digest.hexdigest()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A nominal agent (seed 0) and two agents trained under ``mismatch`` (seeds 0, 1), one call."""
    store = tmp_path_factory.mktemp("store")
    common = {"steps": STEPS, "store": store, "overrides": SHORT, "trainer": "population"}
    requests = [
        resolve_training("first_order", "table1-1", seed=0, **common),
        resolve_training("first_order", "table1-1", seed=0, scenario="mismatch", **common),
        resolve_training("first_order", "table1-1", seed=1, scenario="mismatch", **common),
    ]
    stored = train_population_and_store(requests, command="test", progress=False)
    return store, requests, stored


def test_a_scenario_trained_agent_is_stored_under_its_own_label_and_hash(trained):
    store, (nominal, under, _), _ = trained
    assert under.key.label == f"{nominal.key.name}+mismatch/population-seed0-steps{STEPS}"
    assert under.config.hash() != nominal.config.hash()
    assert under.config.scenario is not None and under.config.scenario["name"] == "mismatch"
    meta = ModelStore(store).metadata(under.key)
    assert meta["agent_hash"] == under.config.hash() and meta["agent"]["scenario"] == under.config.scenario
    both = [ModelStore(store).load(r.key)[0] for r in (nominal, under)]
    assert _weights(both[0]) != _weights(both[1])  # same seed, other plants seen: another agent


def test_its_training_episodes_saw_the_scenarios_training_draws_of_its_seed(trained):
    store, requests, _ = trained
    plant, scenario = make_plant("first_order"), load_scenario("mismatch")
    curves = {}
    for request in requests[1:]:
        curve = ModelStore(store).curve(request.key)
        seed = request.config.seed
        drawn = draw_episodes(scenario, plant, 251, seed=seed, episodes=range(len(curve)), stream=TRAINING)
        for name in plant.params:
            assert curve[f"truth.{name}"].tolist() == [e.truth.params[name] for e in drawn]
        evaluation = draw_episodes(scenario, plant, 251, seed=seed, episodes=range(len(curve)))
        assert all(e.truth.params != d.truth.params for e, d in zip(evaluation, drawn, strict=True))
        assert len(curve) == STEPS // 250 and curve["truth.a"].nunique() == len(curve)
        curves[seed] = curve
    # One group, per-agent truths: each agent drew from its own seed.
    assert not np.allclose(curves[0]["truth.a"], curves[1]["truth.a"])
    nominal_curve = ModelStore(store).curve(requests[0].key)
    assert list(nominal_curve.columns) == ["episode", "steps", "return"]


def test_nominal_training_is_bit_identical_to_before_scenarios():
    """Recorded at commit c7b633f (before training under a scenario existed), 1 thread: the
    configuration hashes and returns of two table1-1 agents trained together for 2000 steps. The first
    episode is the random-action phase (numpy only: exact anywhere); the second learns (torch), equal
    here bit for bit, and to float32 summation order on another CPU."""
    plant = make_plant("first_order")
    configs = [
        from_preset(
            plant, "table1-1", seed=s, trainer="population", total_steps=2000, hyper=TD3Hyperparameters()
        )
        for s in (0, 1)
    ]
    agents = train_population(configs)
    recorded = {
        "a0cb2682d05514b9b93226c7d37270c605e3a2d77bb223dbffe36a3d5591cbc7": (
            -1866.8133419999067,
            -879.3169612304009,
        ),
        "d6624e9c5a14c2960024b2b4314054a172daff832bcc34cf42c13bbd63da87cf": (
            -1821.3864795417758,
            -652.9491133462288,
        ),
    }
    for agent in agents:
        first, second = recorded[agent.config_hash]
        assert agent.curve["return"].iloc[0] == first
        assert agent.curve["return"].iloc[1] == pytest.approx(second, rel=1e-5)


def test_the_sb3_environment_runs_each_episode_on_its_draw():
    plant = make_plant("second_order")
    config = from_preset(plant, "table2-2", seed=3, trainer="sb3", total_steps=2000)
    config = dataclasses.replace(config, scenario=load_scenario("combined").to_dict())
    draws = config.training_draws(plant)
    assert draws is not None and draws.start and not draws.reference
    env = ResponseShapingEnv(plant, config.reward, config.episode, draws=draws)
    expected = config.training_episodes(plant, [0, 1])
    for episode in expected:
        env.reset()
        assert np.array_equal(env.state, episode.x0)
        for _ in range(config.episode.episode_steps):
            _, reward, _, truncated, info = env.step(np.zeros(1))
            assert np.isfinite(reward)
        assert truncated and info["truth"] == dict(episode.truth.params)
        assert episode.load is not None and info["load"] == episode.load.columns(plant.input_names)


@pytest.mark.parametrize("trainer", ["population", "sb3"])
def test_the_training_curve_records_each_episodes_drawn_load(trainer):
    """load-random draws a load's size and time per episode: the curve holds them, as episodes.csv
    names them, equal to the training stream's draws of the agent's seed (not the evaluation's)."""
    plant = make_plant("first_order")
    hyper = TD3Hyperparameters(learning_starts=100)
    config = from_preset(plant, "table1-1", seed=2, trainer=trainer, total_steps=600, hyper=hyper)
    config = dataclasses.replace(
        config,
        scenario=load_scenario("load-random").to_dict(),
        episode=dataclasses.replace(config.episode, episode_steps=200),
    )
    assert curve_columns(config)[-2:] == ["load_time", "load_u"]
    agent = train_population([config])[0] if trainer == "population" else train_agent(config)
    drawn = config.training_episodes(plant, range(3))
    assert len(agent.curve) == 3
    for column in ("load_time", "load_u"):
        expected = [e.load.columns(plant.input_names)[column] for e in drawn]
        assert agent.curve[column].tolist() == expected
    assert agent.curve["load_u"].nunique() == 3 and agent.curve["load_u"].abs().max() <= 0.3
    evaluation = draw_episodes(load_scenario("load-random"), plant, 201, seed=2, episodes=range(3))
    assert [e.load.times for e in evaluation] != [e.load.times for e in drawn]


def test_a_population_trains_under_every_part_of_a_scenario():
    """combined: truth, start, measurement noise and a load step, per agent."""
    plant = make_plant("pendulum")
    hyper = TD3Hyperparameters(learning_starts=100)
    configs = [
        from_preset(plant, "table3-3", seed=s, trainer="population", total_steps=400, hyper=hyper)
        for s in (0, 1)
    ]
    scenario = load_scenario("combined").to_dict()
    configs = [dataclasses.replace(c, scenario=scenario) for c in configs]
    agents = train_population(configs)
    for agent in agents:
        assert np.all(np.isfinite(agent.curve["return"])) and len(agent.curve) == 2
        assert agent.config.scenario is not None and "max_speed" in agent.config.scenario["truth"]
        assert (agent.curve["truth.max_speed"] == 8.0).all()  # the pendulum's override, resolved


def test_bench_robust_runs_the_nominal_and_the_scenario_trained_agent_side_by_side(trained, tmp_path):
    from bench.cli import main

    store, (nominal, under, _), _ = trained
    variant = f"td3@{under.key.label}"
    out = tmp_path / "robust"
    args = ["robust", "--plant", "first_order", "--scenario", "mismatch", "--episodes", "2", "--steps", "60"]
    args += ["--controllers", f"td3,{variant}", "--set", "K=4", "--set", f"td3.agent={nominal.key.label}"]
    args += ["--set", f"td3.store={store}", "--set", f"{variant}.store={store}", "--workers", "1"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    metrics = pd.read_csv(out / "metrics.csv")
    assert set(metrics["controller"]) == {"td3", variant}
    designs = json.loads((out / "config.json").read_text(encoding="utf-8"))["designs"]
    assert designs[variant]["label"] == under.key.label and designs["td3"]["label"] == nominal.key.label
    assert designs[variant]["agent_hash"] == under.config.hash()
    assert designs[variant]["training_scenario"] == "mismatch" and designs["td3"]["training_scenario"] is None


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "--plant", "first_order", "--scenario", "nosuch"], "unknown scenario 'nosuch'"),
        (["run", "--plant", "first_order", "--controllers", "td3@"], "after '@' give a label"),
        (["run", "--plant", "first_order", "--controllers", "nosuch@x"], "unknown controller"),
        (["run", "--plant", "first_order", "--controllers", "td3@x,td3@x"], "more than once"),
        (["run", "--plant", "first_order", "--controllers", "td3@bad label"], "after '@' give a label"),
    ],
)
def test_bad_scenario_training_and_variant_input_exits_2(tmp_path, capsys, args, message):
    from bench.cli import main

    assert main([*args, "--no-progress"]) == 2
    assert message in capsys.readouterr().err
