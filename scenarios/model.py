"""Robustness scenarios: how the simulated plant (the truth) and its loop differ from the nominal
model the controllers are designed on, written as data in TOML.

A scenario is a set of optional parts, each off when its section is absent:

- ``[truth]``: parameter changes of the simulated plant, fixed or drawn per episode;
- ``[initial]`` and ``[reference]``: boxes the initial state and the output reference are drawn from;
- ``[noise]``: Gaussian measurement noise on the state the controller is given;
- ``[load]``: an input disturbance after the saturation (a step, an impulse, a ramp, a sequence of
  steps or white noise; sizes and times fixed or drawn per episode: :mod:`scenarios.loads`);
- ``[process]``: Gaussian noise added to the state after each update;
- ``[plants.<plant>]``: any of these sections (and ``min_step``), replacing the scenario's own for
  that plant (the pendulum's references, for instance, lie around pi, not 0).

This module is the data model and its parser (:func:`parse_scenario`, from TOML's or
:meth:`Scenario.to_dict`'s mapping; the load's, with its draws, is :mod:`scenarios.loads`); the
episodes a scenario draws are :mod:`scenarios.episodes`. All sit below ``controllers`` (they import
only ``plants`` and ``common``), so that evaluation (``bench``) and training under a scenario
(``controllers.td3``) share one definition. The library of named scenarios and user files is
:mod:`bench.scenario` (:func:`~bench.scenario.load_scenario`). Every number goes through
:mod:`common.validate`; a bad file raises :class:`~common.errors.ConfigError` naming the file, the
key and what is valid. What can only be checked against a plant (parameter names, vector lengths,
references the input bound can hold, truths inside the plant's valid ranges) is checked when
episodes are drawn (:func:`scenarios.episodes.draw_episodes`).

A file, with every key (all optional)::

    name = "combined"            # default: the file's stem
    description = "one line for bench list"
    min_step = 0.05              # smallest |y_r - y0| with step metrics (output units)
    [truth]
    "*" = { distribution = "uniform", spread = 0.3 }   # every parameter: nominal * (1 + U(-0.3, 0.3))
    b = { factor = 0.7 }                               # fixed: nominal * 0.7 ({ value = 2.1 }: absolute)
    zeta = { distribution = "normal", spread = 0.1, relative = false }   # nominal + N(0, 0.1^2)
    a = { distribution = "uniform", spread = 1.5, sign_may_change = true }   # may leave a > 0
    [initial]
    center = 0.0                 # scalar or one per state; default: the plant's x0
    spread = 0.5                 # uniform in center +- spread, scalar or per state; default 0
    [reference]                  # the same per output; default center: the plant's y_ref
    spread = 0.5
    [noise]
    std = 0.01                   # scalar or per state, each in [0, 1e6]
    relative = false             # true: std as a fraction of |x| (the true state)
    [load]
    kind = "step"                # step | impulse | ramp | sequence | white
    size = 0.3                   # step height, impulse area (input units x s), white std; per input
    relative = true              # size as a fraction of max(|u_low|, |u_high|)
    time = 5.0                   # s, for step, impulse and ramp
    # drawn: size = { distribution = "uniform", center = 0.0, spread = 0.3, sign = "fixed" }
    #        time = { distribution = "uniform", center = 0.5, spread = 0.1667 }
    # time_unit = "horizon"      # times (and a ramp's duration) as fractions of steps * dt
    # duration = 2.0             # a ramp's rise time from 0 to size
    # [[load.sequence]]          # kind = "sequence": a sum of steps, each { size, time }
    [process]
    std = 0.001                  # scalar or per state
    [plants.pendulum]
    reference = { center = 3.141592653589793, spread = 0.35 }
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from common import validate
from common.errors import ConfigError
from common.limits import MAX_DISTURBANCE
from plants import list_plants
from scenarios import parsing
from scenarios.loads import LOAD_KINDS, LoadDisturbance, parse_load
from scenarios.parsing import DISTRIBUTIONS

__all__ = [
    "DEFAULT_MIN_STEP",
    "DISTRIBUTIONS",
    "LOAD_KINDS",
    "Box",
    "LoadDisturbance",
    "MeasurementNoise",
    "ParameterChange",
    "PlantOverride",
    "ProcessNoise",
    "Scenario",
    "parse_scenario",
]

DEFAULT_MIN_STEP = 0.05
"""Smallest step ``|y_r - y0|`` (output units) whose step metrics are computed, unless a scenario
says otherwise: below it rise time and overshoot measure noise, not a response."""
ALL_PARAMETERS = "*"
"""The ``[truth]`` key that applies to every parameter of the plant (a named entry overrides it)."""
SECTIONS = ("truth", "initial", "reference", "noise", "load", "process")
"""The parts of a scenario, in the order of their random generators (:mod:`scenarios.episodes`)."""


@dataclass(frozen=True)
class ParameterChange:
    """How one parameter of the truth differs from its nominal value ``p``."""

    distribution: str
    """``fixed``; ``uniform``: ``p (1 + spread U)`` with U uniform in [-1, 1]; ``normal``:
    ``p (1 + spread Z)`` with Z standard normal (``p + spread U`` / ``p + spread Z`` when not
    relative). Drawn once per episode."""
    spread: float = 0.0
    """Half-width (uniform) or standard deviation (normal): a fraction of ``p`` when ``relative``,
    else in the parameter's units. 0 for ``fixed``."""
    relative: bool = True
    """Whether ``spread`` is a fraction of the nominal value."""
    factor: float | None = None
    """For ``fixed``: the truth is ``p * factor`` (None when ``value`` is given)."""
    value: float | None = None
    """For ``fixed``: the truth is this value, whatever ``p`` (None when ``factor`` is given)."""
    sign_may_change: bool = False
    """Whether the truth may leave the plant's valid range of the parameter
    (:attr:`plants.Plant.ranges`: for the shipped plants, its sign); else an episode whose truth
    leaves it is refused (:func:`scenarios.episodes.draw_episodes`)."""

    @property
    def drawn(self) -> bool:
        """Whether the parameter differs from episode to episode."""
        return self.distribution != "fixed" and self.spread > 0

    def apply(self, nominal: float, u: float, z: float) -> float:
        """The truth value for the nominal value and the episode's uniform ``u`` in [-1, 1] and
        standard-normal ``z`` (both drawn for every parameter, used as the distribution says)."""
        if self.distribution == "fixed":
            if self.value is not None:
                return self.value
            return nominal * (1.0 if self.factor is None else self.factor)
        variate = u if self.distribution == "uniform" else z
        return nominal * (1 + self.spread * variate) if self.relative else nominal + self.spread * variate

    def to_dict(self) -> dict[str, Any]:
        """The file's form of this change (JSON-serialisable)."""
        out: dict[str, Any]
        if self.distribution == "fixed":
            out = {"factor": self.factor} if self.value is None else {"value": self.value}
        else:
            out = {"distribution": self.distribution, "spread": self.spread, "relative": self.relative}
        # Only where given: the form (and the identity) of a scenario without it is unchanged.
        return out | ({"sign_may_change": True} if self.sign_may_change else {})


@dataclass(frozen=True)
class Box:
    """A box a vector (the initial state, the reference) is drawn from uniformly per episode."""

    center: tuple[float, ...] | None = None
    """Centre, one entry (broadcast) or one per component; None: the plant's default (x0, y_ref)."""
    spread: tuple[float, ...] = (0.0,)
    """Half-width per component (one entry: broadcast), >= 0, in the components' units."""

    @property
    def drawn(self) -> bool:
        """Whether the vector differs from episode to episode."""
        return any(s > 0 for s in self.spread)


@dataclass(frozen=True)
class MeasurementNoise:
    """Gaussian noise on the state the controller is given: ``x + std * Z`` per sample."""

    std: tuple[float, ...]
    """Standard deviation per state (one entry: broadcast), >= 0."""
    relative: bool = False
    """True: ``std`` is a fraction of the true ``|x_k|``; False: in state units."""

    @property
    def drawn(self) -> bool:
        """Whether any state is noisy."""
        return any(s > 0 for s in self.std)


@dataclass(frozen=True)
class ProcessNoise:
    """Gaussian noise added to the state after each update: ``x_{k+1} + std * Z``."""

    std: tuple[float, ...]
    """Standard deviation per state (one entry: broadcast), >= 0, in state units."""

    @property
    def drawn(self) -> bool:
        """Whether any state is disturbed."""
        return any(s > 0 for s in self.std)


@dataclass(frozen=True)
class PlantOverride:
    """The sections of ``[plants.<plant>]``: each given one replaces the scenario's for that plant."""

    given: frozenset[str]
    """Names of the sections (and ``min_step``) the override sets; the others are kept."""
    truth: Mapping[str, ParameterChange] = field(default_factory=dict)
    """Replacement ``[truth]``."""
    initial: Box | None = None
    """Replacement ``[initial]``."""
    reference: Box | None = None
    """Replacement ``[reference]``."""
    noise: MeasurementNoise | None = None
    """Replacement ``[noise]``."""
    load: LoadDisturbance | None = None
    """Replacement ``[load]``."""
    process: ProcessNoise | None = None
    """Replacement ``[process]``."""
    min_step: float = DEFAULT_MIN_STEP
    """Replacement ``min_step``."""

    def to_dict(self) -> dict[str, Any]:
        """The file's form of the sections given (JSON-serialisable)."""
        return {name: _part_dict(getattr(self, name)) for name in sorted(self.given)}


@dataclass(frozen=True)
class Scenario:
    """A named robustness scenario (see the module docstring for the file it is read from)."""

    name: str
    """Library name, or a user file's ``name`` (default: the file's stem)."""
    description: str = ""
    """One line for ``bench list``."""
    truth: Mapping[str, ParameterChange] = field(default_factory=dict)
    """Parameter changes of the truth by parameter name (``"*"``: every parameter); empty: nominal."""
    initial: Box | None = None
    """Initial-state box; None: the plant's x0."""
    reference: Box | None = None
    """Reference box; None: the plant's y_ref (not checked against the input bound)."""
    noise: MeasurementNoise | None = None
    """Measurement noise; None: the controller is given the true state."""
    load: LoadDisturbance | None = None
    """Load disturbance; None: none."""
    process: ProcessNoise | None = None
    """Process noise; None: none."""
    min_step: float = DEFAULT_MIN_STEP
    """Smallest ``|y_r - y0|`` (output units) with step metrics (:func:`bench.core.metrics.evaluate`)."""
    plants: Mapping[str, PlantOverride] = field(default_factory=dict)
    """Per-plant overrides by plant name."""
    source: str = ""
    """The file the scenario was read from (named in error messages), or ``""``."""
    keys: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)
    """Where a section of a scenario resolved for a plant was set, by section name, for messages:
    ``plants.<plant>.<section>`` for one its override replaced (:meth:`for_plant`); a section not
    listed was set by its own name. Not part of the content."""

    def for_plant(self, plant_name: str) -> Scenario:
        """The scenario as it applies to ``plant_name``: its override's sections in place, no
        overrides left (:attr:`keys` says which came from the override)."""
        override = self.plants.get(plant_name)
        changes: dict[str, Any] = {"plants": MappingProxyType({})}
        if override is not None:
            changes.update({name: getattr(override, name) for name in override.given})
            keys = dict(self.keys) | {name: f"plants.{plant_name}.{name}" for name in override.given}
            changes["keys"] = MappingProxyType(keys)
        return dataclasses.replace(self, **changes)

    def key(self, section: str) -> str:
        """The full key of ``section`` in the file (``reference`` or ``plants.pendulum.reference``)."""
        return self.keys.get(section, section)

    @property
    def randomised(self) -> bool:
        """Whether any part, for any plant, is drawn per episode (more than one episode differs)."""
        return any(_drawn(part) for part in self._parts()) or any(
            _drawn(getattr(o, name)) for o in self.plants.values() for name in o.given if name != "min_step"
        )

    def _parts(self) -> tuple[Any, ...]:
        return tuple(getattr(self, name) for name in SECTIONS)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form: the file's schema (an absent section is ``None``) and ``source``."""
        out: dict[str, Any] = {"name": self.name, "description": self.description, "min_step": self.min_step}
        out.update({name: _part_dict(getattr(self, name)) for name in SECTIONS})
        out["plants"] = {name: override.to_dict() for name, override in sorted(self.plants.items())}
        out["source"] = self.source
        return out


def _drawn(part: Any) -> bool:
    if isinstance(part, Mapping):
        return any(change.drawn for change in part.values())
    return part is not None and bool(part.drawn)


def _part_dict(part: Any) -> Any:
    if part is None or isinstance(part, float):
        return part
    if isinstance(part, Mapping):
        return {name: change.to_dict() for name, change in part.items()}
    if isinstance(part, LoadDisturbance):
        return part.to_dict()
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(part).items()}


# -- parsing ------------------------------------------------------------------------------------------


def parse_scenario(data: Mapping[str, Any], *, source: str, default_name: str = "scenario") -> Scenario:
    """A scenario from the parsed TOML (or :meth:`Scenario.to_dict`'s) mapping.

    ``source`` names the file in messages; ``default_name`` is used when ``name`` is absent.
    Keys whose value is ``None`` count as absent (``to_dict``'s form of an absent section), so
    ``to_dict()`` without its ``source`` key reads back to an equal scenario.
    """
    try:
        return _scenario(data, source, default_name)
    except ConfigError as exc:
        raise ConfigError(f"scenario file {source}: {exc}") from None


_TOP_KEYS = ("name", "description", "min_step", *SECTIONS, "plants")
_OVERRIDE_KEYS = (*SECTIONS, "min_step")


def _scenario(data: Mapping[str, Any], source: str, default_name: str) -> Scenario:
    data = parsing.table(data, "the top level", _TOP_KEYS)
    name = validate.text(data.get("name", default_name), "name")
    # "" is to_dict()'s form of a file without one: every key of a file is optional.
    raw = data.get("description", "")
    description = "" if raw == "" else validate.text(raw, "description")
    parts = _sections(data, "")
    plants = parsing.table(data.get("plants", {}), "plants", None)
    overrides = {plant: _override(table, plant) for plant, table in plants.items()}
    return Scenario(
        name=name, description=description, plants=MappingProxyType(overrides), source=source, **parts
    )


def _sections(data: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The parsed sections present in ``data`` (keys as the Scenario fields)."""
    parsers = {"truth": _truth, "initial": _box, "reference": _box, "noise": _noise, "load": parse_load}
    parts: dict[str, Any] = {
        name: parse(data[name], prefix + name) for name, parse in parsers.items() if name in data
    }
    if "process" in data:
        table = parsing.table(data["process"], prefix + "process", ("std",), required=("std",))
        std = parsing.vector(table["std"], f"{prefix}process.std", low=0, high=MAX_DISTURBANCE)
        parts["process"] = ProcessNoise(std=std)
    if "min_step" in data:
        parts["min_step"] = validate.number(data["min_step"], prefix + "min_step", low=0, unit="output units")
    return parts


def _override(table: Any, plant: str) -> PlantOverride:
    prefix = f"plants.{plant}"
    if plant not in list_plants():
        raise ConfigError(f"[{prefix}] names no plant; valid plants: {', '.join(list_plants())}")
    table = parsing.table(table, prefix, _OVERRIDE_KEYS)
    parts = _sections(table, prefix + ".")
    return PlantOverride(given=frozenset(parts), **parts)


def _truth(value: Any, key: str) -> Mapping[str, ParameterChange]:
    table = parsing.table(value, key, None)
    return MappingProxyType({name: _change(entry, f"{key}.{name}") for name, entry in table.items()})


_CHANGE_KEYS = ("distribution", "spread", "relative", "factor", "value", "sign_may_change")


def _change(value: Any, key: str) -> ParameterChange:
    if not isinstance(value, Mapping):
        raise ConfigError(
            f"{key} must be a table such as {{ factor = 0.7 }}, {{ value = 2.1 }} or "
            f'{{ distribution = "uniform", spread = 0.3 }}, got {value!r}'
        )
    table = parsing.table(value, key, _CHANGE_KEYS)
    may_change = validate.boolean(table.pop("sign_may_change", False), f"{key}.sign_may_change")
    change = _fixed_or_drawn(table, key)
    return dataclasses.replace(change, sign_may_change=may_change) if may_change else change


def _fixed_or_drawn(table: dict[str, Any], key: str) -> ParameterChange:
    fixed = [k for k in ("factor", "value") if k in table]
    default = "fixed" if fixed else None
    if "distribution" not in table and default is None:
        raise ConfigError(
            f"{key} needs factor or value (fixed), or a distribution (uniform, normal) and spread"
        )
    distribution = validate.choice(table.get("distribution", default), f"{key}.distribution", DISTRIBUTIONS)
    if distribution == "fixed":
        extra = [k for k in ("spread", "relative") if k in table]
        if len(fixed) != 1 or extra:
            raise ConfigError(
                f"{key}: a fixed change takes exactly one of factor or value (and no spread or relative), "
                f"got {', '.join(sorted(table))}"
            )
        number = validate.number(table[fixed[0]], f"{key}.{fixed[0]}")
        if fixed[0] == "factor":
            return ParameterChange("fixed", factor=number)
        return ParameterChange("fixed", value=number)
    if fixed:
        raise ConfigError(f"{key}: {fixed[0]} is for a fixed change, not a {distribution} draw; give spread")
    if "spread" not in table:
        raise ConfigError(f"{key}: a {distribution} draw needs spread (>= 0)")
    spread = validate.number(table["spread"], f"{key}.spread", low=0)
    relative = validate.boolean(table.get("relative", True), f"{key}.relative")
    return ParameterChange(distribution, spread=spread, relative=relative)


def _box(value: Any, key: str) -> Box:
    table = parsing.table(value, key, ("center", "spread"))
    center = parsing.vector(table["center"], f"{key}.center") if "center" in table else None
    spread = parsing.vector(table.get("spread", 0.0), f"{key}.spread", low=0)
    return Box(center=center, spread=spread)


def _noise(value: Any, key: str) -> MeasurementNoise:
    table = parsing.table(value, key, ("std", "relative"), required=("std",))
    std = parsing.vector(table["std"], f"{key}.std", low=0, high=MAX_DISTURBANCE)
    relative = validate.boolean(table.get("relative", False), f"{key}.relative")
    return MeasurementNoise(std=std, relative=relative)
