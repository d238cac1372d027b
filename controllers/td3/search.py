"""TD3's search space: K and the reward weights of eq. (5), the parameters ``bench tune`` searches.

:data:`PARAMETERS` is the one definition of their ranges; :mod:`bench.tune.study` draws from it (its
module docstring says why each range is what it is), and :func:`search_space` declares the same
draws as the controller family's :class:`~controllers.search.SearchSpace`, whose overrides are the
fields of the agent's :class:`~controllers.td3.reward.RewardWeights` (a training configuration, not
settings of the stored agent's controller: target :data:`~controllers.search.TRAINING`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from controllers.base import DecayTarget
from controllers.search import TRAINING, LogUniform, SearchSpace
from plants import Plant

DIGITS = 4
"""Significant digits of a candidate's K and weights: finer than any training resolves, and short
enough that the ``--set K=...`` of a ``bench run`` or ``bench train`` command (printed with ``%g``)
gives back exactly the value trained with."""


@dataclass(frozen=True)
class Parameter:
    """One searched reward parameter: log-uniform in ``[low, high]``."""

    name: str
    low: float
    high: float
    off_below: float | None = None
    """A drawn value below this is the weight 0 (the off decade); ``None``: always the drawn value."""

    @property
    def distribution(self) -> LogUniform:
        """The parameter as a search-space distribution (values to :data:`DIGITS` digits)."""
        return LogUniform(self.low, self.high, off_below=self.off_below, digits=DIGITS)

    def effective(self, drawn: float) -> float:
        """The weight a drawn value stands for: 0 in the off decade, else the value to
        :data:`DIGITS` significant digits."""
        return self.distribution.value(drawn)


PARAMETERS: Mapping[str, Parameter] = {
    "K": Parameter("K", 0.01, 20.0),
    "lambda1": Parameter("lambda1", 1e-3, 10.0, off_below=1e-2),
    "lambda2": Parameter("lambda2", 1e-3, 1.0, off_below=1e-2),
    "w1": Parameter("w1", 0.01, 10.0),
    "w2": Parameter("w2", 1e-5, 0.1),
}
"""The searched parameters of eq. (5) and their ranges (see :mod:`bench.tune.study`)."""


def search_space(plant: Plant, spec: DecayTarget) -> SearchSpace:
    """K and the reward weights, drawn as ``bench tune`` draws them (:data:`PARAMETERS`, in order);
    the default point is the reward of the plant's default preset where the plant has one and its
    values are points of the space. ``spec`` is not used: K is searched."""
    from controllers.td3.presets import default_preset

    parameters = {name: p.distribution for name, p in PARAMETERS.items()}
    preset = default_preset(plant.name)
    default: dict[str, Any] | None = None
    if preset is not None:
        drawn = {name: dist.drawn(getattr(preset, name)) for name, dist in parameters.items()}
        default = None if any(v is None for v in drawn.values()) else drawn
    return SearchSpace(parameters, dict, default, target=TRAINING)
