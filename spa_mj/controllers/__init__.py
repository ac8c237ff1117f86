"""Controllers: one object serves both engines (see :mod:`.base`)."""

from .base import Controller
from .full_rbf import FullRBFController
from .ideal import IdealController
from .lqr import LQRController
from .pid import PIDController
from .spa import SPAController

#: ``controller.kind`` -> class.
REGISTRY = {
    "spa": SPAController,
    "full_rbf": FullRBFController,
    "ideal": IdealController,
    "lqr": LQRController,
    "pid": PIDController,
}

__all__ = [
    "Controller",
    "SPAController",
    "FullRBFController",
    "IdealController",
    "LQRController",
    "PIDController",
    "REGISTRY",
]
