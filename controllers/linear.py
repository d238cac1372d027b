"""State feedback with reference feed-forward, shared by pole placement and LQR."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from controllers.base import STATUS_OK, Feedforward
from plants import Linearisation, Plant, equilibrium, linearise


def design_point(plant: Plant, *, discrete: bool) -> Linearisation:
    """Linearisation at the steady state of the plant's default reference (where the loop settles)."""
    x_ss, u_ss = equilibrium(plant)
    return linearise(plant, x_ss, u_ss, discrete=discrete)


class StateFeedback:
    """``u = u_ss(r) - K (x - x_ss(r))`` with a fixed gain ``K`` (n_u, n_x)."""

    def __init__(self, name: str, plant: Plant, gain: np.ndarray, design: Mapping[str, Any]) -> None:
        self.name = name
        self.status = STATUS_OK
        self.gain = np.atleast_2d(np.asarray(gain, dtype=float))
        self.design = {**design, "gain": self.gain.tolist()}
        self._ff = Feedforward(plant)

    def reset(self) -> None:
        """Stateless: nothing to forget."""

    def make_step(self, t: float, x: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Commanded input, shape (n_u,)."""
        x_ss, u_ss = self._ff.steady_state(r)
        return u_ss - self.gain @ self._ff.state_error(x, x_ss)
