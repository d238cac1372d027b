"""Keys of the model store: where an agent lives (:class:`ModelKey`, its label
``<name>/<trainer>-seed<seed>[-steps<N>]``), made from a configuration (:func:`key_of`,
:func:`model_key`) or read from a label (:func:`parse_label`); and the store's error,
:class:`ModelStoreError`. A key found by a hash prefix is :func:`controllers.td3.store.find`'s.

The layout and the rules of the store are :mod:`controllers.td3.store`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from controllers.settings import TD3_TRAINERS
from controllers.td3.agent import AgentConfig, default_length
from controllers.td3.recipe import Recipe
from plants import ConfigError
from scenarios.library import library_names


class ModelStoreError(ConfigError):
    """A stored model is missing, corrupted or does not match what was asked for."""


@dataclass(frozen=True)
class ModelKey:
    """Where an agent lives: its plant and label ``<name>/<trainer>-seed<seed>[-steps<N>]``."""

    plant: str
    name: str
    """The design's name: a preset (``table1-1``), a ``--label``, or ``k<K>-<hash>``."""
    seed: int = 0
    trainer: str = "sb3"
    """Which trainer made it (``sb3``, the reference, or ``population``)."""
    steps: int | None = None
    """Training steps where they differ from the design's default length; ``None``: the default
    (make keys with :func:`model_key`, which maps the default length to ``None``)."""

    @property
    def folder(self) -> str:
        """The entry's folder name: ``<trainer>-seed<seed>[-steps<N>]``."""
        name = f"{self.trainer}-seed{self.seed}"
        return name if self.steps is None else f"{name}-steps{self.steps}"

    @property
    def label(self) -> str:
        """``<name>/<folder>``, e.g. ``table1-1/population-seed0``."""
        return f"{self.name}/{self.folder}"

    def total_steps(self) -> int:
        """The training steps of this agent."""
        return self.steps if self.steps is not None else default_length(self.name)

    def recipe(self) -> Recipe | None:
        """How this model is made, for a preset's design (``<preset>[+<scenario>]``); ``None`` for a
        user's design, whose ``--set`` options only its configuration holds (:meth:`remake`)."""
        from controllers.td3.presets import presets

        preset, _, scenario = self.name.partition("+")  # a design trained under a scenario: <name>+<scenario>
        if preset not in presets() or (scenario and scenario not in library_names()):  # a user's file
            return None
        return Recipe(self.plant, self.seed, self.trainer, preset, scenario or None, self.steps)

    def remake(self) -> str:
        """How to make this model again, for a message: its :meth:`recipe`'s command, or for a user's
        design the command with its label and where the rest of its options are."""
        recipe = self.recipe()
        if recipe is not None:
            return recipe.command()
        recipe = Recipe(self.plant, self.seed, self.trainer, label=self.name)
        return f"{recipe.command()} with the --set options of its configuration (metadata.json, 'agent')"

    def identity(self) -> dict[str, Any]:
        """The fields metadata must carry for this key (``preset``: the name where it is a preset's)."""
        from controllers.td3.presets import presets

        return {
            "plant": self.plant,
            "label": self.label,
            "preset": self.name if self.name in presets() else None,
            "seed": self.seed,
            "trainer": self.trainer,
            "steps": self.total_steps(),
        }


def model_key(
    plant: str, name: str, seed: int = 0, trainer: str = "sb3", steps: int | None = None
) -> ModelKey:
    """The key of an agent trained for ``steps`` (``None`` or the design's default: the default one).

    Raises
    ------
    ConfigError
        For a preset's name with a preset of another plant.
    """
    from controllers.td3.presets import get_preset, presets

    if name in presets():
        get_preset(name, plant)
    full = default_length(name)
    return ModelKey(plant, name, seed, trainer, None if steps in (None, full) else steps)


def key_of(config: AgentConfig, name: str) -> ModelKey:
    """The key of the agent of ``config`` under design name ``name``."""
    return model_key(config.plant_name, name, config.seed, config.trainer, config.total_steps)


def parse_label(plant: str, label: str) -> ModelKey:
    """``table1-1/population-seed0`` (or ``name/sb3-seed3-steps2000``) as a key of ``plant``.

    Raises
    ------
    ModelStoreError
        If ``label`` is not ``<name>/<trainer>-seed<S>[-steps<N>]``.
    """
    name, _, folder = label.partition("/")
    parts = folder.split("-")
    try:
        trainer, seed_part, *rest = parts
        if trainer not in TD3_TRAINERS or not seed_part.startswith("seed") or len(rest) > 1:
            raise ValueError
        seed = int(seed_part.removeprefix("seed"))
        steps = int(rest[0].removeprefix("steps")) if rest and rest[0].startswith("steps") else None
        if rest and steps is None:
            raise ValueError
    except ValueError:
        raise ModelStoreError(
            f"td3.agent={label!r} is not a label <name>/<trainer>-seed<S>[-steps<N>] (trainer "
            f"{' or '.join(TD3_TRAINERS)}, e.g. table1-1/population-seed0) nor a hash"
        ) from None
    return ModelKey(plant, name, seed, trainer, steps)
