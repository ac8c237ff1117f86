"""One closed-loop run: sections, loading with strict validation, TOML writing.

Every key is optional and defaults to the paper's value; an unknown key, a
key of another kind, a wrong type, an out-of-range value or a work limit
raises :class:`ScenarioError`, whose one-line message names the file (or
``--set KEY``) and the dotted key. docs/scenario.md lists every key; it is
generated from the field declarations by ``spa-mj docs`` (:mod:`spa_mj.docgen`).
"""

from __future__ import annotations

from spa_mj.controllers import CONTROLLERS, ControllerConfig, RBFConfig
from spa_mj.infra.errors import ScenarioError
from spa_mj.model.signals import DISTURBANCES, DisturbanceConfig
from spa_mj.scenario.limits import LIMIT_DOCS, LIMITS
from spa_mj.scenario.load import apply_overrides, check_scenario, load_scenario, parse_override, scenario_from_dict
from spa_mj.scenario.sections import (
    PARAM_NAMES,
    SECTIONS,
    PlantConfig,
    ReferenceConfig,
    Scenario,
    SimConfig,
    tracking_bound,
)
from spa_mj.scenario.write import to_toml

__all__ = [
    "ScenarioError",
    "Scenario",
    "PlantConfig",
    "ReferenceConfig",
    "SimConfig",
    "tracking_bound",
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
