"""Controllers: one object serves both engines (see :mod:`.base`).

Each module defines a controller, its config dataclass and its factory, and
registers them in :data:`CONTROLLERS` (``controller.kind`` -> config,
factory). Adding a controller is one new module ending in
``CONTROLLERS.register(kind, Config, factory)`` and one line here, after the
shipped kinds' imports (or an import by the user before the scenario is
loaded); docs/extending.md walks through it::

    from .pd import PDConfig as PDConfig, PDController as PDController

The redundant aliases re-export the names, so the line needs no ``__all__``
entry for ``ruff`` (F401). Then ``spa-mj docs`` regenerates docs/scenario.md.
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
