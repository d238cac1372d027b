"""The TD3 agent with integral action (``observation=integral``): its identity leaves every existing
agent's hash alone, the integral is the hand-summed ``e dt`` held by conditional integration, the
SB3 environment, the population trainer and the benchmark's controller observe it alike, and a short
training under a constant load learns to take the load up."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from bench.core.harness import simulate
from bench.core.metrics import evaluate
from bench.workflows.training import resolve_training
from common.errors import ConfigError
from controllers.antiwindup import holds
from controllers.td3.agent import default_config, design_name, from_dict, from_preset
from controllers.td3.controller import TD3Controller
from controllers.td3.env import ResponseShapingEnv
from controllers.td3.integral import AT_BOUND
from controllers.td3.population import _Plants, train_population
from controllers.td3.reward import RewardWeights
from controllers.td3.settings import TD3Hyperparameters
from controllers.td3.store import ModelStore
from controllers.td3.train import build_model, make_env
from plants import make_plant
from scenarios.episodes import draw_episodes
from scenarios.library import load_scenario

MODELS = Path(__file__).resolve().parents[1] / "models"
TABLE1_1 = "929da8b8ebf4"
"""The first 12 hex digits of table1-1's hash on first_order (seed 0, population), as the docs and
the shipped store have named it since configurations were hashed (issue 10)."""


def test_a_default_configuration_hashes_as_before_the_option():
    plant = make_plant("first_order")
    assert from_preset(plant, "table1-1").hash().startswith(TABLE1_1)
    config = default_config(plant, 4.0)
    assert "observation" not in config.to_dict() and config.observation == "paper"
    assert dataclasses.replace(config, observation="paper").hash() == config.hash()


def test_every_shipped_agent_keeps_its_recorded_hash():
    metadata = sorted(MODELS.glob("*/*/*/metadata.json"))
    assert len(metadata) >= 150
    for path in metadata:
        meta = json.loads(path.read_text())
        config = from_dict(meta["agent"])
        # The paper's observation, but for the integral and incremental agents shipped under
        # load-random (issue 17), which are designs of their own (k<K>-<hash>).
        own = "+load-random" in path.parent.parent.name and path.parent.parent.name.startswith("k")
        assert (config.observation in ("integral", "increment")) if own else config.observation == "paper"
        assert config.hash() == meta["agent_hash"], path


def test_the_integral_option_is_another_agent_with_another_label():
    plant = make_plant("first_order")
    paper = from_preset(plant, "table1-1")
    integral = dataclasses.replace(paper, observation="integral")
    assert integral.hash() != paper.hash() and integral.design_hash() != paper.design_hash()
    assert integral.to_dict()["observation"] == "integral"
    assert from_dict(integral.to_dict()) == integral
    assert design_name(paper, preset="table1-1") == "table1-1"
    name = design_name(integral, preset="table1-1")
    assert name == f"k4-{integral.design_hash()[:8]}" and name != design_name(paper)
    request = resolve_training(
        "first_order", "table1-1", overrides=["observation=integral"], trainer="population"
    )
    assert request.config == dataclasses.replace(integral, trainer="population")
    assert request.key.name == name
    with pytest.raises(ConfigError, match="observation must be one of paper, integral"):
        resolve_training("first_order", overrides=["observation=integrl"])


def test_conditional_integration_is_one_rule():
    # excess > 0 above the upper bound; the increment's share of the command pushes it up or down
    assert holds(np.array([0.5]), np.array([0.1])) and not holds(np.array([0.5]), np.array([-0.1]))
    assert not holds(np.array([0.0]), np.array([0.1]))
    assert list(holds(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([[-1.0, 1.0], [-1.0, 1.0]]))) == [
        False,
        True,
    ]


def _integral(env: ResponseShapingEnv, obs: np.ndarray) -> float:
    assert env.observer.observation_size == obs.shape[0]
    return float(obs[-1])


def test_the_integral_is_the_hand_summed_error_and_resets_each_episode():
    plant = make_plant("first_order").replace(x0=(-1.0,), y_ref=(0.6,))
    env = ResponseShapingEnv(plant, RewardWeights(K=4.0), observation="integral")
    assert env.observation_space.shape == (6,)
    actions = np.random.default_rng(0).uniform(-0.9, 0.9, size=40)  # never on a bound
    for _ in range(2):  # the second episode starts from z = 0 again
        obs, _ = env.reset()
        total = 0.0
        assert _integral(env, obs) == 0.0
        for a in actions:
            e = 0.6 - env.state[0]  # r - y of the state the action is taken at
            obs, *_ = env.step(np.array([a]))
            total += e * plant.dt
            assert _integral(env, obs) == pytest.approx(total, rel=1e-6, abs=1e-7)  # float32 observation
        assert abs(total) > 0.1


@pytest.mark.parametrize(
    ("x0", "action", "held"),
    [
        (-1.0, 1.0, True),  # clamping: on either bound z holds, whatever the error's sign
        (-1.0, -1.0, True),
        (1.0, -1.0, True),
        (1.0, 1.0, True),
        (-1.0, 1.0 - 2 * AT_BOUND, False),  # off the bound: integrates
        (1.0, -1.0 + 2 * AT_BOUND, False),
    ],
)
def test_the_integral_holds_while_the_command_is_on_a_bound(x0, action, held):
    plant = make_plant("first_order").replace(x0=(x0,), y_ref=(0.0,))
    env = ResponseShapingEnv(plant, RewardWeights(K=4.0), observation="integral")
    env.reset()
    before, e = 0.0, -x0
    for _ in range(3):
        obs, *_ = env.step(np.array([action]))
        expected = before if held else before + e * plant.dt
        assert _integral(env, obs) == pytest.approx(expected, rel=1e-6)
        before, e = _integral(env, obs), -env.state[0]


def test_the_sb3_environment_and_the_population_observe_the_same_integral(constant_load):
    """Two agents of one group under a load from the start, the same actions (some on the bounds):
    each row of the population's observations is its own environment's, bit for bit."""
    plant = make_plant("first_order")
    configs = [
        dataclasses.replace(from_preset(plant, "table1-1", seed=s, total_steps=2000), observation="integral")
        for s in (0, 1)
    ]
    configs = [c.trained_under(load_scenario(constant_load), plant) for c in configs]
    envs = [make_env(c, plant) for c in configs]
    batch = _Plants(plant, configs, np.random.default_rng(0))
    out = np.zeros((2, batch.observer.observation_size), dtype=np.float32)
    batch.reset(out)
    first = [env.reset()[0] for env in envs]
    np.testing.assert_array_equal(out, np.stack(first))
    actions = np.random.default_rng(1).uniform(-1.6, 1.6, size=(60, 2, 1)).clip(-1.0, 1.0)
    assert np.mean(np.abs(actions) == 1.0) > 0.2
    for action in actions:
        rewards = batch.step(action, out)
        steps = [env.step(a) for env, a in zip(envs, action, strict=True)]
        np.testing.assert_array_equal(out, np.stack([s[0] for s in steps]))
        np.testing.assert_array_equal(rewards, [s[1] for s in steps])
    assert np.all(out[:, -1] != 0.0)


def _saturating_controller(config, plant) -> TD3Controller:
    """An untrained integral agent whose actor's last layer is scaled up, so that its tanh sits on
    +-1 on many steps."""
    model = build_model(make_env(config, plant), config.hyper, config.seed)
    last = [m for m in model.policy.actor.mu if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(1e4)
        last.bias.mul_(1e4)
    meta = {
        "agent": config.to_dict(),
        "agent_hash": config.hash(),
        "trainer": config.trainer,
        "seed": config.seed,
        "model_sha256": "",
    }
    return TD3Controller(plant, model, "test", meta, [])


def test_the_benchmarks_controller_integrates_its_own_bounded_command():
    """Through the harness (which alone saturates): the controller's observation holds the hand-summed
    error, held on the steps its command sat on either bound (clamping). The actor's actions are
    scripted on top of its own: 20 steps on the upper bound, 20 on the lower, 40 inside."""
    plant = make_plant("first_order").replace(x0=(-1.0,), y_ref=(0.6,))
    config = dataclasses.replace(default_config(plant, 4.0), observation="integral")
    controller = _saturating_controller(config, plant)
    seen: list[np.ndarray] = []
    original = controller.policy.action

    script = [1.0] * 20 + [-1.0] * 20 + [0.3] * 40

    def action(obs: np.ndarray) -> np.ndarray:
        seen.append(np.array(obs))
        out = np.array(original(obs))
        out[...] = script[len(seen) - 1]
        return out

    controller.policy.action = action  # type: ignore[method-assign]
    traj = simulate(plant, controller, 80)
    a = traj.u_cmd[:, 0]  # the bounds are +-1: the command is the normalised action
    on_bound = (a >= 1.0 - AT_BOUND).astype(float) - (a <= -1.0 + AT_BOUND)
    z, expected, held = 0.0, [], 0
    for k in range(len(traj.t)):
        expected.append(z)
        step = plant.dt * traj.e[k, 0]
        if on_bound[k] != 0:
            held += 1
        else:
            z += step
    assert held == 40 and len(traj.t) == 80
    np.testing.assert_allclose([o[-1] for o in seen], expected, rtol=1e-6, atol=1e-7)


def _weights(agent) -> list[np.ndarray]:
    return [t.detach().numpy().copy() for t in agent.model.policy.state_dict().values()]


def test_population_training_with_the_integral_is_bit_reproducible():
    plant = make_plant("first_order")
    hyper = TD3Hyperparameters(learning_starts=200)
    config = dataclasses.replace(
        default_config(plant, 4.0, total_steps=600, hyper=hyper), observation="integral"
    )
    a, b = train_population([config])[0], train_population([config])[0]
    assert a.curve.equals(b.curve) and len(a.curve) == 3
    assert all(np.array_equal(x, y) for x, y in zip(_weights(a), _weights(b), strict=True))
    assert a.model.observation_space.shape == (6,)
    paper = train_population([dataclasses.replace(config, observation="paper")])[0]
    assert paper.model.observation_space.shape == (5,)
    assert not a.curve["return"].equals(paper.curve["return"])


def _controller(agent, plant) -> TD3Controller:
    """The harness controller of a trained population agent (not stored)."""
    meta = {
        "agent": agent.config.to_dict(),
        "agent_hash": agent.config_hash,
        "trainer": agent.config.trainer,
        "seed": agent.config.seed,
        "model_sha256": "",
    }
    return TD3Controller(plant, agent.model, "test", meta, [])


@pytest.mark.slow
def test_under_a_load_drawn_per_episode_the_integral_agent_settles_closer_than_the_papers():
    """Three seeds of each observation, 20 000 steps under ``load-random`` (a load of size, sign and
    time drawn per episode, which the paper's (e, e') cannot see), judged on 30 evaluation episodes of
    it (seed 0, the stream ``bench robust`` draws, disjoint from training's). Measured once
    (population, 1 thread, 41 s): median SSE 1.52-2.20 % (integral) against 4.02-5.46 % (paper), every
    integral seed below every paper seed; asserted on the medians over the seeds, with a factor 1.5
    to spare."""
    plant, hyper = make_plant("first_order"), TD3Hyperparameters(learning_starts=1000)
    scenario = load_scenario("load-random")
    configs = [
        dataclasses.replace(
            default_config(plant, 4.0, total_steps=20_000, hyper=hyper, seed=seed), observation=observation
        ).trained_under(scenario, plant)
        for observation in ("paper", "integral")
        for seed in (0, 1, 2)
    ]
    agents = train_population(configs)
    episodes = draw_episodes(scenario, plant, 200, seed=0, episodes=range(30))
    sse: dict[str, list[float]] = {"paper": [], "integral": []}
    for agent in agents:
        controller = _controller(agent, plant)
        runs = [
            simulate(e.truth, controller, 200, x0=e.x0, reference=e.reference, disturbances=e.disturbances)
            for e in episodes
        ]
        sse[agent.config.observation].append(float(np.nanmedian([evaluate(t, plant.name).SSE for t in runs])))
    assert 1.5 * np.median(sse["integral"]) < np.median(sse["paper"]), sse


def test_bench_train_and_run_an_integral_agent_under_a_load_end_to_end(tmp_path, capsys, constant_load):
    """Both trainers through the command line, a short training under a constant load; the stored
    agents observe the integral, and bench run evaluates them under the library's load-step."""
    from bench.cli import main

    store = tmp_path / "store"
    for trainer in ("population", "sb3"):
        overrides = ["observation=integral", "learning_starts=1000", "episode.steps=200"]
        request = resolve_training(
            "first_order",
            seed=0,
            steps=1100,
            store=store,
            overrides=overrides,
            trainer=trainer,
            scenario=constant_load,
        )
        args = ["train", "--plant", "first_order", "--seed", "0", "--steps", "1100", "--trainer", trainer]
        sets = [word for item in overrides for word in ("--set", item)]
        assert main([*args, *sets, "--scenario", constant_load, "--store", str(store), "--no-progress"]) == 0
        assert request.key.label in capsys.readouterr().out
        meta = ModelStore(store).metadata(request.key)
        assert meta["agent"]["observation"] == "integral" and meta["agent_hash"] == request.config.hash()
        run = ["run", "--plant", "first_order", "--controllers", "td3", "--scenario", "load-step"]
        out = tmp_path / trainer
        picks = ["--set", f"td3.store={store}", "--set", f"td3.agent={request.key.label}"]
        assert main([*run, *picks, "--out", str(out), "--no-progress"]) == 0
        metrics = pd.read_csv(out / "metrics.csv")
        assert len(metrics) == 1 and np.isfinite(metrics["SSE"].iloc[0])


def test_bench_tune_takes_the_observation_as_a_fixed_option(tmp_path):
    from bench.tune.plan import resolve_tune
    from bench.tune.study import PARAMETERS

    plan = resolve_tune(
        "first_order", "Tr<=0.35", out=tmp_path / "tune", overrides=["observation=integral"], store=tmp_path
    )
    assert plan.template.observation == "integral" and "observation" not in PARAMETERS
    assert (
        plan.candidate({"K": 4.0, "lambda1": 0.0, "lambda2": 0.0, "w1": 1.0, "w2": 1e-3}).observation
        == "integral"
    )
    default = resolve_tune("first_order", "Tr<=0.35", out=tmp_path / "default", store=tmp_path)
    assert default.template.observation == "paper" and "observation" not in default.template.to_dict()
