"""The paper's reward settings as named presets, ``table1-1`` ... ``table3-6``.

Each entry of Tables I-III becomes a :class:`Preset`: the plant, the reward-shaping parameters
``(K, lambda1, lambda2, w1, w2)`` of eq. (5), the training and test conditions the paper states, and
the metrics it published. The figures are copied into ``paper_tables.csv`` beside this module (from
the paper's tables as data); nothing outside the package is read at run time.

Light to import (no gymnasium, no torch): ``bench list`` reads it.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from types import MappingProxyType

from plants import ConfigError

_ROMAN = {"I": 1, "II": 2, "III": 3}

_CONDITIONS: Mapping[str, tuple[int, int, bool]] = MappingProxyType(
    {
        # plant: (training episodes, steps per episode, random initial state each episode)
        "first_order": (150, 1000, False),
        "second_order": (150, 1000, False),
        "pendulum": (1000, 200, True),
    }
)

DEFAULT_PRESETS: Mapping[str, str] = MappingProxyType(
    {"first_order": "table1-1", "second_order": "table2-2", "pendulum": "table3-3"}
)
"""The preset a plant uses when none is named (the entries whose policies ship with the project)."""

PUBLISHED_COLUMNS = {"Tr_s": "Tr", "Ts_s": "Ts", "O_pct": "O", "SSE_pct": "SSE", "CE": "CE"}
"""Columns of the paper's tables and the metric names they correspond to here."""


@dataclass(frozen=True)
class Preset:
    """One entry of the paper's Tables I-III."""

    name: str
    """``table<T>-<entry>``, e.g. ``table1-3``."""
    table: str
    """The paper's table, ``"I"``, ``"II"`` or ``"III"``."""
    entry: int
    """Row number in that table."""
    plant: str
    """Plant the entry was trained and tested on."""
    K: float
    """Desired error-decay rate of ``e' + K e = 0`` (1/s)."""
    lambda1: float
    """Weight of ``e^2`` in eq. (5)."""
    lambda2: float
    """Weight of ``e'^2`` in eq. (5)."""
    w1: float
    """Weight of ``|m|`` in eq. (5)."""
    w2: float
    """Weight of ``u^2`` in eq. (5)."""
    episodes: int
    """Training episodes (the paper: 150 on the linear plants, 1000 on the pendulum)."""
    episode_steps: int
    """Steps per training episode (1000 on the linear plants, 200 on the pendulum); also the test
    horizon here, since the paper does not state one."""
    random_init: bool
    """Whether each training episode starts from a random state (the pendulum) or from the test
    condition (the linear plants)."""
    published: Mapping[str, float]
    """The paper's test metrics by our names (``Tr``, ``Ts`` in s, ``O``, ``SSE`` in %, ``CE`` in
    the paper's unstated unit); a metric the paper does not give is absent."""

    @property
    def total_steps(self) -> int:
        """Environment steps of a full training run."""
        return self.episodes * self.episode_steps


def _cell(value: str) -> float | None:
    return float(value) if value.strip() else None


def _parse(row: Mapping[str, str]) -> Preset:
    plant = row["plant"]
    episodes, steps, random_init = _CONDITIONS[plant]
    published = {ours: _cell(row[col]) for col, ours in PUBLISHED_COLUMNS.items()}
    return Preset(
        name=f"table{_ROMAN[row['table']]}-{int(row['entry'])}",
        table=row["table"],
        entry=int(row["entry"]),
        plant=plant,
        K=float(row["K"]),
        lambda1=float(row["lambda1"]),
        lambda2=float(row["lambda2"]),
        w1=float(row["w1"]),
        w2=float(row["w2"]),
        episodes=episodes,
        episode_steps=steps,
        random_init=random_init,
        published=MappingProxyType(
            {k: v for k, v in published.items() if v is not None and math.isfinite(v)}
        ),
    )


@cache
def presets() -> Mapping[str, Preset]:
    """Every preset by name, in table order."""
    text = resources.files("controllers.td3").joinpath("paper_tables.csv").read_text()
    return MappingProxyType({p.name: p for p in map(_parse, csv.DictReader(text.splitlines()))})


def list_presets(plant: str | None = None) -> list[str]:
    """Preset names, all or those of one plant."""
    return [n for n, p in presets().items() if plant is None or p.plant == plant]


def get_preset(name: str, plant: str | None = None) -> Preset:
    """The preset ``name``; with ``plant``, also check that it belongs to that plant.

    Raises
    ------
    ConfigError
        For an unknown name (listing the valid ones) or a preset of another plant.
    """
    try:
        preset = presets()[name]
    except KeyError:
        raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(presets())}") from None
    if plant is not None and preset.plant != plant:
        valid = ", ".join(list_presets(plant)) or "(none)"
        raise ConfigError(
            f"preset {name!r} is for plant {preset.plant!r}, not {plant!r}; for {plant}: {valid}"
        )
    return preset


def default_preset(plant: str) -> Preset | None:
    """The preset a plant uses when none is named, or ``None`` for a plant without one."""
    name = DEFAULT_PRESETS.get(plant)
    return None if name is None else presets()[name]
