"""The systems under control, behind one interface (:class:`Plant`).

>>> from plants import make_plant
>>> plant = make_plant("first_order")
>>> plant.step([1.0], plant.saturate([-5.0]))  # Euler step with the input clipped to |u| <= 1
array([0.75])
"""

from plants.analysis import Linearisation, equilibrium, linearise
from plants.base import (
    INTEGRATORS,
    ConfigError,
    Plant,
    SymbolicModel,
    euler,
    rk4,
    saturate,
    wrap_angle,
)
from plants.ranges import ParameterRange
from plants.registry import ENTRY_POINT_GROUP, list_plants, make_plant, register_plant, unregister_plant

__all__ = [
    "ENTRY_POINT_GROUP",
    "INTEGRATORS",
    "ConfigError",
    "Linearisation",
    "ParameterRange",
    "Plant",
    "SymbolicModel",
    "equilibrium",
    "euler",
    "linearise",
    "list_plants",
    "make_plant",
    "register_plant",
    "rk4",
    "saturate",
    "unregister_plant",
    "wrap_angle",
]
