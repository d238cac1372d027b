"""Valid ranges of a plant's physical parameters, declared by each plant beside its dynamics.

A range says where the plant's physics holds (a decay rate, a natural frequency, a mass or a length
above 0, a damping ratio at or above 0). The dynamics can often still be evaluated outside it (a
negative time constant is an unstable plant, not a number error), so a :class:`~plants.Plant` does
not refuse such parameters itself: a robustness scenario does, where it draws a truth outside the
range without saying that the sign may change (:func:`scenarios.episodes.draw_episodes`).
"""

from __future__ import annotations

from dataclasses import dataclass

from common import validate

__all__ = ["ParameterRange", "nonnegative", "positive"]


@dataclass(frozen=True)
class ParameterRange:
    """The values of one parameter for which a plant's physics holds."""

    low: float | None = None
    """Lower bound, or None for none."""
    high: float | None = None
    """Upper bound, or None for none."""
    low_open: bool = False
    """Whether ``low`` itself is outside (``> low`` rather than ``>= low``)."""
    high_open: bool = False
    """Whether ``high`` itself is outside."""
    meaning: str = ""
    """What the parameter is and why the range holds, for messages (``"mass (kg)"``)."""

    def check(self, value: float, key: str) -> float:
        """``value`` if it lies in the range; the message of the one validator
        (:func:`common.validate.number`) names ``key``, the range and the value otherwise.

        Raises
        ------
        ConfigError
            If ``value`` is outside the range (or not finite).
        """
        return validate.number(
            value, key, low=self.low, high=self.high, low_open=self.low_open, high_open=self.high_open
        )


def positive(meaning: str) -> ParameterRange:
    """The range ``> 0`` (a rate, a frequency, a mass, a length)."""
    return ParameterRange(low=0.0, low_open=True, meaning=meaning)


def nonnegative(meaning: str) -> ParameterRange:
    """The range ``>= 0`` (a damping ratio: 0 is undamped, below 0 the oscillation grows)."""
    return ParameterRange(low=0.0, meaning=meaning)
