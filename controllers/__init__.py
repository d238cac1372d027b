"""Controllers behind one interface: pole placement, LQR, MPC and the learned TD3 agent."""

from controllers.base import STATUS_OK, Controller, Feedforward, Learned, Specification
from controllers.registry import (
    CONTROLLERS,
    ControllerEntry,
    get_controller,
    list_controllers,
    make_controller,
)
from controllers.settings import LQRSettings, MPCSettings, PlaceSettings, TD3Settings

__all__ = [
    "CONTROLLERS",
    "STATUS_OK",
    "Controller",
    "ControllerEntry",
    "Feedforward",
    "LQRSettings",
    "Learned",
    "MPCSettings",
    "PlaceSettings",
    "Specification",
    "TD3Settings",
    "get_controller",
    "list_controllers",
    "make_controller",
]
