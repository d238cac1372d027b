"""Gymnasium's Pendulum-v1 dynamics (the paper's eq. 11), with ``theta = 0`` upright.

``theta'' = 3 g / (2 l) sin(theta) + 3 u / (m l^2)``. The discrete update is Gymnasium's own
semi-implicit rule, not forward Euler: the velocity is updated and clipped to ``|theta'| <= 8``
first, and the angle then advances with the new velocity. The angle is not wrapped in the state
(as in Gymnasium); tracking errors are wrapped to the shortest signed angle.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from plants.base import Components, Plant
from plants.ops import Ops
from plants.ranges import positive


def rhs(x: Components, u: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """Continuous dynamics (without the velocity clip, which belongs to the discrete rule)."""
    g, m, length = p["g"], p["m"], p["l"]
    return [x[1], 3 * g / (2 * length) * ops.sin(x[0]) + 3.0 / (m * length**2) * u[0]]


def update(x: Components, u: Components, p: Mapping[str, float], dt: float, ops: Ops) -> Sequence[Any]:
    """Gymnasium's step: ``w <- clip(w + dt w', -8, 8)``, then ``theta <- theta + dt w``."""
    w = ops.clip(x[1] + dt * rhs(x, u, p, ops)[1], -p["max_speed"], p["max_speed"])
    return [x[0] + dt * w, w]


def output(x: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """``y = theta``."""
    return [x[0]]


RANGES = {
    "g": positive("gravity (m/s^2)"),
    "m": positive("mass (kg)"),
    "l": positive("length (m)"),
    "max_speed": positive("velocity clip (rad/s): max_speed <= 0 holds the pendulum still"),
}
"""Where Pendulum-v1's physics holds."""


def make() -> Plant:
    """Pendulum-v1 (g = 10, m = 1, l = 1, |u| <= 2), tested from 0 (upright) to pi (hanging)."""
    return Plant(
        name="pendulum",
        rhs=rhs,
        output_map=output,
        state_names=("theta", "theta_dot"),
        input_names=("torque",),
        output_names=("theta",),
        u_low=(-2.0,),
        u_high=(2.0,),
        x0=(0.0, 0.0),
        y_ref=(math.pi,),
        params={"g": 10.0, "m": 1.0, "l": 1.0, "max_speed": 8.0},
        ranges=RANGES,
        update_rule=update,
        angle_outputs=(True,),
        angle_states=(True, False),
        description="Gymnasium Pendulum-v1 dynamics, theta=0 upright (paper eq. 11)",
    )
