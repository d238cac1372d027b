"""The load of a scenario (its ``[load]`` section): the data model, its parser, and the load an
episode draws (:func:`draw_load`).

A load is an input disturbance added to the applied (saturated) input. Its shapes (:data:`LOAD_KINDS`):

- ``step``: ``size`` from ``time`` on;
- ``impulse``: ``size / dt`` on the one sample at ``time`` (its area is ``size``);
- ``ramp``: from 0 at ``time`` linearly to ``size`` at ``time + duration``, held after;
- ``sequence``: a sum of steps, each with its own ``size`` and ``time`` (``[[load.sequence]]``);
- ``white``: ``size`` times a standard normal per sample (``size`` is its std).

A step's, impulse's, ramp's or sequence entry's ``size`` and ``time`` are fixed (a number) or drawn
per episode with the vocabulary of the truth's parameters (:data:`~scenarios.parsing.DISTRIBUTIONS`)::

    size = { distribution = "uniform", center = 0.0, spread = 0.3 }   # center + spread U(-1, 1)
    size = { distribution = "normal", center = 0.2, spread = 0.05, sign = "random" }
    time = { distribution = "uniform", center = 0.5, spread = 0.16666666666666666 }

``center`` and ``spread`` of a size are in the load's units: fractions of the input bound
``max(|u_low|, |u_high|)`` where ``relative = true`` (the default), else input units; ``sign =
"random"`` multiplies the size by -1 or +1, each with probability 1/2. A time is in seconds, or in
fractions of the episode's horizon (``steps * dt``) with ``time_unit = "horizon"``; a drawn time
below 0 acts from the first sample, one past the horizon never.

Draws come from the episode's load generator only (common random numbers,
:mod:`scenarios.episodes`): where any value of the load is drawn, every entry draws the same block of
variates (per input a uniform and a normal for the size and a uniform for its sign; a uniform and a
normal for the time) whatever it uses of them, so one entry's spread never moves another's draw. A
load without a drawn value draws nothing for its shape, so a fixed load is what it always was.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from common import validate
from common.errors import ConfigError
from common.limits import MAX_DISTURBANCE
from plants import Plant
from scenarios.parsing import DISTRIBUTIONS, broadcast, table, vector

__all__ = [
    "LOAD_KINDS",
    "SIGNS",
    "TIME_UNITS",
    "DrawnLoad",
    "LoadDisturbance",
    "LoadStep",
    "Quantity",
    "check_load",
    "draw_load",
    "parse_load",
]

LOAD_KINDS = ("step", "impulse", "ramp", "sequence", "white")
"""Shapes of the load disturbance."""
SIGNS = ("fixed", "random")
"""Whether a drawn size keeps its sign or is flipped with probability 1/2."""
TIME_UNITS = ("s", "horizon")
"""Units of a load's times and ramp duration: seconds, or fractions of the episode's horizon."""
_TIME_TOLERANCE = 1e-9
"""Fraction of a sample by which ``k dt`` may fall short of a load's time and still count as
``t >= time`` (``29 * 0.01`` is ``0.28999999999999998``: without it the step would come a sample late)."""


@dataclass(frozen=True)
class Quantity:
    """A load's size (per input) or time, fixed or drawn per episode."""

    center: tuple[float, ...]
    """The value (fixed), or the centre of the draw; one entry (broadcast) or one per input."""
    distribution: str = "fixed"
    """``fixed``, ``uniform`` (``center + spread U``, U uniform in [-1, 1]) or ``normal``
    (``center + spread Z``, Z standard normal)."""
    spread: tuple[float, ...] = (0.0,)
    """Half-width (uniform) or standard deviation (normal), >= 0, in the units of ``center``."""
    sign: str = "fixed"
    """``random``: the value is multiplied by -1 or +1, each with probability 1/2 (sizes only)."""

    @property
    def drawn(self) -> bool:
        """Whether the value differs from episode to episode."""
        spread = self.distribution != "fixed" and any(s > 0 for s in self.spread)
        return spread or self.sign == "random"

    def value(self, center: np.ndarray, spread: np.ndarray, variates: tuple[np.ndarray, ...]) -> np.ndarray:
        """The episode's value from ``center`` and ``spread`` broadcast to the components and the
        episode's ``(uniform, normal, sign-uniform)`` variates, each of the components' shape."""
        uniform, normal, flip = variates
        out = center
        if self.distribution != "fixed":
            out = center + spread * (uniform if self.distribution == "uniform" else normal)
        if self.sign == "random":
            out = np.where(flip < 0.5, -out, out)
        return out

    def to_dict(self, *, scalar: bool) -> Any:
        """The file's form: the number (``scalar``) or list of a fixed value, else its table."""
        if not self.drawn and self.distribution == "fixed":
            return self.center[0] if scalar else list(self.center)
        out: dict[str, Any] = {"distribution": self.distribution}
        out["center"] = self.center[0] if scalar else list(self.center)
        if self.distribution != "fixed":
            out["spread"] = self.spread[0] if scalar else list(self.spread)
        if self.sign != "fixed":
            out["sign"] = self.sign
        return out


@dataclass(frozen=True)
class LoadStep:
    """One step of a load (the whole of a step, impulse or ramp; one entry of a sequence)."""

    size: Quantity
    """Height (step, ramp), area (impulse, input units x s) or std (white), per input."""
    time: Quantity = Quantity((0.0,))
    """When it acts: the first sample with ``t >= time`` (0 for white noise)."""


@dataclass(frozen=True)
class LoadDisturbance:
    """An input disturbance added to the applied (saturated) input (see the module docstring)."""

    kind: str
    """One of :data:`LOAD_KINDS`."""
    steps: tuple[LoadStep, ...]
    """The sequence's entries; one for every other kind."""
    relative: bool = True
    """Whether sizes (and their spreads) are fractions of ``max(|u_low|, |u_high|)`` of each input."""
    time_unit: str = "s"
    """Unit of the times and the ramp's duration (:data:`TIME_UNITS`)."""
    duration: float = 0.0
    """A ramp's rise time from 0 to its size, >= 0 (0: a step); 0 for the other kinds."""

    @property
    def drawn(self) -> bool:
        """Whether the load differs from episode to episode (white noise, or a drawn size or time)."""
        if self.kind == "white":
            return any(s > 0 for s in self.steps[0].size.center)
        return any(step.size.drawn or step.time.drawn for step in self.steps)

    @property
    def empty(self) -> bool:
        """Whether no load ever acts (every size fixed at zero)."""
        return all(not s.size.drawn and not any(s.size.center) for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        """The file's form (JSON-serialisable); a fixed step, impulse or white load keeps the form it
        had before loads were drawn, so that a scenario's content (and identity) is unchanged."""
        out: dict[str, Any] = {"kind": self.kind}
        if self.kind == "sequence":
            out["relative"] = self.relative
            out["sequence"] = [_step_dict(step) for step in self.steps]
        else:
            out |= {"size": self.steps[0].size.to_dict(scalar=False), "relative": self.relative}
            out["time"] = self.steps[0].time.to_dict(scalar=True)
        if self.kind == "ramp":
            out["duration"] = self.duration
        if self.time_unit != "s":
            out["time_unit"] = self.time_unit
        return out


def _step_dict(step: LoadStep) -> dict[str, Any]:
    return {"size": step.size.to_dict(scalar=False), "time": step.time.to_dict(scalar=True)}


@dataclass(frozen=True)
class DrawnLoad:
    """The load one episode draws, in input units and seconds (part of the episode's record)."""

    kind: str
    """The load's kind (:data:`LOAD_KINDS`, not ``white``)."""
    times: tuple[float, ...]
    """When each step acts (s), one per entry of a sequence, else one."""
    sizes: tuple[tuple[float, ...], ...]
    """Each step's size per input (input units; an impulse's area in input units x s)."""
    duration: float = 0.0
    """A ramp's rise time (s); 0 for the other kinds."""

    def describe(self) -> dict[str, Any]:
        """JSON-serialisable record: ``kind``, ``time`` and ``size`` (a sequence: ``steps``, a list of
        them), a ramp's ``duration``."""
        entries = [{"time": t, "size": list(s)} for t, s in zip(self.times, self.sizes, strict=True)]
        out: dict[str, Any] = {"kind": self.kind}
        out |= {"steps": entries} if self.kind == "sequence" else entries[0]
        if self.kind == "ramp":
            out["duration"] = self.duration
        return out

    def columns(self, input_names: tuple[str, ...]) -> dict[str, float]:
        """Columns of ``episodes.csv``: ``load_time`` and ``load_<input>`` (a sequence's entry ``j``,
        from 1: ``load<j>_time``, ``load<j>_<input>``)."""
        names = column_names(self.kind, len(self.times), input_names)
        values = [v for time, size in zip(self.times, self.sizes, strict=True) for v in (time, *size)]
        return dict(zip(names, values, strict=True))


def column_names(kind: str, entries: int, input_names: tuple[str, ...]) -> list[str]:
    """The names of :meth:`DrawnLoad.columns`, in order, for a load of ``kind`` with ``entries`` steps
    (a sequence's length, else 1): per entry its ``time``, then its size per input."""
    out = []
    for j in range(1, entries + 1):
        prefix = f"load{j}" if kind == "sequence" else "load"
        out += [f"{prefix}_time", *(f"{prefix}_{name}" for name in input_names)]
    return out


def recorded_columns(load: LoadDisturbance | None, input_names: tuple[str, ...]) -> list[str]:
    """The columns an episode of a scenario with ``load`` records (:meth:`DrawnLoad.columns`): none
    without a load, for an empty one and for white noise (:func:`draw_load` draws no record there)."""
    if load is None or load.empty or load.kind == "white":
        return []
    return column_names(load.kind, len(load.steps), input_names)


# -- parsing ------------------------------------------------------------------------------------------

_LOAD_KEYS = ("kind", "size", "relative", "time", "time_unit", "duration", "sequence")
_NOT_FOR = {
    "white": ("time_unit", "duration", "sequence"),
    "step": ("duration", "sequence"),
    "impulse": ("duration", "sequence"),
    "ramp": ("sequence",),
    "sequence": ("size", "time", "duration"),
}
"""Keys of ``[load]`` each kind refuses."""


def parse_load(value: Any, key: str) -> LoadDisturbance:
    """The load of the table ``value`` at ``key`` (``load`` or ``plants.<plant>.load``).

    Raises
    ------
    ConfigError
        A key the kind does not take, a missing one, or a value out of range (named with its key).
    """
    data = table(value, key, _LOAD_KEYS, required=("kind",))
    kind = validate.choice(data["kind"], f"{key}.kind", LOAD_KINDS)
    refused = [k for k in _NOT_FOR[kind] if k in data]
    if refused:
        raise ConfigError(f"{key}.{refused[0]} does not apply to a {kind} load")
    relative = validate.boolean(data.get("relative", True), f"{key}.relative")
    unit = validate.choice(data.get("time_unit", "s"), f"{key}.time_unit", TIME_UNITS)
    if kind == "white":
        return LoadDisturbance(kind, (_white(data, key),), relative)
    if kind == "sequence":
        entries = data.get("sequence")
        if not isinstance(entries, list | tuple) or not entries:
            raise ConfigError(
                f"{key}.sequence must be a list of steps ([[{key}.sequence]] tables with size and time), "
                f"got {entries!r}"
            )
        steps = tuple(_step(entry, f"{key}.sequence[{j}]", unit) for j, entry in enumerate(entries))
        return LoadDisturbance(kind, steps, relative, unit)
    step = _step({k: data[k] for k in ("size", "time") if k in data}, key, unit)
    duration = 0.0
    if kind == "ramp":
        if "duration" not in data:
            raise ConfigError(f"{key}: a ramp load needs duration (its rise time, >= 0)")
        duration = validate.number(data["duration"], f"{key}.duration", low=0, unit=unit)
    return LoadDisturbance(kind, (step,), relative, unit, duration)


def _white(data: Mapping[str, Any], key: str) -> LoadStep:
    if "size" not in data:
        raise ConfigError(f"{key} needs size")
    if isinstance(data["size"], Mapping):
        raise ConfigError(f"{key}.size of a white load is its std, a number or list, not a draw")
    if "time" in data and data["time"] != 0:  # 0: to_dict()'s form of no time
        raise ConfigError(f"{key}.time applies to a step or impulse load (and a ramp), not to white noise")
    size = vector(data["size"], f"{key}.size", low=0, high=MAX_DISTURBANCE)
    return LoadStep(Quantity(size))


def _step(value: Any, key: str, unit: str) -> LoadStep:
    data = table(value, key, ("size", "time"), required=("size",))
    size = _quantity(data["size"], f"{key}.size", unit=None)
    time = _quantity(data.get("time", 0.0), f"{key}.time", unit=unit)
    return LoadStep(size, time)


def _quantity(value: Any, key: str, *, unit: str | None) -> Quantity:
    """A size (``unit`` None: per input, any sign) or a time in ``unit`` (one number, >= 0), fixed or
    drawn."""
    size = unit is None
    low = -MAX_DISTURBANCE if size else 0.0
    high = MAX_DISTURBANCE if size else None

    def number(raw: Any, name: str, lowest: float | None) -> tuple[float, ...]:
        if size:
            return vector(raw, name, low=lowest, high=high)
        return (validate.number(raw, name, low=lowest, unit=unit or ""),)

    if not isinstance(value, Mapping):
        return Quantity(number(value, key, low))
    keys = ("distribution", "center", "spread", *(("sign",) if size else ()))
    data = table(value, key, keys, required=() if size else ("center",))
    distribution = validate.choice(data.get("distribution", "fixed"), f"{key}.distribution", DISTRIBUTIONS)
    if distribution == "fixed" and "spread" in data:
        raise ConfigError(f"{key}: a fixed value takes no spread; give distribution = uniform or normal")
    if distribution != "fixed" and "spread" not in data:
        raise ConfigError(f"{key}: a {distribution} draw needs spread (>= 0)")
    center = number(data.get("center", 0.0), f"{key}.center", low)
    spread = number(data.get("spread", 0.0), f"{key}.spread", 0.0)
    sign = validate.choice(data.get("sign", "fixed"), f"{key}.sign", SIGNS)
    return Quantity(center, distribution, spread, sign)


# -- drawing ------------------------------------------------------------------------------------------


def check_load(load: LoadDisturbance, key: str, plant: Plant) -> None:
    """Refuse sizes whose length fits neither one nor the plant's inputs (named with their key)."""
    for j, step in enumerate(load.steps):
        where = f"{key}.sequence[{j}]" if load.kind == "sequence" else key
        broadcast(step.size.center, f"{where}.size", plant.input_names, plant.name)
        broadcast(step.size.spread, f"{where}.size.spread", plant.input_names, plant.name)


def draw_load(
    load: LoadDisturbance | None, plant: Plant, steps: int, rng: np.random.Generator
) -> tuple[np.ndarray | None, DrawnLoad | None]:
    """The load array of one episode and its record.

    Parameters
    ----------
    load : LoadDisturbance or None
        The scenario's load (its lengths checked with :func:`check_load`).
    plant : Plant
        The nominal plant: its input bounds scale a relative size, its ``dt`` the samples.
    steps : int
        Samples of the episode; the horizon is ``steps * dt``.
    rng : numpy.random.Generator
        The episode's load generator.

    Returns
    -------
    load : ndarray, shape (steps, n_u), or None
        Added to the applied input per sample (input units); None without a load.
    drawn : DrawnLoad or None
        What the episode drew (None without a load and for white noise, whose draws are the array).
    """
    if load is None or load.empty:
        return None, None
    names = plant.input_names
    low, high = plant.bounds
    scale = np.maximum(np.abs(low), np.abs(high)) if load.relative else None
    if load.kind == "white":
        std = broadcast(load.steps[0].size.center, "", names, plant.name)
        std = std if scale is None else std * scale
        return std * rng.standard_normal((steps, plant.n_u)), None
    horizon = 1.0 if load.time_unit == "s" else steps * plant.dt
    times, sizes = [], []
    for step in load.steps:
        variates = _variates(rng, plant.n_u) if load.drawn else _NONE
        center = broadcast(step.size.center, "", names, plant.name)
        spread = broadcast(step.size.spread, "", names, plant.name)
        size = step.size.value(center, spread, variates[:3])
        time = step.time.value(np.asarray(step.time.center), np.asarray(step.time.spread), variates[3:])
        sizes.append(size if scale is None else size * scale)
        times.append(float(time[0]) * horizon)
    drawn = DrawnLoad(
        load.kind,
        tuple(times),
        tuple(tuple(float(v) for v in size) for size in sizes),
        load.duration * horizon,
    )
    return _shape(drawn, sizes, plant.dt, steps), drawn


_NONE = (np.zeros(1),) * 6
"""The variates of a load without a drawn value (none is used)."""


def _variates(rng: np.random.Generator, n_u: int) -> tuple[np.ndarray, ...]:
    """One entry's block: size uniform, normal and sign per input; time uniform, normal, unused sign."""
    size = (rng.uniform(-1.0, 1.0, n_u), rng.standard_normal(n_u), rng.random(n_u))
    return (*size, rng.uniform(-1.0, 1.0, 1), rng.standard_normal(1), np.ones(1))


def _shape(drawn: DrawnLoad, sizes: list[np.ndarray], dt: float, steps: int) -> np.ndarray:
    """The load array of shape (steps, n_u) from the drawn times (s) and sizes (input units)."""
    t = np.arange(steps) * dt
    out = np.zeros((steps, len(sizes[0])))
    for time, size in zip(drawn.times, sizes, strict=True):
        acting = t >= time - _TIME_TOLERANCE * dt
        if drawn.kind == "impulse":
            if np.any(acting):
                with np.errstate(over="ignore"):
                    out[int(np.argmax(acting))] = size / dt
        elif drawn.kind == "ramp" and drawn.duration > 0:
            rise = np.where(acting, np.clip((t - time) / drawn.duration, 0.0, 1.0), 0.0)
            out = out + rise[:, None] * size
        elif len(sizes) == 1:
            out = np.where(acting[:, None], size, 0.0)  # a step: exactly the values it always had
        else:
            out = out + np.where(acting[:, None], size, 0.0)
    return out
