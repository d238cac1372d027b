"""What a tune may change of a controller family: its search space, declared beside the family's code.

A :class:`SearchSpace` names the searched parameters, each with its distribution (:class:`LogUniform`,
:class:`Uniform`, :class:`IntRange`, :class:`Categorical`), and says how a point of the space (one
value per parameter) becomes the controller's overrides: the same typed values that ``--set
<name>.<field>=value`` gives the fields of its settings dataclass (:attr:`SearchSpace.target`
``"settings"``), or, for a learned controller, the parameters of its training configuration
(``"training"``: TD3's reward weights, ``bench tune --set K=...``). A point is drawn by an Optuna
trial (:meth:`SearchSpace.suggest`, or anything with Optuna's ``suggest_*`` methods), or given as a
plain mapping.

A family declares its space as a factory ``space(plant, spec) -> SearchSpace``
(:attr:`controllers.registry.ControllerEntry.search_space`): the bands depend on the plant (its
sampling time, its state and input dimensions), and :attr:`SearchSpace.default`, the point of the
family's default design, on the specification's K where the default design does. Nothing here
imports Optuna.
"""

from __future__ import annotations

import dataclasses
import math
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from common import validate
from common.errors import ConfigError

SETTINGS = "settings"
"""Target of a space whose overrides are fields of the controller's settings dataclass."""
TRAINING = "training"
"""Target of a space whose overrides are parameters of a learned controller's training configuration."""
TARGETS = (SETTINGS, TRAINING)


class Trial(Protocol):
    """What a space needs of an Optuna trial (``optuna.Trial`` has these methods)."""

    def suggest_float(self, name: str, low: float, high: float, *, log: bool = False) -> float: ...

    def suggest_int(self, name: str, low: int, high: int, *, log: bool = False) -> int: ...

    def suggest_categorical(self, name: str, choices: Sequence[Any]) -> Any: ...


def _rounded(value: float, digits: int | None) -> float:
    return value if digits is None else float(f"{value:.{digits}g}")


def _real(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class LogUniform:
    """A positive number, uniform in ``log`` over ``[low, high]``."""

    low: float
    """Lower bound, > 0."""
    high: float
    """Upper bound, > ``low``."""
    off_below: float | None = None
    """A drawn value below this stands for 0 (an *off decade*, for a weight that may be switched off,
    which a log scale cannot hold); ``None``: always the drawn value."""
    digits: int | None = None
    """Significant digits the drawn value is used to; ``None``: all of them."""

    def __post_init__(self) -> None:
        low = validate.number(self.low, "LogUniform.low", low=0, low_open=True)
        object.__setattr__(self, "low", low)
        object.__setattr__(
            self, "high", validate.number(self.high, "LogUniform.high", low=low, low_open=True)
        )
        if self.off_below is not None:
            off = validate.number(
                self.off_below, "LogUniform.off_below", low=low, high=self.high, low_open=True
            )
            object.__setattr__(self, "off_below", off)

    def suggest(self, trial: Trial, name: str) -> float:
        """Draw ``name`` from ``trial``."""
        return trial.suggest_float(name, self.low, self.high, log=True)

    def contains(self, drawn: object) -> bool:
        """Whether ``drawn`` is a point of the distribution."""
        return _real(drawn) and self.low <= drawn <= self.high  # type: ignore[operator]

    def value(self, drawn: float) -> float:
        """The value a drawn one stands for: 0 in the off decade, else rounded to :attr:`digits`."""
        if self.off_below is not None and drawn < self.off_below:
            return 0.0
        return _rounded(float(drawn), self.digits)

    def drawn(self, value: float) -> float | None:
        """A drawn value that stands for ``value`` (for 0: the bottom of the off decade), or ``None``
        where no drawn value does (outside the range, inside the off decade, or between roundings)."""
        if value == 0 and self.off_below is not None:
            return self.low
        low = self.low if self.off_below is None else self.off_below
        if not (_real(value) and low <= value <= self.high) or self.value(value) != value:
            return None
        return float(value)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (part of a study's identity)."""
        return {
            "kind": "log-uniform",
            "low": self.low,
            "high": self.high,
            "off_below": self.off_below,
            "digits": self.digits,
        }


@dataclass(frozen=True)
class Uniform:
    """A number, uniform over ``[low, high]``."""

    low: float
    """Lower bound."""
    high: float
    """Upper bound, > ``low``."""
    digits: int | None = None
    """Significant digits the drawn value is used to; ``None``: all of them."""

    def __post_init__(self) -> None:
        low = validate.number(self.low, "Uniform.low")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", validate.number(self.high, "Uniform.high", low=low, low_open=True))

    def suggest(self, trial: Trial, name: str) -> float:
        """Draw ``name`` from ``trial``."""
        return trial.suggest_float(name, self.low, self.high)

    def contains(self, drawn: object) -> bool:
        """Whether ``drawn`` is a point of the distribution."""
        return _real(drawn) and self.low <= drawn <= self.high  # type: ignore[operator]

    def value(self, drawn: float) -> float:
        """The drawn value, rounded to :attr:`digits`."""
        return _rounded(float(drawn), self.digits)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (part of a study's identity)."""
        return {"kind": "uniform", "low": self.low, "high": self.high, "digits": self.digits}


@dataclass(frozen=True)
class IntRange:
    """An integer in ``[low, high]``, uniform (or uniform in ``log`` if :attr:`log`)."""

    low: int
    """Lower bound (>= 1 if ``log``)."""
    high: int
    """Upper bound, > ``low``."""
    log: bool = False
    """Draw uniformly in ``log``: as many short horizons as long ones."""

    def __post_init__(self) -> None:
        low = validate.integer(self.low, "IntRange.low", low=1 if self.log else None)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", validate.integer(self.high, "IntRange.high", low=low + 1))

    def suggest(self, trial: Trial, name: str) -> int:
        """Draw ``name`` from ``trial``."""
        return trial.suggest_int(name, self.low, self.high, log=self.log)

    def contains(self, drawn: object) -> bool:
        """Whether ``drawn`` is a point of the distribution."""
        return isinstance(drawn, int) and not isinstance(drawn, bool) and self.low <= drawn <= self.high

    def value(self, drawn: int) -> int:
        """The drawn value."""
        return int(drawn)

    def to_dict(self) -> dict[str, Any]:
        """JSON form (part of a study's identity)."""
        return {"kind": "int", "low": self.low, "high": self.high, "log": self.log}


@dataclass(frozen=True)
class Categorical:
    """One of a few choices (text, numbers or booleans, as Optuna's categorical distribution holds)."""

    choices: tuple[str | int | float | bool, ...]
    """The choices, at least two, distinct."""

    def __post_init__(self) -> None:
        choices = tuple(self.choices)
        if len(choices) < 2 or len(set(choices)) != len(choices):
            raise ConfigError(f"Categorical needs at least two distinct choices, got {choices!r}")
        object.__setattr__(self, "choices", choices)

    def suggest(self, trial: Trial, name: str) -> Any:
        """Draw ``name`` from ``trial``."""
        return trial.suggest_categorical(name, self.choices)

    def contains(self, drawn: object) -> bool:
        """Whether ``drawn`` is one of the choices (``True`` is not ``1`` here)."""
        return any(type(drawn) is type(c) and drawn == c for c in self.choices)

    def value(self, drawn: Any) -> Any:
        """The drawn choice."""
        return drawn

    def to_dict(self) -> dict[str, Any]:
        """JSON form (part of a study's identity)."""
        return {"kind": "categorical", "choices": list(self.choices)}


Distribution = LogUniform | Uniform | IntRange | Categorical
"""The distribution of one searched parameter."""
Compose = Callable[[Mapping[str, Any]], Mapping[str, Any]]
"""``compose(values) -> overrides``: a point's values (off decades and rounding applied) to the
overrides they stand for (e.g. ``{"wn1": 3.0, "zeta1": 0.5}`` to ``{"poles": (-1.5+2.6j, ...)}``)."""


@dataclass(frozen=True)
class SearchSpace:
    """The searched parameters of one controller family on one plant, and what a point sets."""

    parameters: Mapping[str, Distribution]
    """Each searched parameter's distribution, by name, in the order they are drawn."""
    compose: Compose
    """What a point's values set (see :data:`Compose`); the values of the parameters by name."""
    default: Mapping[str, Any] | None = None
    """The point whose overrides give the family's default design (evaluated first by a tune, as
    safe-control-gym enqueues its defaults); ``None`` where the default lies outside the space."""
    target: str = SETTINGS
    """What the overrides set: :data:`SETTINGS` (fields of the controller's settings, as ``--set
    <name>.<field>``) or :data:`TRAINING` (a learned controller's training parameters)."""

    def __post_init__(self) -> None:
        if not self.parameters:
            raise ConfigError("a search space needs at least one parameter")
        for name, dist in self.parameters.items():
            validate.text(name, "search-space parameter name")
            if not isinstance(dist, Distribution):
                raise ConfigError(
                    f"parameter {name!r} of a search space must be LogUniform, Uniform, IntRange or "
                    f"Categorical, got {type(dist).__name__}"
                )
        if not callable(self.compose):
            raise ConfigError(f"compose of a search space must be callable, got {self.compose!r}")
        object.__setattr__(self, "parameters", types.MappingProxyType(dict(self.parameters)))
        object.__setattr__(self, "target", validate.choice(self.target, "search-space target", TARGETS))
        if self.default is not None:
            self._check(self.default, "its default")
            object.__setattr__(self, "default", types.MappingProxyType(dict(self.default)))

    def suggest(self, trial: Trial) -> dict[str, Any]:
        """A point drawn by ``trial`` (e.g. an ``optuna.Trial``), one value per parameter."""
        return {name: dist.suggest(trial, name) for name, dist in self.parameters.items()}

    def contains(self, point: Mapping[str, Any]) -> bool:
        """Whether ``point`` gives every parameter, and nothing else, a value inside its distribution."""
        return set(point) == set(self.parameters) and all(
            dist.contains(point[name]) for name, dist in self.parameters.items()
        )

    def _check(self, point: Mapping[str, Any], what: str) -> None:
        missing = [name for name in self.parameters if name not in point]
        unknown = [name for name in point if name not in self.parameters]
        if missing or unknown:
            raise ConfigError(
                f"{what} does not match the search space (missing: {', '.join(missing) or 'none'}; "
                f"unknown: {', '.join(unknown) or 'none'}); its parameters: {', '.join(self.parameters)}"
            )
        outside = [
            f"{name}={point[name]!r} ({dist.to_dict()})"
            for name, dist in self.parameters.items()
            if not dist.contains(point[name])
        ]
        if outside:
            raise ConfigError(f"{what} lies outside the search space: {'; '.join(outside)}")

    def values(self, point: Mapping[str, Any]) -> dict[str, Any]:
        """The values ``point`` stands for (off decades and rounding applied), by parameter.

        Raises
        ------
        ConfigError
            If ``point`` misses a parameter, names an unknown one, or lies outside a distribution.
        """
        self._check(point, "the point")
        return {name: dist.value(point[name]) for name, dist in self.parameters.items()}

    def overrides(self, point: Mapping[str, Any]) -> dict[str, Any]:
        """What ``point`` sets: for :data:`SETTINGS`, ``{field: value}`` of the settings dataclass,
        typed as ``--set <name>.<field>=value`` gives them; for :data:`TRAINING`, the training
        parameters.

        Raises
        ------
        ConfigError
            As :meth:`values`; or what the family's composition refuses.
        """
        return dict(self.compose(self.values(point)))

    def settings(self, base: Any, point: Mapping[str, Any]) -> Any:
        """``base`` (a settings dataclass, e.g. the family's defaults) with ``point``'s overrides,
        validated by the settings class.

        Raises
        ------
        ConfigError
            For a :data:`TRAINING` space, an override that is not a field of ``base``, or a value
            the settings class refuses.
        """
        if self.target != SETTINGS:
            raise ConfigError(f"a {self.target} search space sets no controller settings")
        overrides = self.overrides(point)
        fields = [f.name for f in dataclasses.fields(base)]
        unknown = [name for name in overrides if name not in fields]
        if unknown:
            raise ConfigError(
                f"the search space sets {', '.join(unknown)}, which {type(base).__name__} lacks; its "
                f"fields: {', '.join(fields)}"
            )
        return dataclasses.replace(base, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """The space as JSON data (part of a study's identity; ``compose`` is the family's code)."""
        return {
            "target": self.target,
            "parameters": {name: dist.to_dict() for name, dist in self.parameters.items()},
        }
