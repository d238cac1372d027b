"""The TD3 learning environment: Gymnasium/SB3 conformance, the paper's observation and reward by hand."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

from bench.core.harness import simulate
from controllers.td3.env import ENV_ID, EnvSettings, ResponseShapingEnv, initial_state_box, register_env
from controllers.td3.observation import ErrorObserver, observation_space, scale_action
from controllers.td3.reward import RewardWeights, reward
from plants import ConfigError, Plant, list_plants, make_plant, register_plant, unregister_plant
from plants.ops import Ops

DT = 0.05


def _tank_rhs(x: list, u: list, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    # Torricelli outflow; the clip keeps the square root real when an Euler step overshoots below h = 0.
    return [(u[0] - p["c"] * ops.clip(x[0], 0.0, math.inf) ** 0.5) / p["area"]]


def _tank() -> Plant:
    return Plant(
        name="env_test_tank",
        rhs=_tank_rhs,
        output_map=lambda x, p, ops: [x[0]],
        state_names=("h",),
        input_names=("q_in",),
        output_names=("h",),
        u_low=(0.0,),
        u_high=(2.0,),
        x0=(0.5,),
        y_ref=(1.0,),
        params={"c": 1.0, "area": 1.5},
    )


def _rotor_cart() -> Plant:
    # Two outputs, one of them an angle: exercises vector norms, cos/sin features and wrapped errors.
    return Plant(
        name="env_test_rotor_cart",
        rhs=lambda x, u, p, ops: [x[1], u[0] - x[1], u[1] - x[2]],
        output_map=lambda x, p, ops: [x[0], x[2]],
        state_names=("theta", "omega", "v"),
        input_names=("torque", "force"),
        output_names=("theta", "v"),
        u_low=(-1.0, -2.0),
        u_high=(1.0, 2.0),
        x0=(0.0, 0.0, 0.0),
        y_ref=(1.0, 0.5),
        angle_outputs=(True, False),
        angle_states=(True, False, False),
    )


USER_PLANTS: dict[str, Callable[[], Plant]] = {"env_test_tank": _tank, "env_test_rotor_cart": _rotor_cart}
ALL_PLANTS = sorted(set(list_plants()) | set(USER_PLANTS))


@pytest.fixture(autouse=True)
def _user_plants():
    for name, factory in USER_PLANTS.items():
        register_plant(name, factory, overwrite=True)
    yield
    for name in USER_PLANTS:
        unregister_plant(name)


# Gymnasium flags every unbounded Box; ours is unbounded by design (m holds a finite-difference rate).
_EXPECTED_WARNINGS = ("minimum value is -infinity", "maximum value is infinity", "not having a spec")


def _assert_checker_passes(check: Callable[[Any], None], env: Any) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check(env)
    unexpected = [str(w.message) for w in caught if not any(s in str(w.message) for s in _EXPECTED_WARNINGS)]
    assert not unexpected


@pytest.mark.parametrize("random_init", [False, True])
@pytest.mark.parametrize("name", ALL_PLANTS)
def test_every_plant_passes_the_gymnasium_and_sb3_checkers(name, random_init):
    settings = EnvSettings(episode_steps=50, random_init=random_init)
    _assert_checker_passes(gymnasium_check_env, ResponseShapingEnv(name, settings=settings))
    _assert_checker_passes(sb3_check_env, ResponseShapingEnv(name, settings=settings))
    register_env()
    made = gymnasium.make(ENV_ID, plant=name, settings=settings)
    _assert_checker_passes(gymnasium_check_env, made.unwrapped)  # with a spec: render and close checks too


def test_make_by_id_builds_the_pendulum_environment_and_registration_is_idempotent():
    register_env()
    register_env()
    env = gymnasium.make(
        ENV_ID,
        plant="pendulum",
        reward=RewardWeights(K=2.0, lambda1=1.0),
        settings=EnvSettings(episode_steps=200, random_init=True),
    )
    obs, _ = env.reset(seed=3)
    assert obs.shape == (9,) and obs.dtype == np.float32
    assert obs[-1] == 2.0
    assert env.unwrapped.plant.name == "pendulum"
    truncated = [env.step(np.zeros(1, dtype=np.float32))[3] for _ in range(200)]
    assert truncated == [False] * 199 + [True]


def _observer_pair(name: str, K: float, x_a, x_b, r) -> tuple[np.ndarray, np.ndarray]:
    obs = ErrorObserver(make_plant(name), K)
    return obs.reset(np.array(x_a), np.array(r)), obs.observe(np.array(x_b), np.array(r))


def test_first_order_observation_is_eq_7():
    K = 4.0
    first, second = _observer_pair("first_order", K, [0.3], [0.2], [0.5])
    e0, e1 = 0.5 - 0.3, 0.5 - 0.2
    np.testing.assert_allclose(first, [0.3, 0.5, K * e0, 0.0, K], rtol=1e-6)  # e' = 0 at reset
    np.testing.assert_allclose(second, [0.2, 0.5, (e1 - e0) / DT + K * e1, 0.0, K], rtol=1e-6)


def test_second_order_observation_is_eq_8():
    K = 1.5
    first, second = _observer_pair("second_order", K, [0.4, -0.1], [0.35, -0.2], [0.2])
    # The steady state of 1/(s^2 + s + 1) with output 0.2 is [0.2, 0] (held by u = 0.2).
    np.testing.assert_allclose(first, [0.4, -0.1, 0.2, 0.0, K * -0.2, 0.0, K], rtol=1e-6, atol=1e-7)
    m = (-0.15 - -0.2) / DT + K * -0.15
    np.testing.assert_allclose(second, [0.35, -0.2, 0.2, 0.0, m, 0.0, K], rtol=1e-6, atol=1e-7)


def test_pendulum_observation_is_eq_12():
    K = 0.5
    first, second = _observer_pair("pendulum", K, [3.0, 0.5], [3.05, 1.0], [math.pi])
    e0, e1 = math.pi - 3.0, math.pi - 3.05
    target = [-1.0, 0.0, 0.0]  # cos pi, sin pi, theta_dot of the hanging equilibrium
    expected_first = [math.cos(3.0), math.sin(3.0), 0.5, *target, K * e0, 0.0, K]
    np.testing.assert_allclose(first, expected_first, rtol=1e-6, atol=1e-6)
    expected_second = [math.cos(3.05), math.sin(3.05), 1.0, *target, (e1 - e0) / DT + K * e1, 0.0, K]
    np.testing.assert_allclose(second, expected_second, rtol=1e-6, atol=1e-6)


def test_an_angle_error_crossing_pi_gives_the_short_way_rate_not_a_jump():
    obs = ErrorObserver(make_plant("pendulum"), 1.0)
    obs.reset(np.array([3.1, 0.0]), np.array([0.0]))
    obs.observe(np.array([-3.1, 0.0]), np.array([0.0]))  # turned 2 pi - 6.2 rad forward through pi
    np.testing.assert_allclose(obs.e, [3.1])
    np.testing.assert_allclose(obs.e_dot, [-(2 * math.pi - 6.2) / DT])


def test_mimo_observation_puts_cos_and_sin_of_angle_states_in_place():
    first, _ = _observer_pair("env_test_rotor_cart", 2.0, [0.3, 0.1, -0.2], [0.3, 0.1, -0.2], [1.0, 0.5])
    e = [1.0 - 0.3, 0.5 - -0.2]
    expected = [math.cos(0.3), math.sin(0.3), 0.1, -0.2, math.cos(1.0), math.sin(1.0), 0.0, 0.5]
    np.testing.assert_allclose(first, [*expected, 2 * e[0], 2 * e[1], 0.0, 0.0, 2.0], rtol=1e-6, atol=1e-7)
    assert observation_space(make_plant("env_test_rotor_cart")).shape == first.shape


def test_step_reward_is_eq_5_on_the_new_error_and_the_applied_input():
    w = RewardWeights(K=4.0, lambda1=0.5, lambda2=0.1, w1=1.0, w2=0.01)
    env = ResponseShapingEnv("first_order", reward=w)
    env.reset(seed=0)
    _, r, terminated, truncated, info = env.step(np.array([0.5], dtype=np.float32))
    x1 = 1.0 + DT * (-2.0 * 1.0 + 3.0 * 0.5)  # Euler on x' = -2x + 3u from x0 = 1, u = 0.5
    e1 = -x1
    e_dot = (e1 - -1.0) / DT
    m = e_dot + 4.0 * e1
    assert r == pytest.approx(-(abs(m) + 0.5 * e1**2 + 0.1 * e_dot**2 + 0.01 * 0.5**2), rel=1e-12)
    assert not terminated and not truncated
    np.testing.assert_allclose(
        [info["e"][0], info["e_dot"][0], info["m"][0], info["u"][0]], [e1, e_dot, m, 0.5]
    )
    _, r_sat, *_, info_sat = env.step(np.array([3.0], dtype=np.float32))  # saturated, not rejected
    assert info_sat["u"][0] == 1.0
    o = env.observer
    assert r_sat == pytest.approx(
        -(abs(o.m[0]) + 0.5 * o.e[0] ** 2 + 0.1 * o.e_dot[0] ** 2 + 0.01), rel=1e-12
    )


def test_reward_uses_l2_norms_for_vectors():
    w = RewardWeights(K=1.0, lambda1=2.0, lambda2=3.0, w1=5.0, w2=7.0)
    r = reward(w, np.array([3.0, 4.0]), np.array([1.0, -2.0]), np.array([0.6, -0.8]), np.array([1.0, 1.0]))
    assert r == pytest.approx(-(5.0 * 1.0 + 2.0 * 25.0 + 3.0 * 5.0 + 7.0 * 2.0))


def test_scale_action_maps_the_unit_box_affinely_onto_the_input_bounds():
    plant = make_plant("env_test_rotor_cart")
    np.testing.assert_allclose(
        scale_action(plant, np.array([[-1.0, -1.0], [0.0, 0.5], [1.0, 1.0]])),
        [[-1.0, -2.0], [0.0, 1.0], [1.0, 2.0]],
    )
    np.testing.assert_allclose(scale_action(make_plant("env_test_tank"), np.array([0.0])), [1.0])


class _Replay:
    """Commands the scaled actions of a fixed sequence, for the closed-loop harness."""

    name, status, design = "replay", "ok", {}

    def __init__(self, plant: Plant, actions: np.ndarray) -> None:
        self.plant, self.actions, self.k = plant, actions, 0

    def reset(self) -> None:
        self.k = 0

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        self.k += 1
        return scale_action(self.plant, self.actions[self.k - 1])


@pytest.mark.parametrize("name", ALL_PLANTS)
def test_env_trajectory_is_the_harness_trajectory_under_the_same_actions(name):
    plant = make_plant(name)
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, size=(60, plant.n_u)).astype(np.float32)
    env = ResponseShapingEnv(plant, reward=RewardWeights(K=2.0))
    obs, _ = env.reset(seed=0)
    observer = ErrorObserver(plant, 2.0)  # the controller's view at evaluation time
    r = np.asarray(plant.y_ref)
    np.testing.assert_array_equal(obs, observer.reset(np.asarray(plant.x0), r))
    states, inputs = [env.state], []
    for a in actions:
        obs, *_, info = env.step(a)
        states.append(env.state)
        inputs.append(info["u"])
        np.testing.assert_array_equal(obs, observer.observe(env.state, r))
    traj = simulate(plant, _Replay(plant, actions), len(actions))
    np.testing.assert_array_equal(np.array(states[:-1]), traj.x)
    np.testing.assert_array_equal(np.array(inputs), traj.u)
    np.testing.assert_array_equal(states[-1], plant.step(traj.x[-1], traj.u[-1]))


def test_episodes_are_truncated_after_episode_steps_and_never_terminate():
    env = ResponseShapingEnv("second_order", settings=EnvSettings(episode_steps=5))
    for _ in range(2):
        env.reset()
        flags = [env.step(np.array([0.1], dtype=np.float32))[2:4] for _ in range(5)]
        assert flags == [(False, False)] * 4 + [(False, True)]


def test_fixed_init_starts_every_episode_at_x0_and_options_override_it():
    env = ResponseShapingEnv("first_order")
    assert [env.reset(seed=s)[0][0] for s in range(3)] == [1.0] * 3
    obs, _ = env.reset(options={"x0": [0.2], "reference": [0.5]})
    np.testing.assert_allclose(obs, [0.2, 0.5, 0.3, 0.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(env.reset()[0][:2], [1.0, 0.0], atol=1e-12)  # options hold one episode


def test_random_init_draws_inside_the_box_and_is_reproducible_under_a_seed():
    env = ResponseShapingEnv("pendulum", settings=EnvSettings(random_init=True))
    draws = []
    for seed in range(200):
        env.reset(seed=seed)
        draws.append(env.state)
    x = np.array(draws)
    assert np.all(np.abs(x) <= [math.pi, 1.0]) and np.ptp(x, axis=0).min() > 1.0
    first = env.reset(seed=7)[0], env.state
    second = env.reset(seed=7)[0], env.state
    np.testing.assert_array_equal(first[0], second[0])
    np.testing.assert_array_equal(first[1], second[1])
    env.reset(seed=8)
    assert not np.array_equal(first[1], env.state)


def test_random_init_defaults_and_custom_boxes():
    plant = make_plant("second_order")
    low, high = initial_state_box(plant, EnvSettings(random_init=True, init_high=(0.5, 2.0)))
    np.testing.assert_array_equal(low, [-0.5, -2.0])
    np.testing.assert_array_equal(high, [0.5, 2.0])
    settings = EnvSettings(random_init=True, init_low=(0.1, -0.2), init_high=(0.3, 0.0))
    env = ResponseShapingEnv(plant, settings=settings)
    for seed in range(50):
        env.reset(seed=seed)
        assert np.all((env.state >= [0.1, -0.2]) & (env.state <= [0.3, 0.0]))
    low, high = initial_state_box(make_plant("env_test_rotor_cart"), EnvSettings(random_init=True))
    np.testing.assert_array_equal(high, [math.pi, 1.0, 1.0])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"K": 0.0}, "K must be a finite number > 0"),
        ({"K": math.nan}, "K must be a finite number > 0"),
        ({"lambda1": -0.1}, "lambda1 must be a finite number >= 0"),
        ({"w2": math.inf}, "w2 must be a finite number >= 0"),
        ({"w1": "one"}, "w1 must be a finite number >= 0, got 'one'"),
    ],
)
def test_invalid_reward_weights_are_rejected(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RewardWeights(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"episode_steps": 0}, r"episode_steps must be an integer in \[2, 100000\]"),
        ({"episode_steps": 2.5}, r"episode_steps must be an integer in \[2, 100000\]"),
        ({"episode_steps": True}, r"episode_steps must be an integer in \[2, 100000\]"),
        ({"random_init": "maybe"}, "random_init must be true or false"),
        ({"init_high": (1.0,)}, "only used with random_init=True"),
        ({"random_init": True, "init_low": (1.0,), "init_high": (0.0,)}, "init_low <= init_high"),
        ({"random_init": True, "init_high": (math.nan,)}, "init_high must be a finite number"),
    ],
)
def test_invalid_env_settings_are_rejected(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        EnvSettings(**kwargs)


def test_invalid_environment_arguments_are_rejected():
    settings = EnvSettings(random_init=True, init_high=(1.0,))
    with pytest.raises(ConfigError, match=r"one entry per state \('theta', 'theta_dot'\)"):
        ResponseShapingEnv("pendulum", settings=settings)
    with pytest.raises(ConfigError, match="reference must have 1 entry, got 2"):
        ResponseShapingEnv("pendulum", reference=[1.0, 2.0])
    with pytest.raises(ConfigError, match="unknown plant 'nope'; valid:"):
        ResponseShapingEnv("nope")
    env = ResponseShapingEnv("pendulum")
    with pytest.raises(ConfigError, match="unknown reset option"):
        env.reset(options={"x_init": [0.0, 0.0]})
    env.reset()
    with pytest.raises(ValueError, match="1 finite number"):
        env.step(np.array([np.nan], dtype=np.float32))
    with pytest.raises(RuntimeError, match="before reset"):
        ErrorObserver(make_plant("pendulum"), 1.0).observe(np.zeros(2), np.zeros(1))
