"""Controllers behind one interface: pole placement, LQR, MPC (and, later, the learned TD3 agent)."""

from controllers.base import STATUS_OK, Controller, Feedforward, Specification
from controllers.registry import (
    CONTROLLERS,
    ControllerEntry,
    get_controller,
    list_controllers,
    make_controller,
)
from controllers.settings import LQRSettings, MPCSettings, PlaceSettings

__all__ = [
    "CONTROLLERS",
    "STATUS_OK",
    "Controller",
    "ControllerEntry",
    "Feedforward",
    "LQRSettings",
    "MPCSettings",
    "PlaceSettings",
    "Specification",
    "get_controller",
    "list_controllers",
    "make_controller",
]
