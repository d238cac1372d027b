"""A recipe (:class:`controllers.td3.recipe.Recipe`), the ``bench train`` a message suggests, is read
by ``bench``'s own parser as the same training: the suggestion for a stored agent resolves to that
agent's very key, and the one for a missing agent at another K to a training at that K."""

from __future__ import annotations

import shlex

import pytest

from bench.cli import parser
from bench.workflows.training import resolve_training
from controllers.settings import TD3Settings
from controllers.td3.controller import recipe
from controllers.td3.recipe import Recipe
from controllers.td3.store import ModelStore
from controllers.td3.store_keys import model_key
from plants import make_plant


def _resolved(command: str):
    """``bench train``'s arguments parsed by the real parser and resolved as the command resolves them."""
    words = shlex.split(command)
    assert words[:2] == ["bench", "train"]
    args = parser().parse_args(words[1:])
    return resolve_training(
        args.plant,
        args.preset,
        seed=int(args.seed),
        steps=args.steps,
        overrides=args.overrides,
        trainer=args.trainer,
        label=args.label,
        scenario=args.scenario,
    )


def test_the_recipe_of_every_shipped_preset_agent_makes_its_key():
    store = ModelStore()
    keys = [key for plant in ("first_order", "second_order", "pendulum") for key in store.keys(plant)]
    made = [key for key in keys if key.recipe() is not None]
    assert len(made) >= 20  # the paper's agents, those trained under a scenario, several trainers
    assert {key.trainer for key in made} == {"sb3", "population"} and any("+" in k.name for k in made)
    for key in made:
        assert _resolved(key.remake()).key == key, key.remake()


def test_a_users_design_is_remade_with_its_label_and_where_its_settings_are():
    key = model_key("first_order", "k4-df544fda", 2, "population")
    assert key.recipe() is None
    assert key.remake() == (
        "bench train --plant first_order --label k4-df544fda --seed 2 --trainer population with the --set "
        "options of its configuration (metadata.json, 'agent')"
    )


@pytest.mark.parametrize(("trainer", "steps"), [("auto", None), ("sb3", 3000)])
def test_the_recipe_for_a_missing_agent_trains_at_the_runs_k_on_the_runs_plant(trainer, steps):
    plant = make_plant("second_order").with_params(zeta=0.3)
    settings = TD3Settings(seed=4, trainer=trainer, steps=steps)
    made = recipe(plant, 7.5, settings)
    assert made == Recipe(
        "second_order",
        4,
        "population" if trainer == "auto" else "sb3",
        steps=steps,
        settings=("K=7.5", "plant.zeta=0.3"),
    )
    request = _resolved(made.command())
    assert request.config.K == 7.5 and request.config.seed == 4
    assert request.key.trainer == made.trainer and request.key.total_steps() == (steps or 150_000)
    assert request.config.plant["params"]["zeta"] == 0.3


def test_a_recipe_is_quoted_for_the_shell():
    command = Recipe("first_order", 0, label="my design").command()
    assert shlex.split(command)[-3:] == ["my design", "--seed", "0"]
