"""Plants by name: the built-in ones, those registered in code, and those of installed packages.

A package adds plants without editing this project in either of two ways:

- at run time, ``register_plant("my_plant", make_my_plant)`` (or an import string
  ``"my_pkg.plants:make"``), where the factory takes no arguments and returns a :class:`Plant`;
- at install time, an entry point in the group ``response_shaping_bench.plants`` whose name is the
  plant's name and whose value is the factory's import string, e.g. in ``pyproject.toml``::

      [project.entry-points."response_shaping_bench.plants"]
      my_plant = "my_pkg.plants:make"

Factories are imported only when their plant is made, so listing plants stays cheap.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from importlib.metadata import entry_points

from plants.base import ConfigError, Plant

ENTRY_POINT_GROUP = "response_shaping_bench.plants"

PlantFactory = Callable[[], Plant]

_REGISTRY: dict[str, str | PlantFactory] = {
    "first_order": "plants.first_order:make",
    "second_order": "plants.second_order:make",
    "pendulum": "plants.pendulum:make",
}
_entry_points_loaded = False


def _load_entry_points() -> None:
    global _entry_points_loaded
    if _entry_points_loaded:
        return
    _entry_points_loaded = True
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        _REGISTRY.setdefault(ep.name, ep.value)


def register_plant(name: str, factory: str | PlantFactory, *, overwrite: bool = False) -> None:
    """Make a plant available by ``name`` to :func:`make_plant`, the harness and ``bench``.

    Parameters
    ----------
    name : str
        Registry name (letters, digits and underscores).
    factory : callable or str
        A zero-argument callable returning a :class:`Plant`, or its import string ``"module:attr"``.
    overwrite : bool
        Replace an existing registration instead of raising.
    """
    if not name.isidentifier():
        raise ConfigError(f"plant name must be letters, digits and underscores, got {name!r}")
    _load_entry_points()
    if name in _REGISTRY and not overwrite:
        raise ConfigError(f"plant {name!r} is already registered (pass overwrite=True to replace it)")
    _REGISTRY[name] = factory


def unregister_plant(name: str) -> None:
    """Remove a registration (tests use it to clean up)."""
    _REGISTRY.pop(name, None)


def list_plants() -> list[str]:
    """Names of every registered plant, sorted."""
    _load_entry_points()
    return sorted(_REGISTRY)


def make_plant(name: str) -> Plant:
    """Build the plant registered as ``name`` with its default parameters and test condition.

    Raises
    ------
    ConfigError
        If no plant has that name; the message lists the valid names.
    """
    _load_entry_points()
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown plant {name!r}; valid: {', '.join(list_plants())}") from None
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    plant = factory()
    if not isinstance(plant, Plant):
        raise ConfigError(f"factory of plant {name!r} returned {type(plant).__name__}, not a Plant")
    # Results are labelled by the name the plant was asked for, also when one factory serves several.
    return plant if plant.name == name else plant.replace(name=name)
