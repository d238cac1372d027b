"""Controllers by name, each with its settings class and a lazily imported factory.

A factory has the signature ``make(plant, settings, spec) -> Controller``. It is imported only when
its controller is built, so ``bench list`` does not load CasADi or torch.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from controllers.base import Controller, Specification
from controllers.settings import LQRSettings, MPCSettings, PlaceSettings, TD3Settings
from plants import ConfigError, Plant

Factory = Callable[[Plant, Any, Specification], Controller]


@dataclass(frozen=True)
class ControllerEntry:
    """One registered controller family."""

    name: str
    """Registry name used on the command line."""
    factory: str
    """Import string ``"module:function"`` of the factory."""
    settings: type
    """Frozen dataclass of its settings."""
    model_based: bool
    """Whether it reads the plant's model (TD3 does not)."""
    description: str
    """One line for ``bench list``."""

    def load(self) -> Factory:
        """Import and return the factory."""
        module, _, attr = self.factory.partition(":")
        factory: Factory = getattr(importlib.import_module(module), attr)
        return factory


CONTROLLERS: dict[str, ControllerEntry] = {
    e.name: e
    for e in (
        ControllerEntry(
            "place",
            "controllers.place:make",
            PlaceSettings,
            True,
            "pole placement (python-control place), poles from K",
        ),
        ControllerEntry(
            "lqr",
            "controllers.lqr:make",
            LQRSettings,
            True,
            "LQR (python-control dlqr/lqr) with reference feed-forward",
        ),
        ControllerEntry(
            "mpc",
            "controllers.mpc:make",
            MPCSettings,
            True,
            "MPC (CasADi), input bounds as constraints, Riccati terminal cost",
        ),
        ControllerEntry(
            "td3",
            "controllers.td3.controller:make",
            TD3Settings,
            False,
            "the paper's TD3 response-shaping agent, from the model store",
        ),
    )
}


def list_controllers() -> list[str]:
    """Names of every registered controller, in registration order."""
    return list(CONTROLLERS)


def get_controller(name: str) -> ControllerEntry:
    """The entry registered as ``name``; an unknown name raises with the valid ones."""
    try:
        return CONTROLLERS[name]
    except KeyError:
        raise ConfigError(f"unknown controller {name!r}; valid: {', '.join(CONTROLLERS)}") from None


def make_controller(
    name: str, plant: Plant, settings: Any = None, spec: Specification | None = None
) -> Controller:
    """Build controller ``name`` for ``plant`` with ``settings`` (defaults if ``None``)."""
    entry = get_controller(name)
    settings = entry.settings() if settings is None else settings
    if not isinstance(settings, entry.settings):
        raise ConfigError(f"{name} needs {entry.settings.__name__}, got {type(settings).__name__}")
    return entry.load()(plant, settings, spec or Specification())
