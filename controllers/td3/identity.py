"""What identifies a trained agent: its configuration's hash, and the parts a run must share with it.

Light to import (no torch): the model store (:mod:`controllers.td3.store`) verifies stored agents
with these, and ``bench sweep`` computes the hash an agent trained now would carry.
"""

from __future__ import annotations

import hashlib
import json
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from controllers.td3.presets import Preset
    from plants import Plant

PLANT_IDENTITY = ("name", "params", "dt", "u_low", "u_high", "update")
"""Fields of ``Plant.describe()`` a run's plant must share with the training plant. The initial
state and the reference (``x0``, ``y_ref``) are not among them: they are the episode condition a run
tests the agent under, not what the agent learned to control."""
PRESET_IDENTITY = ("K", "lambda1", "lambda2", "w1", "w2")
"""Fields of the preset an agent must have been trained with: the observation's K and the reward."""
SHOWN = 8
"""Differences listed in a message (the rest are counted)."""
_ABSENT = "(absent)"


def config_hash(config: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON of a training configuration (sorted keys, no whitespace)."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def field(data: Any, *path: str) -> Any:
    """``data[path[0]][path[1]]...``, or ``None`` where a level is missing or not an object."""
    for name in path:
        data = data.get(name) if isinstance(data, dict) else None
    return data


def recorded_identity(meta: dict[str, Any]) -> dict[str, Any]:
    """The key fields (plant, preset, seed, trainer, steps) as the hashed configuration of ``meta``
    records them."""
    config = meta.get("config")
    return {
        "plant": field(config, "plant", "name"),
        "preset": field(config, "preset", "name"),
        "seed": field(config, "settings", "seed"),
        "trainer": field(config, "trainer"),
        "steps": field(config, "settings", "total_steps"),
    }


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


def plant_differences(config: dict[str, Any], plant: Plant) -> list[tuple[str, Any, Any]]:
    """Where the training plant of ``config`` and ``plant`` differ in :data:`PLANT_IDENTITY`:
    ``(field, trained, run)``, parameters as ``params.<name>``."""
    run = json.loads(json.dumps(plant.describe()))  # the types the metadata holds (lists, floats)
    trained = {k: field(config, "plant", k) for k in PLANT_IDENTITY}
    return differences(trained, {k: run.get(k) for k in PLANT_IDENTITY})


def preset_differences(config: dict[str, Any], preset: Preset) -> list[tuple[str, Any, Any]]:
    """Where the preset of ``config`` and ``preset`` differ in :data:`PRESET_IDENTITY`."""
    trained = {k: field(config, "preset", k) for k in PRESET_IDENTITY}
    return differences(trained, {k: getattr(preset, k) for k in PRESET_IDENTITY})


def plant_overrides(found: list[tuple[str, Any, Any]]) -> str:
    """The ``--set plant.<field>=<value>`` options that make a run's plant the training plant, for
    the fields a run can set (``name`` and ``update`` it cannot)."""
    settable = [
        (k.removeprefix("params."), a) for k, a, _ in found if k not in ("name", "update") and a != _ABSENT
    ]
    return " ".join(f"--set plant.{k}={show(a).strip('[]').replace(' ', '')}" for k, a in settable)
