"""Engines: integrate a closed loop and return a :class:`~spa_mj.record.Record`.

``analytic`` integrates the ODE of CONTROL.md §1 with SciPy; ``mujoco`` runs
models/cmd.xml with the controller in actuator callbacks. Both take an
:class:`~spa_mj.assemble.Assembly` and call the same controller object.
"""

from __future__ import annotations

__all__ = ["simulate", "EngineError"]


class EngineError(RuntimeError):
    """An engine could not run a (valid) scenario."""


def simulate(assembly):
    """Run ``assembly`` on the engine its scenario names (``sim.engine``)."""
    engine = assembly.scenario.sim.engine
    if engine == "analytic":
        from .analytic import simulate as run
    elif engine == "mujoco":
        from .mujoco import simulate as run
    else:  # validated by the scenario; kept for direct callers
        raise EngineError(f"unknown engine {engine!r}")
    return run(assembly)
