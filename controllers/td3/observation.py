"""What the TD3 agent sees and how its action becomes an input: the paper's observation, eq. (3)
(:class:`ErrorObserver`, for a batch :class:`BatchErrorObserver`; :func:`observation_space`), and
the map of a normalised action onto the plant's input range (:func:`scale_action`).

:class:`ErrorObserver` is used by the training environment (:mod:`controllers.td3.env`) and by the
trained controller at evaluation time, so training and the closed-loop harness share one definition
of ``e``, ``e'`` and ``m``; it is :class:`BatchErrorObserver` with a batch of one, which the
population trainer (:mod:`controllers.td3.population`) uses, so all three compute identical
observations.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from controllers.base import Feedforward
from controllers.td3.reward import check_weight
from plants import ConfigError, Plant, wrap_angle


def _features_size(plant: Plant) -> int:
    return plant.n_x + sum(plant.angle_states)  # angle states take two entries, cos and sin


def observation_space(plant: Plant, observation: str = "paper") -> spaces.Box:
    """The unbounded float32 Box of :class:`ErrorObserver`'s observations for ``plant``, followed by
    the n_y error integrals for the ``"integral"`` observation (:mod:`controllers.td3.integral`) or
    the n_u previous commands for ``"increment"`` (:mod:`controllers.td3.increment`).

    Unbounded because ``m`` contains a finite-difference derivative with no a-priori limit.
    """
    extra = {"integral": plant.n_y, "increment": plant.n_u}.get(observation, 0)
    size = 2 * _features_size(plant) + 2 * plant.n_y + 1 + extra
    return spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)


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
        ks = [check_weight("K", k, positive=True) for k in np.asarray(K, dtype=object).reshape(-1)]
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

    def integrate(self, action: np.ndarray) -> None:
        """Nothing: the paper's observation holds no integral (the integral observation's does:
        :class:`controllers.td3.integral.BatchIntegralObserver`). ``action``: (B, n_u)."""

    def command(self, action: np.ndarray) -> np.ndarray:
        """The normalised commands (B, n_u) that the agents' actions (B, n_u) on the latest
        observation issue, after updating what the observation keeps of them: the actions themselves,
        with :meth:`integrate` (the incremental agent's differ:
        :class:`controllers.td3.increment.BatchIncrementObserver`). The environment, the population
        trainer and the benchmark's controller all scale this onto the bounds
        (:func:`scale_action`)."""
        self.integrate(action)
        return action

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


class BatchAugmentedObserver(BatchErrorObserver):
    """:class:`BatchErrorObserver`'s observation followed by ``width`` entries per agent of a state
    the observer keeps, :attr:`extra` (B, width), zero at every :meth:`reset`: the error's integral
    (:class:`controllers.td3.integral.BatchIntegralObserver`) or the previous command
    (:class:`controllers.td3.increment.BatchIncrementObserver`), each of which updates it."""

    def __init__(self, plant: Plant, K: Sequence[float] | np.ndarray, width: int) -> None:
        super().__init__(plant, K)
        self._paper = self.observation_size
        self.observation_size = self._paper + width
        self.extra = np.zeros((self.batch_size, width))

    def reset(self, x: np.ndarray, r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """First observations, with :attr:`extra` zero; see :meth:`BatchErrorObserver.reset`."""
        self.extra = np.zeros_like(self.extra)
        return super().reset(x, r, out)

    def observe(self, x: np.ndarray, r: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Observations (B, observation_size) at ``x`` for ``r``, :attr:`extra` last; see
        :meth:`BatchErrorObserver.observe`."""
        if out is None:
            out = np.empty((self.batch_size, self.observation_size), dtype=np.float32)
        super().observe(x, r, out[:, : self._paper])
        out[:, self._paper :] = self.extra
        return out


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
    batch : type, optional
        The batch observer computing it: :class:`BatchErrorObserver` (the paper's observation), or
        :class:`controllers.td3.integral.BatchIntegralObserver` (followed by the error's integral),
        or :class:`controllers.td3.increment.BatchIncrementObserver` (followed by the previous
        command, whose change the action is).

    Attributes
    ----------
    e, e_dot, m : ndarray, shape (n_y,)
        Error, error rate (1/s) and ``e' + K e`` of the latest observation.
    observation_size : int
        Length of the observation vector.
    """

    def __init__(self, plant: Plant, K: float, batch: type[BatchErrorObserver] = BatchErrorObserver) -> None:
        self.plant = plant
        self.K = check_weight("K", K, positive=True)
        self._batch = batch(plant, [self.K])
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

    def integrate(self, action: np.ndarray) -> None:
        """Integrate the latest error for the normalised action (n_u,) taken on it (the integral
        observation; nothing for the paper's): see ``batch``'s ``integrate``."""
        self._batch.integrate(np.reshape(action, (1, self.plant.n_u)))

    def command(self, action: np.ndarray) -> np.ndarray:
        """The normalised command (n_u,) that the action (n_u,) issues: see ``batch``'s ``command``."""
        return np.asarray(self._batch.command(np.reshape(action, (1, self.plant.n_u))))[0]

    def _state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.plant.n_x,):
            raise ValueError(f"state must have shape ({self.plant.n_x},), got {x.shape}")
        return x[None, :]
