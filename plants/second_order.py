"""The paper's underdamped second-order plant, eqs. (9)-(10): ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``.

State ``[y, y']``; with the defaults ``wn = 1``, ``zeta = 0.5`` this is ``1 / (s^2 + s + 1)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from plants.base import Components, Plant
from plants.ops import Ops
from plants.ranges import nonnegative, positive


def rhs(x: Components, u: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """``x1' = x2``, ``x2' = -wn^2 x1 - 2 zeta wn x2 + wn^2 u``."""
    wn, zeta = p["wn"], p["zeta"]
    return [x[1], -(wn**2) * x[0] - 2 * zeta * wn * x[1] + wn**2 * u[0]]


def output(x: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """``y = x1``."""
    return [x[0]]


RANGES = {
    "wn": positive("natural frequency (rad/s)"),
    "zeta": nonnegative("damping ratio: zeta < 0 is negative damping, an oscillation that grows"),
}
"""Where eqs. (9)-(10) describe a damped (or undamped) oscillator."""


def make() -> Plant:
    """The plant with the paper's parameters and test condition ([1, 0] to y_r = 0, |u| <= 1)."""
    return Plant(
        name="second_order",
        rhs=rhs,
        output_map=output,
        state_names=("y", "y_dot"),
        input_names=("u",),
        output_names=("y",),
        u_low=(-1.0,),
        u_high=(1.0,),
        x0=(1.0, 0.0),
        y_ref=(0.0,),
        params={"wn": 1.0, "zeta": 0.5},
        ranges=RANGES,
        description="wn^2/(s^2 + 2 zeta wn s + wn^2), wn=1, zeta=0.5 (paper eqs. 9-10)",
    )
