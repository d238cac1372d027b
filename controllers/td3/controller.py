"""The trained TD3 agent as a controller of the benchmark: a learned policy, fed one model-derived target.

The policy is loaded from the model store and evaluated with deterministic actions. Each step it
builds the paper's observation from the measured state and the reference with the same
:class:`~controllers.td3.env.ErrorObserver` the training environment used, and scales its action
from ``[-1, 1]`` to the input bounds. The policy was learned from interaction with the simulated
plant and never reads its dynamics; the observer does, once per reference: the target state
``x_tg`` in the observation is the steady state whose output is ``r``, found with
:func:`plants.equilibrium` (Newton's method on the plant's equations ``f(x, u) = 0``, ``g(x) = r``),
as the model-based controllers' feedforward finds it. Beyond that the plant supplies its output map
and error (to form ``e`` from ``x``), its sizes, input bounds and sample time.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from controllers.base import STATUS_OK, Specification
from controllers.settings import TD3Settings
from controllers.td3.env import ErrorObserver, observation_space, scale_action
from controllers.td3.presets import Preset, default_preset, get_preset
from controllers.td3.store import ModelStore, ModelStoreError, model_key
from plants import ConfigError, Plant


class TD3Controller:
    """Deterministic evaluation of a stored policy."""

    name = "td3"

    def __init__(
        self,
        plant: Plant,
        model: Any,
        preset: Preset,
        metadata: dict[str, Any],
        curve: list[dict[str, float]],
    ) -> None:
        self.status = STATUS_OK
        self._curve = curve
        self.model = model
        self.design = {
            "preset": preset.name,
            "K": preset.K,
            "reward": {
                "lambda1": preset.lambda1,
                "lambda2": preset.lambda2,
                "w1": preset.w1,
                "w2": preset.w2,
            },
            "trainer": metadata["trainer"],
            "seed": metadata["seed"],
            "config_hash": metadata.get("config_hash"),
            "model_sha256": metadata["model_sha256"],
            "training_steps": metadata.get("steps"),
        }
        self._plant = plant
        self._observer = ErrorObserver(plant, preset.K)
        self._fresh = True

    def training_curve(self) -> list[dict[str, float]]:
        """Return per training episode, as stored beside the model."""
        return list(self._curve)

    def reset(self) -> None:
        """Start a new episode: the next step initialises the error's finite difference."""
        self._fresh = True

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input (n_u,) from the policy's deterministic action."""
        if self._fresh:
            obs, self._fresh = self._observer.reset(x, r), False
        else:
            obs = self._observer.observe(x, r)
        action, _ = self.model.predict(obs, deterministic=True)
        return scale_action(self._plant, np.asarray(action, dtype=float))


def resolve_preset(plant: Plant, name: str | None) -> Preset:
    """The named preset of ``plant``, or the plant's default one."""
    if name is not None:
        return get_preset(name, plant.name)
    preset = default_preset(plant.name)
    if preset is None:
        raise ConfigError(f"plant {plant.name!r} has no default TD3 preset; name one with --preset")
    return preset


def make(plant: Plant, settings: TD3Settings, spec: Specification) -> TD3Controller:
    """Load the stored policy for ``plant`` and the preset of ``settings`` (or the plant's default).

    The policy acts on the K it was trained with (the preset's); ``spec`` is not used. ``td3.steps``
    selects an agent trained for that many steps instead of the preset's full length.

    Raises
    ------
    ModelStoreError
        If no policy is stored (the message gives the ``bench train`` command that makes one), or the
        stored one is corrupted, truncated, altered, or was trained for another plant (parameters,
        sample time, input bounds, update rule), other reward settings, or another observation or
        action size (:func:`controllers.td3.store.check_run`).
    """
    preset = resolve_preset(plant, settings.preset)
    store = ModelStore(Path(settings.store)) if settings.store else ModelStore()
    trainer = settings.trainer
    key = model_key(plant.name, preset.name, settings.seed, "sb3", settings.steps)
    if trainer == "auto":
        trainer = store.preferred_trainer(plant.name, preset.name, settings.seed, key.steps)
    key = dataclasses.replace(key, trainer=trainer)
    model, meta = store.load(key, plant=plant, preset=preset)
    expected = observation_space(plant).shape, (plant.n_u,)
    found = model.observation_space.shape, model.action_space.shape
    if found != expected:
        raise ModelStoreError(
            f"model in {store.directory(key)} takes observations and actions of shapes {found}, "
            f"but {plant.name!r} gives {expected}: it was trained for another plant"
        )
    curve = store.curve(key).to_dict("records")
    return TD3Controller(plant, model, preset, meta, curve)
