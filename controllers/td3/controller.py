"""The trained TD3 agent as a controller of the benchmark: a learned policy, fed one model-derived target.

The policy is loaded from the model store and evaluated with deterministic actions. Each step it
builds the paper's observation from the measured state and the reference with the same
:class:`~controllers.td3.observation.ErrorObserver` the training environment used, and scales its action
from ``[-1, 1]`` to the input bounds. The policy was learned from interaction with the simulated
plant and never reads its dynamics; the observer does, once per reference: the target state
``x_tg`` in the observation is the steady state whose output is ``r``, found with
:func:`plants.equilibrium` (Newton's method on the plant's equations ``f(x, u) = 0``, ``g(x) = r``),
as the model-based controllers' feedforward finds it. Beyond that the plant supplies its output map
and error (to form ``e`` from ``x``), its sizes, input bounds and sample time.

The actor network is evaluated by :class:`ActorNetwork`, not by SB3's ``model.predict``: the same
arithmetic, bit for bit, without predict's per-call checks, conversions and module dispatch. A
step's median on first_order, one thread, is 0.062 ms against 0.196 ms through ``predict``; the
network takes 0.023 ms of it and the observer most of the rest (``benchmarks/test_bench_policy.py``).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn import functional

from controllers.base import STATUS_OK, DecayTarget
from controllers.settings import TD3Settings
from controllers.td3.agent import close, default_length, plant_identity, scenario_label
from controllers.td3.identity import differences, listed, plant_override_words
from controllers.td3.integral import observation_of, observer_class
from controllers.td3.observation import ErrorObserver, observation_space, scale_action
from controllers.td3.presets import Preset, default_preset, get_preset
from controllers.td3.recipe import Recipe
from controllers.td3.store import ModelStore, find
from controllers.td3.store_keys import ModelKey, ModelStoreError, model_key, parse_label
from controllers.td3.store_records import check_reward
from plants import Plant, make_plant

Layer = Callable[[torch.Tensor], torch.Tensor]


class ActorNetwork:
    """The deterministic actor of an SB3 TD3 model, giving exactly ``model.predict``'s actions.

    ``model.predict(obs, deterministic=True)`` on a flat Box observation does, per call: eval mode,
    ``np.array`` and a reshape to (1, n_obs), ``torch.as_tensor``, ``.float()`` (SB3's
    ``preprocess_obs``), the ``FlattenExtractor`` (a view), the actor's ``mu`` network (linear layers,
    activations, ``tanh``), ``.numpy()``, ``policy.unscale_action`` (the action space is a Box and the
    TD3 actor squashes, so SB3 unscales and does not clip) and a squeeze. This class does the same
    operations in the same dtypes: the observation cast to float32, each ``nn.Linear`` applied with
    :func:`torch.nn.functional.linear` (what ``nn.Linear.forward`` calls: the same kernel and bits)
    on its weight and bias read once, the activations as ``torch`` functions, under
    :func:`torch.inference_mode`, then SB3's own ``unscale_action``. Eval mode is not needed: only
    layers without a training mode (linear, ReLU, tanh) are accepted. Torch's thread count is left as
    the caller set it.

    A numpy evaluation of the same network is about twice as fast but not bit-identical (numpy's
    ``matmul`` sums in another order: up to 2e-5 apart on the shipped agents), so torch is kept.

    Parameters
    ----------
    model : stable_baselines3.TD3
        A loaded TD3 model (:meth:`controllers.td3.store.ModelStore.load`).

    Raises
    ------
    ModelStoreError
        If the actor is not a flat-Box MLP of linear, ReLU and tanh layers that squashes its output,
        with a Box action space.
    """

    def __init__(self, model: Any) -> None:
        from gymnasium import spaces
        from stable_baselines3.common.torch_layers import FlattenExtractor

        policy, actor = model.policy, model.policy.actor
        obs_space, act_space = policy.observation_space, policy.action_space
        supported = (
            isinstance(obs_space, spaces.Box)
            and len(obs_space.shape) == 1
            and isinstance(act_space, spaces.Box)
            and isinstance(actor.features_extractor, FlattenExtractor)
            and policy.squash_output
        )
        if not supported:
            raise ModelStoreError(
                f"the policy's actor ({type(actor.features_extractor).__name__} on {obs_space}, "
                f"actions {act_space}, squash_output={policy.squash_output}) cannot be evaluated "
                "directly: supported is a FlattenExtractor on a 1-D Box, a Box action space and a "
                "squashed (tanh) output, as the TD3 trainers of this project make"
            )
        self.observation_size = int(obs_space.shape[0])
        """Length of one observation."""
        self._layers = [_functional(module) for module in actor.mu]
        self._unscale = policy.unscale_action

    def action(self, obs: np.ndarray) -> np.ndarray:
        """``model.predict(obs, deterministic=True)[0]``: float32 action (n_u,) for ``obs`` (n_obs,)."""
        return self.actions(np.reshape(obs, (1, self.observation_size)))[0]

    def actions(self, obs: np.ndarray) -> np.ndarray:
        """Float32 actions (B, n_u) for observations ``obs`` (B, n_obs), in one network call.

        A row of a batch of B > 1 can differ from :meth:`action` of that row in the last bits of
        float32 (MKL takes another matrix kernel for more than one row; up to 4e-5 on the shipped
        agents): a loop that batches episodes is not bit-identical with one that steps them apart.
        """
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        with torch.inference_mode():
            for layer in self._layers:
                x = layer(x)
            a = x.numpy()
        return np.asarray(self._unscale(a))


def _functional(module: torch.nn.Module) -> Layer:
    """``module`` as a function with the same arithmetic and no module dispatch."""
    if isinstance(module, torch.nn.Linear):
        weight, bias = module.weight.detach(), module.bias.detach() if module.bias is not None else None
        return lambda x: functional.linear(x, weight, bias)
    if isinstance(module, torch.nn.ReLU):
        return torch.relu
    if isinstance(module, torch.nn.Tanh):
        return torch.tanh
    raise ModelStoreError(
        f"the policy's actor holds a {type(module).__name__} layer; direct evaluation supports "
        "Linear, ReLU and Tanh"
    )


class TD3Controller:
    """Deterministic evaluation of a stored policy."""

    name = "td3"

    def __init__(
        self,
        plant: Plant,
        model: Any,
        label: str,
        metadata: dict[str, Any],
        curve: list[dict[str, float]],
    ) -> None:
        self.status = STATUS_OK
        self._curve = curve
        self.model = model
        self.metadata = metadata
        """The stored agent's verified metadata (configuration, hash, label, provenance)."""
        agent = metadata["agent"]
        reward = dict(agent["reward"])
        K = float(reward.pop("K"))
        self.design: Mapping[str, Any] = {  # the Controller protocol's type (an invariant attribute)
            "label": label,
            "agent_hash": metadata["agent_hash"],
            "preset": metadata.get("preset"),
            "K": K,
            "reward": reward,
            "trainer": metadata["trainer"],
            "seed": metadata["seed"],
            "config_hash": metadata.get("config_hash", metadata["agent_hash"]),
            "model_sha256": metadata["model_sha256"],
            "training_steps": metadata.get("steps"),
            "training_scenario": scenario_label(agent.get("scenario"), plant.name),
            # recorded only where it is not the paper's, as the hash holds it
            **({} if observation_of(agent) == "paper" else {"observation": observation_of(agent)}),
        }
        self._plant = plant
        self._observer = ErrorObserver(plant, K, observer_class(observation_of(agent)))
        self.policy = ActorNetwork(model)
        """The actor, evaluated as ``model.predict(obs, deterministic=True)`` is, bit for bit."""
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
        action = np.asarray(self.policy.action(obs), dtype=float)
        # As the environment: the action's command (z_{k+1} from e_k and the bounded command, as lqi).
        return scale_action(self._plant, self._observer.command(action))


HASH = re.compile(r"[0-9a-fA-F]{8,64}")
"""What ``td3.agent`` takes as a hash (else a label or a design name)."""
SHORT_HASH = re.compile(r"[0-9a-fA-F]{1,7}")
"""Too few hex digits for a hash: taken as a design name only where one of that name is stored."""


def _named(store: ModelStore, plant: Plant, settings: TD3Settings) -> ModelKey:
    """The key ``td3.agent`` names: a label, a hash, or a design name with ``td3.seed``/``trainer``."""
    chosen = str(settings.agent)
    if "/" in chosen:
        return parse_label(plant.name, chosen)
    if HASH.fullmatch(chosen):
        return find(store, plant.name, chosen)
    if SHORT_HASH.fullmatch(chosen) and not any(k.name == chosen for k in store.keys(plant.name)):
        raise ModelStoreError(
            f"td3.agent={chosen!r} names no stored design of plant {plant.name!r} in {store.describe()}, "
            f"and a hash prefix needs at least 8 hex digits (got {len(chosen)}): give 8 to 64 digits of "
            "the agent's hash, a label <name>/<trainer>-seed<S>, or a design name (bench list agents)"
        )
    return _with_trainer(store, model_key(plant.name, chosen, settings.seed, "sb3", settings.steps), settings)


def _with_trainer(store: ModelStore, key: ModelKey, settings: TD3Settings) -> ModelKey:
    trainer = settings.trainer
    if trainer == "auto":
        trainer = store.preferred_trainer(key.plant, key.name, key.seed, key.steps)
    return dataclasses.replace(key, trainer=trainer)


def recipe(plant: Plant, K: float, settings: TD3Settings) -> Recipe:
    """How to make an agent for ``plant`` (with the run's changes) at ``K``, as ``settings`` asks."""
    found = differences(plant_identity(plant), plant_identity(make_plant(plant.name)))
    return Recipe(
        plant.name,
        settings.seed,
        trainer="sb3" if settings.trainer == "sb3" else "population",
        steps=settings.steps,
        settings=(f"K={K:g}", *plant_override_words(found)),
    )


def _by_k(store: ModelStore, plant: Plant, K: float, settings: TD3Settings) -> ModelKey:
    """The stored agent of ``plant`` at ``K`` (and ``td3.seed``, ``trainer``, ``steps``)."""
    entries = store.entries(plant.name)
    identity = plant_identity(plant)
    fits = [
        key
        for key, meta in entries
        if close(meta["agent"]["reward"]["K"], K)
        and meta["agent"]["plant"] == identity
        and key.seed == settings.seed
        and settings.trainer in ("auto", key.trainer)
        and key.steps == (None if settings.steps in (None, default_length(key.name)) else settings.steps)
    ]
    names = sorted({key.name for key in fits})
    if len(names) == 1:
        return _with_trainer(store, fits[0], settings)
    if names:
        raise ModelStoreError(
            f"{len(names)} stored designs fit plant {plant.name} at K = {K:g} (seed {settings.seed}): "
            f"{listed(names)}; pick one with --set td3.agent=NAME (or a label <name>/<trainer>-seed<S>)"
        )
    near = [
        _unlike(key, meta, identity, settings)
        for key, meta in entries
        if close(meta["agent"]["reward"]["K"], K)
    ]
    if near:
        raise ModelStoreError(
            f"no stored TD3 agent of plant {plant.name} at K = {K:g} is the one this run asks for (seed "
            f"{settings.seed}, trainer {settings.trainer}, steps "
            f"{'the default' if settings.steps is None else settings.steps}) in {store.describe()}; "
            f"stored at K = {K:g}: {listed(near)}. Pick one with --set td3.agent=LABEL, or train one "
            f"with: {recipe(plant, K, settings)}"
        )
    stored = sorted({f"{key.name} (K = {meta['agent']['reward']['K']:g})" for key, meta in entries})
    exist = f"stored for {plant.name}: {listed(stored)}" if stored else f"none is stored for {plant.name}"
    raise ModelStoreError(
        f"no stored TD3 agent of plant {plant.name} (as this run sets it) is trained for K = {K:g} (seed "
        f"{settings.seed}) in {store.describe()}; {exist}. Comparing controllers designed for another "
        f"specification would mislead: train one with: {recipe(plant, K, settings)} (or run at a "
        "stored agent's K with --set K=..., or pick one with --set td3.agent=LABEL)"
    )


def _unlike(key: ModelKey, meta: dict[str, Any], plant: dict[str, Any], settings: TD3Settings) -> str:
    """How the stored agent of ``key`` differs from what the run asks (``plant``: the run's plant
    identity): ``LABEL (differs in steps: 600, pick with --set td3.steps=600; ...)``."""
    agent = meta["agent"]
    said = []
    if agent["plant"] != plant:
        found = [k for k, _, _ in differences(agent["plant"], plant)]
        said.append(f"plant {', '.join(found)} (see the --set plant.* of its training)")
    if key.seed != settings.seed:
        said.append(f"seed {key.seed}, pick with --set td3.seed={key.seed}")
    if settings.trainer not in ("auto", key.trainer):
        said.append(f"trainer {key.trainer}, pick with --set td3.trainer={key.trainer}")
    asked = None if settings.steps in (None, default_length(key.name)) else settings.steps
    if key.steps != asked:
        said.append(f"steps {key.total_steps()}, pick with --set td3.steps={key.total_steps()}")
    return f"{key.label} (differs in {'; '.join(said)}; or --set td3.agent={key.label})"


def select(
    store: ModelStore, plant: Plant, settings: TD3Settings, K: float
) -> tuple[ModelKey, Preset | None]:
    """Which stored agent a run evaluates (:class:`controllers.settings.TD3Settings`) and the preset it
    must match, if one was asked for: ``td3.agent``; else ``td3.preset`` (``--preset``); else the
    plant's default preset where its K is the run's; else the agent of the plant and K (:func:`_by_k`).
    """
    if settings.agent is not None:
        return _named(store, plant, settings), None
    preset = (
        default_preset(plant.name) if settings.preset is None else get_preset(settings.preset, plant.name)
    )
    if preset is not None and (settings.preset is not None or close(preset.K, K)):
        key = model_key(plant.name, preset.name, settings.seed, "sb3", settings.steps)
        return _with_trainer(store, key, settings), preset
    return _by_k(store, plant, K, settings), None


def make(plant: Plant, settings: TD3Settings, spec: DecayTarget) -> TD3Controller:
    """Load the stored policy that :func:`select` picks for ``plant``, ``settings`` and ``spec.K``.

    Raises
    ------
    ModelStoreError
        If no policy fits (the message lists what is stored and gives the ``bench train`` command
        that makes one); or the one picked is corrupted, truncated, altered, was trained for another
        plant (parameters, sample time, input bounds, update rule), for another K than the run's
        (``spec.K``), with other weights than the asked preset's, or for another observation or
        action size.
    """
    store = ModelStore(Path(settings.store)) if settings.store else ModelStore()
    key, preset = select(store, plant, settings, spec.K)
    model, meta = store.load(key, plant=plant)
    where = store.directory(key)
    if preset is not None:
        weights = {k: getattr(preset, k) for k in ("K", "lambda1", "lambda2", "w1", "w2")}
        check_reward(where, meta["agent"], weights, f"preset {preset.name}")
    trained_k = float(meta["agent"]["reward"]["K"])
    if not close(trained_k, spec.K):
        raise ModelStoreError(
            f"the agent {key.label} was trained for K = {trained_k:g}, the run asks for K = {spec.K:g}: "
            f"comparing controllers designed for other specifications would mislead. Run at its K "
            f"(--set K={trained_k:g}), or train one: {recipe(plant, spec.K, settings)}"
        )
    expected = observation_space(plant, observation_of(meta["agent"])).shape, (plant.n_u,)
    found = model.observation_space.shape, model.action_space.shape
    if found != expected:
        raise ModelStoreError(
            f"model in {where} takes observations and actions of shapes {found}, "
            f"but {plant.name!r} gives {expected}: it was trained for another plant"
        )
    curve = store.curve(key).to_dict("records")
    return TD3Controller(plant, model, key.label, meta, curve)
