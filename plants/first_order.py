"""The paper's first-order linear plant, eq. (6): ``x' = -a x + b u``, ``y = x``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from plants.base import Components, Plant
from plants.ops import Ops
from plants.ranges import positive


def rhs(x: Components, u: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """``x' = -a x + b u`` (a = 2, b = 3 in the paper)."""
    return [-p["a"] * x[0] + p["b"] * u[0]]


def output(x: Components, p: Mapping[str, float], ops: Ops) -> Sequence[Any]:
    """``y = x``."""
    return [x[0]]


RANGES = {
    "a": positive("decay rate (1/s): the time constant 1/a; a <= 0 is unstable or an integrator"),
    "b": positive("input gain: b <= 0 removes or reverses the input's effect"),
}
"""Where eq. (6)'s physics holds: a stable first-order lag driven in the sense of its input."""


def make() -> Plant:
    """The plant with the paper's parameters and test condition (x0 = 1 to y_r = 0, |u| <= 1)."""
    return Plant(
        name="first_order",
        rhs=rhs,
        output_map=output,
        state_names=("x",),
        input_names=("u",),
        output_names=("y",),
        u_low=(-1.0,),
        u_high=(1.0,),
        x0=(1.0,),
        y_ref=(0.0,),
        params={"a": 2.0, "b": 3.0},
        ranges=RANGES,
        description="x' = -2x + 3u, y = x (paper eq. 6)",
    )
