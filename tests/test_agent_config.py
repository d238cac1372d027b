"""An agent is its configuration: the hash changes with every field and nothing else, and the
documented defaults where the paper gives none."""

from __future__ import annotations

import dataclasses
import json

import pytest

from controllers.td3.agent import (
    AgentConfig,
    default_config,
    default_episode_steps,
    from_dict,
)
from controllers.td3.env import EnvSettings
from controllers.td3.identity import flat
from controllers.td3.reward import RewardWeights
from plants import make_plant
from scenarios.library import load_scenario


def _base() -> AgentConfig:
    return default_config(make_plant("first_order"), 2.0, seed=0)


def _replace(**changes: object):
    return lambda c: dataclasses.replace(c, **changes)


def _plant(name: str, value: object):
    return lambda c: dataclasses.replace(c, plant={**c.plant, name: value})


CHANGES = {
    "plant.name": _plant("name", "second_first_order"),
    "plant.params.a": _plant("params", {"a": 2.5, "b": 3.0}),
    "plant.params.b": _plant("params", {"a": 2.0, "b": 3.5}),
    "plant.dt": _plant("dt", 0.01),
    "plant.u_low": _plant("u_low", [-2.0]),
    "plant.u_high": _plant("u_high", [2.0]),
    "plant.update": _plant("update", "rk4"),
    **{
        f"reward.{name}": (lambda n: lambda c: _replace(reward=dataclasses.replace(c.reward, **{n: 0.7}))(c))(
            name
        )
        for name in ("K", "lambda1", "lambda2", "w1", "w2")
    },
    "episode.steps": lambda c: _replace(episode=EnvSettings(333))(c),
    "episode.random_init": lambda c: _replace(episode=EnvSettings(c.episode.episode_steps, True))(c),
    "episode.init_low": lambda c: _replace(episode=EnvSettings(200, True, (-0.5,), None))(c),
    "episode.init_high": lambda c: _replace(episode=EnvSettings(200, True, None, (0.5,)))(c),
    "episode.x0": _replace(x0=(0.5,)),
    "episode.y_ref": _replace(y_ref=(0.25,)),
    "scenario": lambda c: _replace(scenario=load_scenario("mismatch").to_dict())(c),
    **{
        f"hyper.{name}": (lambda n, v: lambda c: _replace(hyper=dataclasses.replace(c.hyper, **{n: v}))(c))(
            name, value
        )
        for name, value in {
            "actor_lr": 3e-4,
            "critic_lr": 3e-4,
            "hidden": (8, 8),
            "batch_size": 64,
            "buffer_size": 50_000,
            "gamma": 0.95,
            "tau": 0.005,
            "exploration_noise": 0.2,
            "policy_delay": 3,
            "target_noise": 0.1,
            "target_noise_clip": 0.3,
            "learning_starts": 500,
            "gradient_steps": 2,
        }.items()
    },
    "total_steps": _replace(total_steps=160_000),
    "seed": _replace(seed=1),
    "trainer": _replace(trainer="sb3"),
    "threads": _replace(threads=2),
}
"""One change per leaf of :meth:`AgentConfig.to_dict` (the random box's two corners are leaves)."""


def test_every_field_of_the_configuration_is_changed_by_one_case():
    leaves = set(flat(_base().to_dict()))
    assert leaves - {"scenario"} == set(CHANGES) - {"scenario"}  # scenario is one leaf (null) for now


@pytest.mark.parametrize("field", sorted(CHANGES))
def test_the_hash_changes_with_every_field(field):
    base = _base()
    changed = CHANGES[field](base)
    assert flat(changed.to_dict()) != flat(base.to_dict())
    assert changed.hash() != base.hash()


def test_the_hash_depends_on_nothing_else():
    base = _base()
    # The same configuration made again, read back, or from a plant whose description differs only in
    # what is not its identity (names, the test description) has the same hash.
    described = make_plant("first_order").replace(description="another text", state_names=("z",))
    assert default_config(described, 2.0).hash() == base.hash()
    assert from_dict(json.loads(json.dumps(base.to_dict()))).hash() == base.hash()
    assert dataclasses.replace(base).hash() == base.hash()
    assert default_config(make_plant("first_order"), 2, reward={"w2": 0.001}).hash() == base.hash()


def test_the_documented_defaults():
    plant = make_plant("first_order")
    config = default_config(plant, 2.0)
    assert config.reward == RewardWeights(K=2.0, lambda1=0.0, lambda2=0.0, w1=1.0, w2=0.001)
    assert config.episode == EnvSettings(200) and config.x0 == plant.x0 and config.total_steps == 150_000
    assert default_episode_steps(0.1, 0.05) == 2000 and default_episode_steps(4, 0.05) == 200
    pendulum = default_config(make_plant("pendulum"), 2.0)
    assert pendulum.episode.random_init and pendulum.episode.init_high == (3.141592653589793, 1.0)


def test_the_training_scenario_is_hashed_by_its_content_not_its_name_or_file():
    mismatch = load_scenario("mismatch")
    base = dataclasses.replace(_base(), scenario=mismatch.to_dict())
    assert base.scenario is not None and "source" not in base.scenario  # a file's place is not content
    moved = dataclasses.replace(mismatch, source="elsewhere/mismatch.toml")
    assert dataclasses.replace(_base(), scenario=moved.to_dict()).hash() == base.hash()
    wider = {**mismatch.to_dict(), "truth": {"*": {"distribution": "uniform", "spread": 0.31}}}
    assert dataclasses.replace(_base(), scenario=wider).hash() != base.hash()
    # A scenario that changes nothing is the nominal plant: the nominal configuration, its hash.
    assert dataclasses.replace(_base(), scenario=load_scenario("nominal").to_dict()).scenario is None
    assert from_dict(json.loads(json.dumps(base.to_dict()))).hash() == base.hash()
