"""What identifies a trained agent: its configuration's hash, and the parts a run must share with it.

Light to import (no torch): the configuration of an agent (:mod:`controllers.td3.agent`) is hashed
with :func:`config_hash`, and the model store (:mod:`controllers.td3.store`) states differences with
the helpers here.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

PLANT_IDENTITY = ("name", "params", "dt", "u_low", "u_high", "update")
"""Fields of ``Plant.describe()`` a run's plant must share with the training plant. The initial
state and the reference (``x0``, ``y_ref``) are not among them: they are the episode condition a run
tests the agent under, not what the agent learned to control."""
TRAINING_FIELDS = ("seed", "trainer", "total_steps", "threads")
"""Fields of a configuration that vary between the agents of one design (its seeds, trainers,
lengths and thread counts); the rest is the design (:func:`design_of`)."""
SHOWN = 8
"""Differences listed in a message (the rest are counted)."""
_ABSENT = "(absent)"


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a training configuration (sorted keys, no whitespace)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def design_of(config: dict[str, Any]) -> dict[str, Any]:
    """The design of a configuration (:meth:`~controllers.td3.agent.AgentConfig.to_dict`'s form):
    everything but :data:`TRAINING_FIELDS`. The agents under one design name share it."""
    return {k: v for k, v in config.items() if k not in TRAINING_FIELDS}


def show(value: Any) -> str:
    """A configuration value as a message shows it (``5``, ``0.05``, ``[-1, 1]``)."""
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, int | float):
        return f"{value:g}"
    if isinstance(value, list):
        return "[" + ", ".join(show(v) for v in value) + "]"
    return str(value)


def flat(data: Any, prefix: str = "") -> dict[str, Any]:
    """A nested configuration as ``{"plant.params.a": 2.0, ...}`` (lists are leaves)."""
    if not isinstance(data, dict):
        return {prefix: data}
    out: dict[str, Any] = {}
    for name, value in data.items():
        out.update(flat(value, f"{prefix}.{name}" if prefix else str(name)))
    return out


def differences(ours: Any, theirs: Any) -> list[tuple[str, Any, Any]]:
    """``(dotted key, ours, theirs)`` for every leaf where two configurations differ."""
    a, b = flat(ours), flat(theirs)
    keys = sorted(set(a) | set(b))
    return [(k, a.get(k, _ABSENT), b.get(k, _ABSENT)) for k in keys if a.get(k, _ABSENT) != b.get(k, _ABSENT)]


def listed(items: list[str]) -> str:
    """The first :data:`SHOWN` items, comma-separated, and how many more."""
    more = f" and {len(items) - SHOWN} more" if len(items) > SHOWN else ""
    return ", ".join(items[:SHOWN]) + more


def plant_override_words(found: list[tuple[str, Any, Any]]) -> list[str]:
    """The ``plant.<field>=<value>`` assignments (``--set``'s values) that make a run's plant the
    training plant, for the fields a run can set (``name`` and ``update`` it cannot)."""
    settable = [
        (k.removeprefix("params."), a) for k, a, _ in found if k not in ("name", "update") and a != _ABSENT
    ]
    return [f"plant.{k}={show(a).strip('[]').replace(' ', '')}" for k, a in settable]


def plant_overrides(found: list[tuple[str, Any, Any]]) -> str:
    """:func:`plant_override_words` as ``--set`` options of a command line."""
    return " ".join(f"--set {word}" for word in plant_override_words(found))
