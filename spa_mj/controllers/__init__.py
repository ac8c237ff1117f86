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

from spa_mj.controllers.base import Controller, ControllerConfig
from spa_mj.controllers.registry import CONTROLLERS
from spa_mj.controllers.spa import SPAConfig, SPAController  # registration order = the order kinds are listed
from spa_mj.controllers.full_rbf import FullRBFConfig, FullRBFController
from spa_mj.controllers.ideal import IdealConfig, IdealController
from spa_mj.controllers.lqr import LQRConfig, LQRController
from spa_mj.controllers.network import NetworkConfig, RBFConfig
from spa_mj.controllers.pid import PIDConfig, PIDController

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
