"""The TD3 agent with an incremental action (``observation=increment``): its command is the previous one
moved by ``STEP`` times the action and clipped; the SB3 environment, the population trainer and the
benchmark's controller issue and observe it alike; it is another design; and the mechanism is
offset-free: a fixed policy whose zero lies at ``m = 0`` settles a loaded plant at zero error, where
the same policy setting the command directly settles at the offset computed by hand."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.core.harness import simulate
from controllers.td3.agent import default_config, from_preset
from controllers.td3.controller import TD3Controller
from controllers.td3.env import ResponseShapingEnv
from controllers.td3.increment import STEP, BatchIncrementObserver
from controllers.td3.observation import BatchErrorObserver, ErrorObserver, scale_action
from controllers.td3.population import _Plants, train_population
from controllers.td3.settings import TD3Hyperparameters
from controllers.td3.train import build_model, make_env
from plants import make_plant
from scenarios.episodes import draw_episodes
from scenarios.library import load_scenario


def test_the_command_is_the_previous_one_moved_and_clipped_and_is_observed_next():
    plant = make_plant("first_order")
    observer = BatchIncrementObserver(plant, [4.0, 2.0])
    paper = BatchErrorObserver(plant, [4.0, 2.0])
    x, r = np.array([[1.0], [0.5]]), np.zeros(1)
    first = observer.reset(x, r)
    np.testing.assert_array_equal(first[:, :-1], paper.reset(x, r))
    assert observer.observation_size == paper.observation_size + 1 and np.all(first[:, -1] == 0.0)
    expected = np.zeros((2, 1))
    for action in ([1.0, -0.5], [1.0, -1.0], [1.0, 0.25], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0], [-0.3, 1.0]):
        a = np.array(action)[:, None]
        expected = np.clip(expected + STEP * a, -1.0, 1.0)
        np.testing.assert_allclose(observer.command(a), expected, rtol=0, atol=1e-15)
        obs = observer.observe(x, r)
        np.testing.assert_allclose(obs[:, -1:], expected.astype(np.float32))
    assert expected[0, 0] == pytest.approx(1.0 - 0.3 * STEP) and expected[1, 0] == pytest.approx(0.55)
    single = ErrorObserver(plant, 4.0, BatchIncrementObserver)
    single.reset(x[0], r)
    assert single.command(np.array([0.5])) == pytest.approx([0.5 * STEP])
    observer.reset(x, r)
    assert np.all(observer.u == 0.0)  # every episode starts from a zero command


def test_the_sb3_environment_and_the_population_issue_the_same_commands(constant_load):
    """Two agents of one group under a constant load, the same actions (some driving the command onto
    a bound): each row of the population's observations and rewards is its own environment's, bit
    for bit, and the environment applied the hand-computed command."""
    plant = make_plant("first_order")
    configs = [
        dataclasses.replace(from_preset(plant, "table1-1", seed=s, total_steps=2000), observation="increment")
        for s in (0, 1)
    ]
    configs = [c.trained_under(load_scenario(constant_load), plant) for c in configs]
    envs = [make_env(c, plant) for c in configs]
    batch = _Plants(plant, configs, np.random.default_rng(0))
    out = np.zeros((2, batch.observer.observation_size), dtype=np.float32)
    batch.reset(out)
    np.testing.assert_array_equal(out, np.stack([env.reset()[0] for env in envs]))
    actions = np.random.default_rng(1).uniform(-1.0, 1.0, size=(60, 2, 1))
    actions[:12] = 1.0  # 12 steps up: the command reaches its bound and stays there
    command = np.zeros((2, 1))
    for action in actions:
        command = np.clip(command + STEP * action, -1.0, 1.0)
        rewards = batch.step(action, out)
        steps = [env.step(a) for env, a in zip(envs, action, strict=True)]
        np.testing.assert_array_equal(out, np.stack([s[0] for s in steps]))
        np.testing.assert_array_equal(rewards, [s[1] for s in steps])
        applied = np.stack([s[4]["u"] for s in steps])
        np.testing.assert_allclose(applied, plant.saturate(scale_action(plant, command)), atol=1e-12)
        np.testing.assert_allclose(out[:, -1:], command.astype(np.float32))


class _Proportional:
    """A fixed policy ``a = clip(g m)`` with ``m = e' + K e`` read from the observation."""

    def __init__(self, gain: float, m_index: int) -> None:
        self.gain, self.m_index = gain, m_index

    def action(self, obs: np.ndarray) -> np.ndarray:
        return np.clip([self.gain * float(obs[self.m_index])], -1.0, 1.0)


@pytest.mark.parametrize("observation", ["paper", "increment"])
def test_an_incremental_policy_settles_a_constant_load_without_offset(constant_load, observation):
    """first_order (x' = -2x + 3u, dt 0.05, Euler), r = 0, a constant load d = -0.3 on the input. The
    policy a = g m with g = 0.1 (``m = e' + K e``, K = 4; the sampled loop's poles 0.88 and -0.34).
    Setting the command (paper): at rest e' = 0, so u = g K e and 0 = -2x + 3(u + d) with e = -x give
    e = -3d / (2 + 3 g K) = 0.28125. Moving the command (increment, u' = g STEP / dt m: a PI of gains
    0.4 and 1.6, poles near -1.6 +- 1.5j): at rest the policy's output is zero, so m = 0 and e = 0."""
    plant = make_plant("first_order").replace(x0=(0.0,), y_ref=(0.0,))
    config = dataclasses.replace(default_config(plant, 4.0), observation=observation)
    model = build_model(make_env(config, plant), config.hyper, config.seed)
    meta = {"agent": config.to_dict(), "agent_hash": config.hash(), "trainer": config.trainer,
            "seed": config.seed, "model_sha256": ""}  # fmt: skip
    controller = TD3Controller(plant, model, "test", meta, [])
    controller.policy = _Proportional(0.1, m_index=2)  # [x, x_tg, m, m_tg, K(, u)]
    episode = draw_episodes(load_scenario(constant_load), plant, 600, seed=0, episodes=[0])[0]
    trajectory = simulate(plant, controller, 600, x0=episode.x0, disturbances=episode.disturbances)
    e_end = -trajectory.y[-1, 0]
    if observation == "paper":
        assert e_end == pytest.approx(-3 * -0.3 / (2 + 3 * 0.1 * 4.0), rel=1e-6)
    else:
        assert abs(e_end) < 1e-6
        assert trajectory.u_cmd[-1, 0] == pytest.approx(0.3, rel=1e-6)  # the command holds -d


def test_the_increment_is_another_design_and_trains_reproducibly():
    plant = make_plant("first_order")
    hyper = TD3Hyperparameters(learning_starts=100)
    paper = from_preset(plant, "table1-1", seed=0, trainer="population", total_steps=400, hyper=hyper)
    config = dataclasses.replace(paper, observation="increment")
    assert config.hash() != paper.hash() and config.to_dict()["observation"] == "increment"
    assert "observation" not in paper.to_dict()  # the paper's agents keep their hashes
    a, b = train_population([config])[0], train_population([config])[0]
    assert a.curve.equals(b.curve) and np.isfinite(a.curve["return"]).all()
    env = ResponseShapingEnv(plant, config.reward, config.episode, observation="increment")
    assert a.model.observation_space.shape == env.observation_space.shape == (6,)


@pytest.mark.slow
def test_under_a_load_drawn_per_episode_the_incremental_agent_rejects_it():
    """Two seeds of each of the integral and the incremental agent, 20 000 steps under
    ``load-random``, judged on 30 evaluation episodes of it (seed 0, the stream ``bench robust`` draws,
    disjoint from training's) against ``SSE <= 0.5`` %: the incremental agents meet it in most
    episodes, the integral ones in few. Measured once (2 workers, 47 s): increment 30 and 30 of 30,
    integral 7 and 4 of 30; asserted with room: at least 80 % against at most 50 %."""
    from bench.core.metrics import evaluate

    plant, hyper = make_plant("first_order"), TD3Hyperparameters(learning_starts=1000)
    scenario = load_scenario("load-random")
    configs = [
        dataclasses.replace(
            default_config(plant, 4.0, total_steps=20_000, hyper=hyper, seed=seed), observation=observation
        ).trained_under(scenario, plant)
        for observation in ("integral", "increment")
        for seed in (0, 1)
    ]
    agents = train_population(configs, workers=2)
    episodes = draw_episodes(scenario, plant, 200, seed=0, episodes=range(30))
    met: dict[str, list[float]] = {"integral": [], "increment": []}
    for agent in agents:
        meta = {"agent": agent.config.to_dict(), "agent_hash": agent.config_hash, "trainer": "population",
                "seed": agent.config.seed, "model_sha256": ""}  # fmt: skip
        controller = TD3Controller(plant, agent.model, "test", meta, [])
        runs = [
            simulate(e.truth, controller, 200, x0=e.x0, reference=e.reference, disturbances=e.disturbances)
            for e in episodes
        ]
        met[agent.config.observation].append(
            float(np.mean([evaluate(t, plant.name).SSE <= 0.5 for t in runs]))
        )
    print(f"\nshare of episodes meeting SSE <= 0.5 %: {met}")
    assert min(met["increment"]) >= 0.8 and max(met["integral"]) <= 0.5, met
