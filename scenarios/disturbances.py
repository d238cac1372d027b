"""The random inputs of one episode (:class:`Disturbances`), drawn before it starts.

They sit below ``controllers`` with the scenarios that draw them (:mod:`scenarios.episodes`): the
closed-loop harness (:func:`bench.core.harness.simulate`, which re-exports them) and the TD3 trainers,
training under a scenario, apply them with the same arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plants import Plant

__all__ = ["NO_DISTURBANCES", "Disturbances"]


@dataclass(frozen=True)
class Disturbances:
    """The random inputs of one episode, drawn before it starts; ``None`` turns a part off.

    Per sample ``k``, the controller is given ``x_meas = x + (noise_abs + noise_rel |x|) * noise_z[k]``
    (element-wise, ``x`` the true state), the plant receives ``u + load[k]`` where ``u`` is the
    saturated command, and ``process[k]`` is added to the state after the update.
    """

    noise_z: np.ndarray | None = None
    """Standard-normal draws of the measurement noise, shape (steps, n_x)."""
    noise_abs: np.ndarray | None = None
    """Absolute standard deviation of the measurement noise per state, shape (n_x,) (state units)."""
    noise_rel: np.ndarray | None = None
    """Standard deviation per state as a fraction of the true ``|x_k|``, shape (n_x,)."""
    load: np.ndarray | None = None
    """Input disturbance added after the saturation, shape (steps, n_u) (input units)."""
    process: np.ndarray | None = None
    """Process noise added to the state after each update, shape (steps, n_x) (state units)."""

    def check(self, plant: Plant, steps: int) -> None:
        """Refuse arrays of the wrong shape or with non-finite entries for ``plant`` and ``steps``."""
        shapes = {
            "noise_z": (steps, plant.n_x),
            "noise_abs": (plant.n_x,),
            "noise_rel": (plant.n_x,),
            "load": (steps, plant.n_u),
            "process": (steps, plant.n_x),
        }
        for name, shape in shapes.items():
            value = getattr(self, name)
            if value is None:
                continue
            if np.shape(value) != shape:
                raise ValueError(f"Disturbances.{name} must have shape {shape}, got {np.shape(value)}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"Disturbances.{name} holds non-finite values")
        if self.noise_z is not None and self.noise_abs is None and self.noise_rel is None:
            raise ValueError("Disturbances.noise_z needs noise_abs or noise_rel (its standard deviations)")

    def measured(self, x: np.ndarray, k: int) -> np.ndarray:
        """The state the controller is given at sample ``k`` for the true state ``x`` (n_x,)."""
        if self.noise_z is None:
            return x
        std = np.zeros_like(x)
        if self.noise_abs is not None:
            std = std + self.noise_abs
        if self.noise_rel is not None:
            std = std + self.noise_rel * np.abs(x)
        return x + std * self.noise_z[k]


NO_DISTURBANCES = Disturbances()
"""An episode without noise or loads: the harness's arithmetic is then exactly the undisturbed loop's."""
