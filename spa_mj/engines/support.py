"""What each engine can run, and the engines' own error.

:func:`unsupported` is asked by the run pipeline after assembly
(:mod:`spa_mj.run.pipeline`) and by each engine's ``simulate`` about itself.
"""

from __future__ import annotations

from spa_mj.scenario.limits import whole_multiple

__all__ = ["EngineError", "max_mujoco_steps", "unsupported", "require_supported"]


class EngineError(RuntimeError):
    """An engine could not run a (valid, supported) scenario."""


def max_mujoco_steps() -> float:
    """The most ``mj_step`` calls one MuJoCo run may ask for, ``t_final / timestep``.

    The scenario's documented work limit ``LIMITS["mujoco_steps"]``
    (docs/scenario.md), one source for validation and engine.
    """
    from spa_mj.scenario import LIMITS

    return float(LIMITS["mujoco_steps"])


def unsupported(plant, sim, engine: str | None = None) -> str | None:
    """Why the engine cannot run this plant and these settings, or None.

    Parameters
    ----------
    plant : Plant
    sim : SimConfig
    engine : {"analytic", "mujoco"}, optional
        The engine to ask about; default ``sim.engine``.

    The rules: the analytic engine runs continuous control only; on MuJoCo, ``sim.timestep`` must divide
    ``sim.record_dt`` and ``sim.t_final`` into whole steps, in sampled mode
    also ``sim.control_period``, and ``t_final / timestep`` may not exceed
    :func:`max_mujoco_steps`.
    """
    engine = sim.engine if engine is None else engine
    if engine == "analytic":
        if sim.control_mode != "continuous":
            return f"sim.control_mode = '{sim.control_mode}' needs sim.engine = 'mujoco'"
        return None
    if engine == "mujoco":
        h = float(sim.timestep)
        if whole_multiple(sim.record_dt, h) is None:
            return f"sim.timestep = {h:g} must divide sim.record_dt = {sim.record_dt:g} into whole steps (mujoco engine)"
        steps = whole_multiple(sim.t_final, h)
        if steps is None:
            return f"sim.timestep = {h:g} must divide sim.t_final = {sim.t_final:g} into whole steps (mujoco engine)"
        if steps > max_mujoco_steps():
            return (f"sim.t_final / sim.timestep = {steps:.3g} MuJoCo steps exceeds the limit of "
                    f"{max_mujoco_steps():.3g} (mujoco engine)")
        if sim.control_mode == "sampled" and whole_multiple(sim.control_period, h) is None:
            return (f"sim.control_period = {sim.control_period:g} must be a whole number of "
                    f"sim.timestep = {h:g} (mujoco engine)")
        return None
    return f"sim.engine = {engine!r} is not an engine (analytic, mujoco)"


def _refuse(problem: str, where: str | None) -> None:
    from spa_mj.scenario import ScenarioError

    raise ScenarioError(f"{where}: {problem}" if where else problem)


def require_supported(assembly, engine: str | None = None) -> None:
    """Refuse what an assembly's engine cannot run (``assembly.plant``, ``assembly.sim``), in one line.

    ``engine`` is the engine that will run it (default ``assembly.sim.engine``):
    each engine's own ``simulate`` asks about itself.
    """
    problem = unsupported(assembly.plant, assembly.sim, engine)
    if problem is not None:
        _refuse(problem, getattr(assembly.scenario, "source", None))
