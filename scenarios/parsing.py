"""The pieces every section of a scenario file is read with: tables with known keys, scalars or
vectors of numbers, and a vector broadcast to a plant's components.

The sections themselves are parsed in :mod:`scenarios.model` (truth, boxes, noise) and
:mod:`scenarios.loads` (the load); numbers go through :mod:`common.validate`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from common import validate
from common.errors import ConfigError

__all__ = ["DISTRIBUTIONS", "broadcast", "table", "vector"]

DISTRIBUTIONS = ("fixed", "uniform", "normal")
"""How a value of a scenario is set: fixed, or drawn per episode (a truth parameter, a load's size
or time)."""


def table(
    value: Any, key: str, valid: tuple[str, ...] | None, required: tuple[str, ...] = ()
) -> dict[str, Any]:
    """``value`` as a table whose keys are all in ``valid`` (None: any), with every ``required`` key.

    Keys whose value is ``None`` count as absent (:meth:`~scenarios.model.Scenario.to_dict`'s form
    of an absent entry).
    """
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} must be a table (a [section] or {{ key = value }}), got {value!r}")
    out = {k: v for k, v in value.items() if v is not None}
    if valid is not None:
        unknown = [k for k in out if k not in valid]
        if unknown:
            listing = ", ".join(map(repr, unknown))
            raise ConfigError(f"unknown key(s) {listing} in {key}; valid: {', '.join(valid)}")
    missing = [k for k in required if k not in out]
    if missing:
        raise ConfigError(f"{key} needs {', '.join(missing)}")
    return out


def vector(value: Any, key: str, low: float | None = None, high: float | None = None) -> tuple[float, ...]:
    """A scalar (kept as one entry, broadcast later) or a list of numbers, each in ``[low, high]``."""
    if isinstance(value, list | tuple):
        return validate.numbers(value, key, low=low, high=high)
    return (validate.number(value, key, low=low, high=high),)


def broadcast(values: tuple[float, ...], key: str, names: tuple[str, ...], plant: str) -> np.ndarray:
    """``values`` (one entry, or one per component) as an array of shape (len(names),).

    Raises
    ------
    ConfigError
        If ``values`` has neither one entry nor one per component of the plant ``plant``.
    """
    if len(values) not in (1, len(names)):
        raise ConfigError(
            f"{key} has {len(values)} entries; plant {plant!r} has {len(names)} "
            f"({', '.join(names)}): give one value for all or one per component"
        )
    return np.broadcast_to(np.asarray(values, dtype=float), (len(names),)).copy()
