"""One closed-loop run: sections, loading with strict validation, TOML writing.

Every key is optional and defaults to the paper's value; an unknown key, a
key of another kind, a wrong type, an out-of-range value or a work limit
raises :class:`ScenarioError`, whose one-line message names the file (or
``--set KEY``) and the dotted key. docs/scenario.md lists every key; it is
generated from the field declarations by ``spa-mj docs`` (:mod:`spa_mj.docgen`).
"""

from __future__ import annotations

from ..controllers import CONTROLLERS, ControllerConfig, RBFConfig
from ..errors import ScenarioError
from ..signals import DISTURBANCES, DisturbanceConfig
from .limits import LIMIT_DOCS, LIMITS
from .load import apply_overrides, check_scenario, load_scenario, parse_override, scenario_from_dict
from .sections import PARAM_NAMES, SECTIONS, PlantConfig, ReferenceConfig, Scenario, SimConfig
from .write import to_toml

__all__ = [
    "ScenarioError",
    "Scenario",
    "PlantConfig",
    "ReferenceConfig",
    "SimConfig",
    "ControllerConfig",
    "RBFConfig",
    "DisturbanceConfig",
    "CONTROLLERS",
    "DISTURBANCES",
    "SECTIONS",
    "PARAM_NAMES",
    "LIMITS",
    "LIMIT_DOCS",
    "load_scenario",
    "scenario_from_dict",
    "apply_overrides",
    "parse_override",
    "check_scenario",
    "to_toml",
]
