"""Controllers behind one interface: pole placement, LQR, LQR with integral action, MPC, PID and the
learned TD3 agent."""

from controllers.base import STATUS_OK, Controller, DecayTarget, Feedforward, Learned
from controllers.registry import (
    CLASSICAL,
    CONTROLLERS,
    ENTRY_POINT_GROUP,
    ControllerEntry,
    get_controller,
    list_controllers,
    make_controller,
    register_controller,
    unregister_controller,
)
from controllers.settings import (
    LQISettings,
    LQRSettings,
    MPCSettings,
    PIDSettings,
    PlaceSettings,
    TD3Settings,
)

__all__ = [
    "CLASSICAL",
    "CONTROLLERS",
    "ENTRY_POINT_GROUP",
    "STATUS_OK",
    "Controller",
    "ControllerEntry",
    "DecayTarget",
    "Feedforward",
    "LQISettings",
    "LQRSettings",
    "Learned",
    "MPCSettings",
    "PIDSettings",
    "PlaceSettings",
    "TD3Settings",
    "get_controller",
    "list_controllers",
    "make_controller",
    "register_controller",
    "unregister_controller",
]
