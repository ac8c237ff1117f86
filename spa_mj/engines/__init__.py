"""Engines: integrate a closed loop and return a :class:`~spa_mj.engines.record.Record`.

``analytic`` integrates the ODE of docs/equations.md §1 with SciPy;
``mujoco`` runs models/cmd.xml with the controller in actuator callbacks.
Both take an :class:`~spa_mj.run.assemble.Assembly`, call the same controller
object and end every run under the same outcome contract
(:mod:`spa_mj.engines.outcome`). docs/engines.md describes them.

What an engine cannot run is refused before anything runs, after assembly,
by :func:`spa_mj.run.pipeline.validate` asking
:func:`spa_mj.engines.support.unsupported` (a valid scenario that names the
wrong engine for it), raising :class:`~spa_mj.scenario.ScenarioError` with
one line; each engine's ``simulate`` asks about itself again.
"""

from __future__ import annotations

from spa_mj.engines.support import EngineError, max_mujoco_steps, require_supported, unsupported

__all__ = ["simulate", "require_supported", "unsupported", "EngineError", "max_mujoco_steps"]


def simulate(assembly):
    """Run ``assembly`` on the engine ``assembly.sim.engine`` names.

    Raises
    ------
    ScenarioError
        The engine cannot run it (:func:`require_supported`).
    """
    require_supported(assembly)
    if assembly.sim.engine == "analytic":
        from spa_mj.engines.analytic import simulate as run
    else:
        from spa_mj.engines.mujoco import simulate as run
    return run(assembly)
