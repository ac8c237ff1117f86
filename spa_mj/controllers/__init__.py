"""Controllers: one object serves both engines (see :mod:`.base`).

Each module defines a controller, its config dataclass and its factory, and
registers them in :data:`CONTROLLERS` (``controller.kind`` -> config,
factory). Adding a controller is one new module ending in
``CONTROLLERS.register(kind, Config, factory)``, imported here (or by the
user before the scenario is loaded).
"""

from .base import CONTROLLERS, Controller, ControllerConfig
from .spa import SPAConfig, SPAController  # registration order = the order kinds are listed
from .full_rbf import FullRBFConfig, FullRBFController
from .ideal import IdealConfig, IdealController
from .lqr import LQRConfig, LQRController
from .network import NetworkConfig, RBFConfig
from .pid import PIDConfig, PIDController

__all__ = [
    "CONTROLLERS",
    "Controller",
    "ControllerConfig",
    "NetworkConfig",
    "RBFConfig",
    "SPAController",
    "SPAConfig",
    "FullRBFController",
    "FullRBFConfig",
    "IdealController",
    "IdealConfig",
    "LQRController",
    "LQRConfig",
    "PIDController",
    "PIDConfig",
]
