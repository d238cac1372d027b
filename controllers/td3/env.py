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
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from common import validate
from common.limits import MAX_STEPS
from controllers.base import Feedforward
from plants import ConfigError, Plant, make_plant, wrap_angle
from scenarios.episodes import Episode

ENV_ID = "ResponseShaping-v0"
"""Gymnasium id under which :func:`register_env` registers :class:`ResponseShapingEnv`."""

_ENTRY_POINT = "controllers.td3.env:ResponseShapingEnv"


def _number(name: str, value: Any, *, positive: bool) -> float:
    return validate.number(value, f"reward weight {name}", low=0, low_open=positive)


@dataclass(frozen=True)
class RewardWeights:
    """Parameters of eq. (5), ``r = -(w1 |m| + lambda1 |e|^2 + lambda2 |e'|^2 + w2 |u|^2)``, m = e' + K e."""

    K: float = 1.0
    """Desired error-decay rate of ``e' + K e = 0`` in 1/s; finite and > 0."""
    lambda1: float = 0.0
    """Weight of the squared tracking error ``|e|^2``; finite and >= 0."""
    lambda2: float = 0.0
    """Weight of the squared error rate ``|e'|^2``; finite and >= 0."""
    w1: float = 1.0
    """Weight of the error-dynamics residual ``|m|`` (eq. 4's performance index); finite and >= 0."""
    w2: float = 0.001
    """Weight of the control effort ``|u|^2`` (applied input, plant units); finite and >= 0."""

    def __post_init__(self) -> None:
        for name in ("K", "lambda1", "lambda2", "w1", "w2"):
            object.__setattr__(self, name, _number(name, getattr(self, name), positive=name == "K"))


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
        steps = validate.integer(self.episode_steps, "episode_steps", low=1, high=MAX_STEPS)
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
    process noise added after each update, exactly as :func:`bench.harness.simulate` applies them.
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


def _features_size(plant: Plant) -> int:
    return plant.n_x + sum(plant.angle_states)  # angle states take two entries, cos and sin


def observation_space(plant: Plant) -> spaces.Box:
    """The unbounded float32 Box of :class:`ErrorObserver`'s observations for ``plant``.

    Unbounded because ``m`` contains a finite-difference derivative with no a-priori limit.
    """
    return spaces.Box(
        -np.inf, np.inf, shape=(2 * _features_size(plant) + 2 * plant.n_y + 1,), dtype=np.float32
    )


def scale_action(plant: Plant, action: np.ndarray) -> np.ndarray:
    """Map a normalised action in ``[-1, 1]`` affinely onto ``[u_low, u_high]``.

    Parameters
    ----------
    plant : Plant
    action : ndarray, shape (..., n_u)
        Normalised action; values outside ``[-1, 1]`` are mapped outside the bounds (not clipped:
        saturation is :meth:`plants.Plant.saturate`'s job).

    Returns
    -------
    ndarray, shape (..., n_u)
        Commanded input in plant units.
    """
    low, high = plant.bounds
    return low + (np.asarray(action, dtype=float) + 1.0) * (0.5 * (high - low))


def reward(weights: RewardWeights, e: np.ndarray, e_dot: np.ndarray, m: np.ndarray, u: np.ndarray) -> float:
    """Eq. (5): ``-(w1 |m| + lambda1 |e|^2 + lambda2 |e'|^2 + w2 |u|^2)`` with L2 norms.

    Parameters
    ----------
    weights : RewardWeights
    e, e_dot, m : ndarray, shape (n_y,)
        Tracking error, its rate (1/s) and ``e' + K e``.
    u : ndarray, shape (n_u,)
        Applied input in plant units.

    Returns
    -------
    float
        The reward (<= 0).
    """
    w = weights
    return float(_eq5(w.w1, w.lambda1, w.lambda2, w.w2, e, e_dot, m, u))


@dataclass(frozen=True)
class StackedRewardWeights:
    """The :class:`RewardWeights` of a batch of B agents, one array of shape (B,) per parameter."""

    K: np.ndarray
    """Desired error-decay rates (1/s)."""
    lambda1: np.ndarray
    """Weights of ``|e|^2``."""
    lambda2: np.ndarray
    """Weights of ``|e'|^2``."""
    w1: np.ndarray
    """Weights of ``|m|``."""
    w2: np.ndarray
    """Weights of ``|u|^2``."""

    @classmethod
    def stack(cls, weights: Sequence[RewardWeights]) -> StackedRewardWeights:
        """Stack validated weights, one per agent, in order."""
        if not weights or not all(isinstance(w, RewardWeights) for w in weights):
            raise ConfigError("need a non-empty sequence of RewardWeights to stack")
        names = ("K", "lambda1", "lambda2", "w1", "w2")
        return cls(**{n: np.array([getattr(w, n) for w in weights]) for n in names})


def batch_reward(
    weights: StackedRewardWeights, e: np.ndarray, e_dot: np.ndarray, m: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Eq. (5) for a batch of agents, each with its own weights: the batched form of :func:`reward`.

    Parameters
    ----------
    weights : StackedRewardWeights
        Weights of B agents, arrays of shape (B,).
    e, e_dot, m : ndarray, shape (B, n_y)
    u : ndarray, shape (B, n_u)
        Applied inputs in plant units.

    Returns
    -------
    ndarray, shape (B,)
        The rewards (<= 0); row ``b`` equals ``reward`` of agent ``b``'s weights on row ``b``.
    """
    w = weights
    return np.asarray(_eq5(w.w1, w.lambda1, w.lambda2, w.w2, e, e_dot, m, u))


def _eq5(w1: Any, lambda1: Any, lambda2: Any, w2: Any, e: Any, e_dot: Any, m: Any, u: Any) -> Any:
    # The one definition of eq. (5); weights broadcast against the leading (batch) axes of the vectors.
    def sq(v: Any) -> Any:
        v = np.asarray(v, dtype=float)
        return np.sum(v * v, axis=-1)

    return -(w1 * np.sqrt(sq(m)) + lambda1 * sq(e) + lambda2 * sq(e_dot) + w2 * sq(u))


class BatchErrorObserver:
    """The observation of :class:`ErrorObserver` for a batch of B agents on one plant, each with its K.

    The batch axis leads: states (B, n_x), observations (B, observation_size). The reference (n_y,)
    is shared by the batch, or given per agent (B, n_y). Every quantity is computed element by
    element exactly as a single :class:`ErrorObserver` computes it (which delegates here with
    B = 1), so row ``b`` is bit-identical to the observation of agent ``b`` alone.

    Parameters
    ----------
    plant : Plant
        Must have as many inputs as outputs (the steady state is found with
        :func:`plants.equilibrium`).
    K : array_like, shape (B,)
        Desired error-decay rate of each agent in 1/s, finite and > 0.

    Attributes
    ----------
    e, e_dot, m : ndarray, shape (B, n_y)
        Error, error rate (1/s) and ``e' + K e`` of the latest observation.
    observation_size : int
        Length of each observation vector.
    """

    def __init__(self, plant: Plant, K: Sequence[float] | np.ndarray) -> None:
        self.plant = plant
        ks = [_number("K", k, positive=True) for k in np.asarray(K, dtype=object).reshape(-1)]
        if not ks:
            raise ConfigError("BatchErrorObserver needs at least one K")
        self.K = np.array(ks)
        # Computing the steady state builds and runs a CasADi root finder, so it is cached per reference.
        self._steady = Feedforward(plant)
        self._angle_outputs = np.asarray(plant.angle_outputs)
        self._wrap = bool(self._angle_outputs.any())
        n_f, n_y = _features_size(plant), plant.n_y
        self._n_f = n_f
        self._m_slice = slice(2 * n_f, 2 * n_f + n_y)
        self.observation_size = 2 * n_f + 2 * n_y + 1
        # Where each state lands in phi(x): raw states once, angle states as a cos, sin pair.
        angles = np.asarray(plant.angle_states)
        dst = np.cumsum(np.where(angles, 2, 1)) - np.where(angles, 2, 1)
        self._raw_src, self._raw_dst = np.flatnonzero(~angles), dst[~angles]
        self._ang_src, self._cos_dst = np.flatnonzero(angles), dst[angles]
        self._template = np.zeros((len(ks), self.observation_size), dtype=np.float32)
        self._template[:, -1] = self.K
        self._template_r: np.ndarray | None = None
        self._e_prev: np.ndarray | None = None
        self.e = self.e_dot = self.m = np.zeros((len(ks), n_y))

    @property
    def batch_size(self) -> int:
        """Number of agents B."""
        return len(self.K)

    def target(self, r: np.ndarray) -> np.ndarray:
        """The target state ``x_tg`` (n_x,): the steady state with output ``r`` (n_y,)."""
        return self._steady.steady_state(self._reference(r, rows=False))[0].copy()

    def reset(self, x: np.ndarray, r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """First observations at ``x`` (B, n_x) for ``r`` (n_y,) or (B, n_y), with ``e' = 0``; see
        :meth:`observe`."""
        r = self._reference(r)
        self._e_prev = self.plant.error(r, self.plant.output(self._states(x)))
        return self.observe(x, r, out)

    def observe(self, x: np.ndarray, r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Observations at ``x`` (B, n_x) for ``r`` (n_y,); updates ``e_{k-1}``.

        Parameters
        ----------
        x : ndarray, shape (B, n_x)
        r : ndarray, shape (n_y,) or (B, n_y)
            The reference of the batch, or one per agent.
        out : ndarray, shape (B, observation_size), optional
            Where to write the observations (any float dtype and strides, e.g. a view into a replay
            row); a new float32 array if omitted.

        Returns
        -------
        ndarray, shape (B, observation_size)
            ``out``, or the new float32 array.

        Raises
        ------
        RuntimeError
            Before the first :meth:`reset`.
        """
        if self._e_prev is None:
            raise RuntimeError("ErrorObserver.observe() called before reset()")
        x, r = self._states(x), self._reference(r)
        e = self.plant.error(r, self.plant.output(x))
        de = e - self._e_prev
        if self._wrap:
            de = np.where(self._angle_outputs, wrap_angle(de), de)
        self.e, self.e_dot = e, de / self.plant.dt
        self.m = self.e_dot + self.K[:, None] * e
        self._e_prev = e
        template = self._template_for(r)
        if out is None:
            out = template.copy()
        else:
            out[...] = template
        self._write_features(out, x)
        out[:, self._m_slice] = self.m
        return out

    def _states(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.batch_size, self.plant.n_x):
            raise ValueError(f"states must have shape ({self.batch_size}, {self.plant.n_x}), got {x.shape}")
        return x

    def _reference(self, r: np.ndarray, rows: bool = True) -> np.ndarray:
        r = np.asarray(r, dtype=float)
        shapes = [(self.plant.n_y,), (self.batch_size, self.plant.n_y)] if rows else [(self.plant.n_y,)]
        if r.shape not in shapes:
            raise ValueError(f"reference must have shape {' or '.join(map(str, shapes))}, got {r.shape}")
        return r

    def _template_for(self, r: np.ndarray) -> np.ndarray:
        # Everything but phi(x) and m depends on r only; rebuild it when the reference changes.
        if self._template_r is None or not np.array_equal(r, self._template_r):
            if r.ndim == 1:
                targets = self.target(r)[None, :]
            else:  # one reference per agent (training under a scenario with a reference box)
                targets = np.stack([self.target(row) for row in r])
            self._write_features(self._template, targets, offset=self._n_f)
            self._template_r = r.copy()
        return self._template

    def _write_features(self, out: np.ndarray, x: np.ndarray, offset: int = 0) -> None:
        out[:, offset + self._raw_dst] = x[:, self._raw_src]
        th = x[:, self._ang_src]
        out[:, offset + self._cos_dst] = np.cos(th)
        out[:, offset + self._cos_dst + 1] = np.sin(th)


class ErrorObserver:
    """Builds the paper's observation from ``(x, r)`` and keeps ``e_{k-1}`` for the finite difference.

    The observation (eq. 3 generalised) is ``[phi(x), phi(x_tg), m, m_tg, K]`` of size
    :attr:`observation_size`, where ``phi`` replaces each angle state ``th`` in place by
    ``[cos th, sin th]`` and passes other states through; ``x_tg`` is the steady state whose output is
    ``r``, ``m = e' + K e`` and ``m_tg = 0`` (n_y zeros). This gives eq. (7) on ``first_order``
    (``[x, x_tg, m, 0, K]``), eq. (8) on ``second_order`` and eq. (12) on ``pendulum``.

    ``e = r - y`` is wrapped to the shortest signed angle on angle outputs (:meth:`plants.Plant.error`)
    and ``e' = (e_k - e_{k-1}) / dt``, with the difference wrapped too on angle outputs so that an
    error crossing +-pi does not produce a spurious spike. :meth:`reset` sets ``e_{k-1} := e_0``: the
    first observation has ``e' = 0`` (there is no earlier sample to difference against, and a zero
    rate is what a plant at rest before the episode would show).

    The computation is :class:`BatchErrorObserver`'s with a batch of one, so the population trainer
    and this single-agent view share one definition.

    Parameters
    ----------
    plant : Plant
        Must have as many inputs as outputs (the steady state is found with
        :func:`plants.equilibrium`).
    K : float
        Desired error-decay rate in 1/s, finite and > 0.

    Attributes
    ----------
    e, e_dot, m : ndarray, shape (n_y,)
        Error, error rate (1/s) and ``e' + K e`` of the latest observation.
    observation_size : int
        Length of the observation vector.
    """

    def __init__(self, plant: Plant, K: float) -> None:
        self.plant = plant
        self.K = _number("K", K, positive=True)
        self._batch = BatchErrorObserver(plant, [self.K])
        self.observation_size = self._batch.observation_size

    @property
    def e(self) -> np.ndarray:
        """Tracking error of the latest observation, shape (n_y,)."""
        return self._batch.e[0]

    @property
    def e_dot(self) -> np.ndarray:
        """Error rate (1/s) of the latest observation, shape (n_y,)."""
        return self._batch.e_dot[0]

    @property
    def m(self) -> np.ndarray:
        """``e' + K e`` of the latest observation, shape (n_y,)."""
        return self._batch.m[0]

    def target(self, r: np.ndarray) -> np.ndarray:
        """The target state ``x_tg`` (n_x,): the steady state with output ``r`` (n_y,)."""
        return self._batch.target(r)

    def reset(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """First observation (float32, (observation_size,)) at ``x`` (n_x,) for ``r`` (n_y,); ``e' = 0``."""
        return self._batch.reset(self._state(x), r)[0]

    def observe(self, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Observation (float32, (observation_size,), a new array) at ``x`` (n_x,) for ``r`` (n_y,).

        Updates ``e_{k-1}``; raises ``RuntimeError`` before the first :meth:`reset`.
        """
        return self._batch.observe(self._state(x), r)[0]

    def _state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.plant.n_x,):
            raise ValueError(f"state must have shape ({self.plant.n_x},), got {x.shape}")
        return x[None, :]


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
        ``truth``, the drawn parameters.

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
        self.observer = ErrorObserver(p, self.weights.K)
        self.observer.target(self._default_reference)  # an unreachable reference fails here, not mid-training
        self.observation_space = observation_space(p)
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
        u = self.plant.saturate(scale_action(self.plant, a))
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
