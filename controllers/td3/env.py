"""The learning environment of the TD3 response-shaping controller: the paper's observation and reward.

Any plant of :mod:`plants` becomes a Gymnasium environment whose agent acts in ``[-1, 1]`` per input,
sees the observation of eq. (3) and is paid the reward of eq. (5) (the paper, Section III; the
per-plant layouts are eqs. 7, 8 and 12 of Section IV). :class:`ErrorObserver` builds the observation
and is also used by the trained controller at evaluation time, so training and the closed-loop harness
share one definition of ``e``, ``e'`` and ``m``. The environment applies the plant's own
:meth:`~plants.Plant.saturate` and :meth:`~plants.Plant.step`, the functions the harness applies, so a
policy is trained on exactly the system it is tested on.

:class:`BatchErrorObserver` and :func:`batch_reward` are the same definitions on a batch of agents
(states of shape (B, n_x), one K and one set of weights per agent); :class:`ErrorObserver` and
:func:`reward` are their one-agent forms, so the population trainer
(:mod:`controllers.td3.population`) and this environment compute identical observations and rewards.

This module holds the episode rules (:class:`EnvSettings`, :func:`initial_state_box`, training under a
scenario: :class:`TrainingDraws`) and the Gymnasium environment (:class:`ResponseShapingEnv`); the
reward is :mod:`controllers.td3.reward`'s and the observation :mod:`controllers.td3.observation`'s
(their names are importable from here too).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from common import validate
from common.limits import MAX_STEPS, MIN_STEPS
from controllers.td3.integral import observer_class
from controllers.td3.observation import ErrorObserver, observation_space, scale_action
from controllers.td3.reward import RewardWeights, reward
from plants import ConfigError, Plant, make_plant
from scenarios.episodes import Episode

__all__ = [
    "ENV_ID",
    "EnvSettings",
    "ResponseShapingEnv",
    "TrainingDraws",
    "initial_state_box",
    "register_env",
]

ENV_ID = "ResponseShaping-v0"
"""Gymnasium id under which :func:`register_env` registers :class:`ResponseShapingEnv`."""

_ENTRY_POINT = "controllers.td3.env:ResponseShapingEnv"


def _bounds(values: Sequence[float] | None, what: str) -> tuple[float, ...] | None:
    return None if values is None else validate.numbers(values, what)


@dataclass(frozen=True)
class EnvSettings:
    """Episode length and initial-state distribution of :class:`ResponseShapingEnv`."""

    episode_steps: int = 1000
    """Steps per episode before truncation (the paper: 1000 on the linear plants, 200 on the pendulum)."""
    random_init: bool = False
    """False: every episode starts at ``plant.x0`` (the paper's linear plants); True: uniform in
    ``[init_low, init_high]`` (the paper's pendulum)."""
    init_low: tuple[float, ...] | None = None
    """Lower corner of the initial-state box, one per state; ``None``: ``-init_high``."""
    init_high: tuple[float, ...] | None = None
    """Upper corner; ``None``: pi on angle states and 1.0 on the others (Pendulum-v1's reset range)."""

    def __post_init__(self) -> None:
        steps = validate.integer(self.episode_steps, "episode_steps", low=MIN_STEPS, high=MAX_STEPS)
        object.__setattr__(self, "episode_steps", steps)
        random_init = bool(self.random_init) if isinstance(self.random_init, np.bool_) else self.random_init
        object.__setattr__(self, "random_init", validate.boolean(random_init, "random_init"))
        low, high = _bounds(self.init_low, "init_low"), _bounds(self.init_high, "init_high")
        if not self.random_init and (low is not None or high is not None):
            raise ConfigError("init_low / init_high are only used with random_init=True; set it or drop them")
        if low is not None and high is not None:
            if len(low) != len(high) or any(lo > hi for lo, hi in zip(low, high, strict=True)):
                raise ConfigError(f"need init_low <= init_high entry by entry, got {low} and {high}")
        object.__setattr__(self, "init_low", low)
        object.__setattr__(self, "init_high", high)


@dataclass(frozen=True)
class TrainingDraws:
    """The episodes of a training under a scenario (domain randomisation), and which of their parts
    replace the configuration's episode rule (:meth:`~controllers.td3.agent.AgentConfig.training_draws`).

    Episode ``e`` trains on its drawn truth (the plant stepped with the drawn parameters), with its
    measurement noise on the state the agent observes, its load added to the saturated input and its
    process noise added after each update, exactly as :func:`bench.core.harness.simulate` applies them.
    The reward scores the true state (the metrics of an evaluation do too). The episodes hold one
    sample more than the episode's steps, so that the observation after the last action is measured.
    """

    draw: Callable[[int], Episode]
    """Training episode index (0, 1, ...) -> its episode."""
    start: bool
    """Whether the scenario draws the initial state (``[initial]``); else the episode rule's start."""
    reference: bool
    """Whether the scenario draws the reference (``[reference]``); else the configuration's."""


def initial_state_box(plant: Plant, settings: EnvSettings) -> tuple[np.ndarray, np.ndarray]:
    """The box ``(low, high)``, each of shape (n_x,), that random initial states are drawn from.

    Resolves the defaults of :class:`EnvSettings` for ``plant`` and checks the sizes.

    Raises
    ------
    ConfigError
        If a given bound has the wrong number of entries or the resolved box is empty.
    """
    default = np.where(plant.angle_states, np.pi, 1.0)
    high = default if settings.init_high is None else np.asarray(settings.init_high)
    low = -high if settings.init_low is None else np.asarray(settings.init_low)
    for name, bound in (("init_low", low), ("init_high", high)):
        if bound.shape != (plant.n_x,):
            raise ConfigError(
                f"{name} needs one entry per state {plant.state_names} of {plant.name!r}: {bound.tolist()}"
            )
    if np.any(low > high):
        raise ConfigError(
            f"initial-state box of {plant.name!r} is empty: low={low.tolist()}, high={high.tolist()}"
        )
    return low, high


class ResponseShapingEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """A plant driven by a normalised action and scored by the paper's reward, eq. (5).

    One step from state ``x_k``: the action ``a_k`` in ``[-1, 1]^n_u`` is mapped by
    :func:`scale_action`, saturated by the plant's :meth:`~plants.Plant.saturate` (out-of-range
    actions are clipped, not rejected) and held for one sample, ``x_{k+1} = plant.step(x_k, u_k)``.
    The observation and the reward are both computed at the *new* state: ``r_k`` uses ``e_{k+1}``,
    ``e'_{k+1} = (e_{k+1} - e_k) / dt``, ``m_{k+1}`` and the applied ``u_k``, so the reward scores
    the consequence of the action just taken (Gymnasium's Pendulum-v1 instead scores the state before
    the step).

    Episodes never terminate; they are truncated after ``settings.episode_steps`` steps.

    Parameters
    ----------
    plant : str or Plant
        A plant, or the name of a registered one (:func:`plants.make_plant`).
    reward : RewardWeights, optional
        ``K`` and the weights of eq. (5); the defaults of :class:`RewardWeights` if omitted.
    settings : EnvSettings, optional
        Episode length and initial-state distribution.
    reference : sequence of float, shape (n_y,), optional
        Constant output reference; the plant's ``y_ref`` if omitted.
    draws : TrainingDraws, optional
        Train under a scenario: episode ``e`` (counted from the first reset) runs on the truth,
        start, reference and disturbances that ``draws`` gives it; the infos of its last step carry
        ``truth``, the drawn parameters, and where it drew a step, impulse, ramp or sequence load
        ``load``, that load's columns (:meth:`scenarios.loads.DrawnLoad.columns`).
    observation : str, optional
        ``"paper"`` (default); ``"integral"``: the paper's observation followed by the integral of
        the error, held while the action is on a bound (:mod:`controllers.td3.integral`); or
        ``"increment"``: followed by the previous command, which the action moves
        (:mod:`controllers.td3.increment`).

    Notes
    -----
    ``reset(options=...)`` accepts ``{"x0": (n_x,), "reference": (n_y,)}`` to set this episode's
    initial state or reference. Infos carry copies of ``e``, ``e_dot``, ``m`` (n_y,) and, after a
    step, the applied input ``u`` (n_u,).
    """

    def __init__(
        self,
        plant: str | Plant = "first_order",
        reward: RewardWeights | None = None,
        settings: EnvSettings | None = None,
        reference: Sequence[float] | None = None,
        draws: TrainingDraws | None = None,
        observation: str = "paper",
    ) -> None:
        self.plant = make_plant(plant) if isinstance(plant, str) else plant
        if not isinstance(self.plant, Plant):
            raise ConfigError(f"plant must be a Plant or a registered name, got {type(plant).__name__}")
        self.weights = RewardWeights() if reward is None else reward
        self.settings = EnvSettings() if settings is None else settings
        if not isinstance(self.weights, RewardWeights) or not isinstance(self.settings, EnvSettings):
            raise ConfigError(
                f"reward must be RewardWeights and settings EnvSettings, got "
                f"{type(self.weights).__name__} and {type(self.settings).__name__}"
            )
        p = self.plant
        self._box = initial_state_box(p, self.settings) if self.settings.random_init else None
        ref = p.y_ref if reference is None else reference
        self._default_reference = self._vector(ref, p.n_y, "reference")
        self.observer = ErrorObserver(p, self.weights.K, observer_class(observation))
        self.observer.target(self._default_reference)  # an unreachable reference fails here, not mid-training
        self.observation_space = observation_space(p, observation)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(p.n_u,), dtype=np.float32)
        self._reference = self._default_reference
        self._x = np.asarray(p.x0, dtype=float)
        self._k = 0
        self._draws, self._episodes = draws, 0
        self._episode: Episode | None = None
        # Without noise the scored state is the observed one; with it, the reward is of the true state.
        self._scored = self.observer
        self._true_observer = None if draws is None else ErrorObserver(p, self.weights.K)

    @property
    def state(self) -> np.ndarray:
        """Current plant state, shape (n_x,) (a copy)."""
        return self._x.copy()

    @property
    def reference(self) -> np.ndarray:
        """This episode's output reference, shape (n_y,) (a copy)."""
        return self._reference.copy()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at ``plant.x0``, a uniform draw from the box, or ``options["x0"]``."""
        super().reset(seed=seed)
        options = {} if options is None else options
        unknown = sorted(set(options) - {"x0", "reference"})
        if unknown:
            raise ConfigError(f"unknown reset option(s) {unknown}; valid: 'x0', 'reference'")
        p, draws = self.plant, self._draws
        if draws is not None:
            self._episode = draws.draw(self._episodes)
            self._episodes += 1
        episode = self._episode
        ref = options.get("reference")
        if ref is not None:
            self._reference = self._vector(ref, p.n_y, "reference")
        elif draws is not None and draws.reference and episode is not None:
            self._reference = np.array(episode.reference)
        else:
            self._reference = self._default_reference
        if options.get("x0") is not None:
            self._x = self._vector(options["x0"], p.n_x, "x0")
        elif draws is not None and draws.start and episode is not None:
            self._x = np.array(episode.x0)
        elif self._box is not None:
            self._x = self.np_random.uniform(*self._box)
        else:
            self._x = np.asarray(p.x0, dtype=float)
        self._k = 0
        self._scored = self.observer
        if episode is None or episode.disturbances.noise_z is None or self._true_observer is None:
            obs = self.observer.reset(self._x, self._reference)
        else:
            self._scored = self._true_observer
            self._scored.reset(self._x, self._reference)
            obs = self.observer.reset(episode.disturbances.measured(self._x, 0), self._reference)
        return obs, self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply ``action`` (n_u,) in ``[-1, 1]`` for one sample; see the class docstring for timing."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.shape != (self.plant.n_u,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {self.plant.n_u} finite number(s), got {action!r}")
        # The command of a_k (with z_{k+1} from e_k and a_k for the integral), before e_{k+1} is seen.
        u = self.plant.saturate(scale_action(self.plant, self.observer.command(a)))
        episode = self._episode
        if episode is None:
            self._x = self.plant.step(self._x, u)
            self._k += 1
            obs = self.observer.observe(self._x, self._reference)
        else:
            obs = self._disturbed_step(episode, u)
        o = self._scored
        r = reward(self.weights, o.e, o.e_dot, o.m, u)
        truncated = self._k >= self.settings.episode_steps
        info = self._info(u)
        if truncated and episode is not None:
            info["truth"] = dict(episode.truth.params)
            if episode.load is not None:
                info["load"] = episode.load.columns(self.plant.input_names)
        return obs, r, False, truncated, info

    def _disturbed_step(self, episode: Episode, u: np.ndarray) -> np.ndarray:
        """One step of a scenario's episode (:class:`TrainingDraws`): the observation of the measured
        state; the scored observer follows the true one."""
        dist, k = episode.disturbances, self._k
        applied = u if dist.load is None else u + dist.load[k]
        x = episode.truth.step(self._x, applied)
        self._x = x if dist.process is None else x + dist.process[k]
        self._k += 1
        if dist.noise_z is None:
            return self.observer.observe(self._x, self._reference)
        self._scored.observe(self._x, self._reference)
        return self.observer.observe(dist.measured(self._x, self._k), self._reference)

    def _info(self, u: np.ndarray | None = None) -> dict[str, Any]:
        # Copies: the observer keeps e as e_{k-1}, and Gymnasium forbids infos that share data.
        o = self._scored
        info: dict[str, Any] = {"e": o.e.copy(), "e_dot": o.e_dot.copy(), "m": o.m.copy()}
        if u is not None:
            info["u"] = u
        return info

    @staticmethod
    def _vector(values: Any, n: int, what: str) -> np.ndarray:
        items = np.asarray(values, dtype=object)
        if items.ndim != 1:
            raise ConfigError(f"{what} must be {n} finite number(s), got {items.tolist()}")
        # A new array: the caller's may change later.
        return np.array(validate.numbers(items.tolist(), what, n=n))


def register_env() -> None:
    """Register :data:`ENV_ID` with Gymnasium by import string; calling it again does nothing.

    Raises
    ------
    ConfigError
        If :data:`ENV_ID` is already registered with a different entry point.
    """
    existing = gymnasium.registry.get(ENV_ID)
    if existing is None:
        gymnasium.register(id=ENV_ID, entry_point=_ENTRY_POINT)
    elif existing.entry_point != _ENTRY_POINT:
        raise ConfigError(f"{ENV_ID} is already registered with entry point {existing.entry_point!r}")


# Importing this module makes ``gymnasium.make(ENV_ID, plant=...)`` work (Gymnasium 1.x has no plugin
# entry points); the entry point is an import string, so nothing heavy loads until an env is made.
register_env()
