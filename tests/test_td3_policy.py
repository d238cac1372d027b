"""The TD3 controller's direct actor evaluation gives exactly SB3's ``model.predict``.

The second method here is SB3 itself: every action of :class:`controllers.td3.controller.ActorNetwork`
is compared bit for bit (``np.array_equal``, dtype included) with ``model.predict(obs,
deterministic=True)`` on the shipped default agents of the three plants, over the observations of a
real closed-loop episode and over random ones, and a whole ``bench.core.runner.run`` is compared with the
same run stepped through ``predict``.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

import controllers.td3.controller as td3_controller
from bench.core.config import resolve
from bench.core.harness import simulate
from bench.core.runner import run
from controllers import DecayTarget, make_controller
from controllers.td3.controller import ActorNetwork, TD3Controller
from controllers.td3.presets import get_preset
from controllers.td3.store_keys import ModelStoreError
from plants import make_plant

DEFAULT_AGENTS = {"first_order": "table1-1", "second_order": "table2-2", "pendulum": "table3-3"}
"""Plant: the preset of its default TD3 agent (``models/defaults.json`` picks the trainer)."""


class PredictTD3(TD3Controller):
    """The controller as it stepped before the direct evaluation: through SB3's ``predict``.

    Records every observation it was given and counts its steps (over all instances), so a test can
    see that this path ran.
    """

    steps_taken = 0

    def reset(self) -> None:
        super().reset()
        self.observations: list[np.ndarray] = []

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        if self._fresh:
            obs, self._fresh = self._observer.reset(x, r), False
        else:
            obs = self._observer.observe(x, r)
        self.observations.append(obs)
        type(self).steps_taken += 1
        action, _ = self.model.predict(obs, deterministic=True)
        return td3_controller.scale_action(self._plant, np.asarray(action, dtype=float))


@functools.cache
def _controller(plant_name: str) -> TD3Controller:
    # The default agent is the one of the plant's default K (a run's default): its default preset's.
    spec = DecayTarget(K=get_preset(DEFAULT_AGENTS[plant_name]).K)
    controller = make_controller("td3", make_plant(plant_name), spec=spec)
    assert isinstance(controller, TD3Controller)
    return controller


def _predict(controller: TD3Controller, obs: np.ndarray) -> np.ndarray:
    return np.asarray(controller.model.predict(obs, deterministic=True)[0])


def _episode_observations(plant_name: str) -> np.ndarray:
    """The observations (steps, n_obs) of a closed-loop episode from the plant's x0 and one from a
    perturbed start, stepped through ``predict``."""
    base = _controller(plant_name)
    plant = make_plant(plant_name)
    rows = []
    for x0 in (np.asarray(plant.x0, dtype=float), np.asarray(plant.x0, dtype=float) + 0.3):
        ctrl = PredictTD3(plant, base.model, base.design["label"], base.metadata, [])
        simulate(plant, ctrl, 150, x0=x0)
        rows += ctrl.observations
    return np.stack(rows)


def _random_observations(n_obs: int, seed: int) -> np.ndarray:
    """300 observations (300, n_obs) from 1e-3 to 1e3 in size, zeros and exact integers included."""
    rng = np.random.default_rng(seed)
    scales = rng.choice([1e-3, 0.1, 1.0, 10.0, 1e3], size=(300, 1))
    obs = rng.standard_normal((300, n_obs)) * scales
    obs[:5] = 0.0
    obs[5:10] = np.round(obs[5:10])
    return obs.astype(np.float32)


@pytest.mark.parametrize("plant_name", sorted(DEFAULT_AGENTS))
def test_the_direct_actor_gives_predicts_actions_bit_for_bit(plant_name):
    controller = _controller(plant_name)
    assert controller.design["preset"] == DEFAULT_AGENTS[plant_name]
    n_obs = controller.policy.observation_size
    episode = _episode_observations(plant_name)
    assert len(episode) == 300 and np.ptp(episode, axis=0).max() > 0.1  # a real, moving episode
    for obs in np.concatenate([episode, _random_observations(n_obs, seed=len(plant_name))]):
        direct, predicted = controller.policy.action(obs), _predict(controller, obs)
        assert direct.dtype == predicted.dtype and direct.shape == predicted.shape
        assert np.array_equal(direct, predicted), (obs, direct, predicted)


def test_a_float64_observation_is_cast_as_predict_casts_it():
    # The harness's observer gives float32; a caller may not. SB3 converts with .float().
    controller = _controller("pendulum")
    obs = np.random.default_rng(3).standard_normal((200, controller.policy.observation_size)) * 5
    for row in obs:
        assert np.array_equal(controller.policy.action(row), _predict(controller, row))


@pytest.mark.parametrize("plant_name", sorted(DEFAULT_AGENTS))
def test_a_run_gives_the_same_trajectory_as_the_predict_path(plant_name, monkeypatch):
    config = resolve(plant_name, "td3")
    direct = run(config)
    # make() builds whatever TD3Controller names at call time: there, the predict-stepped subclass.
    monkeypatch.setattr(td3_controller, "TD3Controller", PredictTD3)
    monkeypatch.setattr(PredictTD3, "steps_taken", 0)
    predicted = run(config)
    assert PredictTD3.steps_taken == config.steps  # the second run stepped through predict
    (a,), (b,) = direct.trajectories, predicted.trajectories
    assert len(a.t) == config.steps and len(b.t) == config.steps  # neither stopped early
    for field in ("x", "y", "e", "u_cmd", "u"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert a.status == b.status
    metrics = [c for c in direct.metrics.columns if not c.startswith("step_ms")]  # wall clock
    assert direct.metrics[metrics].equals(predicted.metrics[metrics])


def test_a_batch_agrees_with_single_actions_to_float32_rounding():
    controller = _controller("second_order")
    obs = _random_observations(controller.policy.observation_size, seed=7)
    single = np.stack([controller.policy.action(row) for row in obs])
    batch = controller.policy.actions(obs)
    assert batch.shape == single.shape and batch.dtype == np.float32
    # Another MKL kernel for more than one row: equal to the last bits of float32, not bit for bit.
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-4)
    assert np.array_equal(controller.policy.actions(obs[:1]), single[:1])


def test_an_actor_with_an_unsupported_layer_is_refused_with_the_supported_ones():
    model = _controller("first_order").model
    saved = model.policy.actor.mu[1]
    try:
        model.policy.actor.mu[1] = torch.nn.LeakyReLU()
        with pytest.raises(ModelStoreError, match=r"LeakyReLU layer.*Linear, ReLU and Tanh"):
            ActorNetwork(model)
    finally:
        model.policy.actor.mu[1] = saved
    assert ActorNetwork(model).observation_size == model.observation_space.shape[0]
