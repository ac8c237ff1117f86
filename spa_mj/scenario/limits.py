"""Work limits a scenario may ask for, checked before anything runs.

Each limit bounds the work or memory of one run so that no value in range
can make a run hang or exhaust memory; docs/scenario.md lists them.
"""

from __future__ import annotations

import math
from types import MappingProxyType

from spa_mj.model.rbf import MAX_NODES
from spa_mj.infra.tomlfile import MAX_BYTES, MAX_DEPTH

__all__ = ["LIMITS", "LIMIT_DOCS", "whole_multiple"]

_TABLE = {
    "t_final": (1e5, "s", "longest sim.t_final"),
    "record_points": (2e6, "", "record points sim.t_final / sim.record_dt"),
    "mujoco_steps": (2e9, "", "MuJoCo steps sim.t_final / sim.timestep (checked when sim.engine = \"mujoco\")"),
    "analytic_evaluations": (1e5, "", "right-hand-side evaluations of one analytic run, plus analytic_evaluations_per_point per record point (checked during the run: a run past it stops as unresolved)"),
    "analytic_evaluations_per_point": (400, "", "right-hand-side evaluations per record point added to analytic_evaluations, at sim.rtol >= 1e-8 (times (1e-8 / rtol)^(1/5) below)"),
    "noise_samples": (1e7, "", "noise samples sim.t_final / disturbance.dt, and sensor noise samples sim.t_final / (sim.record_dt or, sampled, sim.control_period)"),
    "cycles": (1e4, "", "periods of the reference and of the disturbance in the run, frequency × sim.t_final / 2π"),
    "rbf_nodes": (MAX_NODES, "", "entries of controller.rbf.centers (and of a width list)"),
    "file_bytes": (MAX_BYTES, "bytes", "size of a scenario file"),
    "nesting_depth": (MAX_DEPTH, "", "nesting of tables and arrays in a TOML file or --set value"),
}

#: name -> the limit (a number; read-only).
LIMITS = MappingProxyType({name: value for name, (value, _, _) in _TABLE.items()})
#: name -> (unit, what is limited), for the documentation.
LIMIT_DOCS = MappingProxyType({name: (unit, doc) for name, (_, unit, doc) in _TABLE.items()})


def whole_multiple(a: float, b: float) -> int | None:
    """``a / b`` when it is a whole number >= 1 (to 1e-9 relative), else None.

    The one test of "divides into whole steps" (the record grid in a run, the
    MuJoCo step in the record interval, the horizon and the control period).
    """
    q = a / b
    if not math.isfinite(q):
        return None
    n = round(q)
    return n if n >= 1 and abs(n * b - a) <= 1e-9 * max(abs(a), b) else None
