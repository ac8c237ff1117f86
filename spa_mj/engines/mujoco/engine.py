"""The MuJoCo engine's entry point: build the model, own the callbacks, run a loop, finish the record."""

from __future__ import annotations

import time

import mujoco
import numpy as np

from ...record import Record, record_grid
from .. import require_supported
from ..outcome import FP_RAISE, Tape, finish
from .callbacks import callbacks, log_text
from .loops import RunState, run_continuous, run_sampled, warning_counts
from .model import build_spec, compile_spec, set_state
from .pycallbacks import PythonCallbacks

__all__ = ["simulate"]


def simulate(assembly, callback_set=PythonCallbacks) -> Record:
    """Run ``assembly`` on models/cmd.xml; return a :class:`~spa_mj.record.Record`.

    Parameters
    ----------
    assembly : Assembly
        Read: ``plant``, ``sim``, ``controller``, ``disturbance``, ``x0``.
    callback_set : callable (m, d, assembly, sampled) -> callback set
        What computes the torque inside MuJoCo (the protocol is in
        :mod:`spa_mj.engines.mujoco.pycallbacks`); default the Python one.
        If it has an attribute ``prepare_spec(spec, assembly, sampled)``, that
        is called on the MjSpec before compiling (e.g. to size
        ``spec.nuserdata`` for a native set's parameters).

    Returns
    -------
    Record
        On ``record_grid(sim.t_final, sim.record_dt)``, under the outcome
        contract of :mod:`spa_mj.engines.outcome` (checked at every grid point
        from ``t = 0``; a MuJoCo warning found at a grid point is a divergence
        too). ``steps`` counts ``mj_step`` calls. ``extra``:
        ``model_xml`` (the compiled model's MJCF: the exact physics of the
        run), ``mujoco_warnings`` (MuJoCo's nonzero warning counters, name ->
        count), ``mujoco_log`` (the text MuJoCo would have written to
        ``MUJOCO_LOG.TXT``, ``""`` when it warned of nothing; nothing is
        written to the current directory), ``integrator``, ``timestep``,
        ``control_mode`` and, in sampled mode, ``control_period``.

    Raises
    ------
    ScenarioError
        The timestep does not divide ``record_dt`` / ``t_final`` /
        ``control_period``, or too many steps
        (:func:`spa_mj.engines.check_supported`).
    CallbacksBusyError
        Another MuJoCo run is active in this process.
    EngineError
        MuJoCo cannot compile the model for this plant.
    """
    require_supported(assembly, "mujoco")
    sim = assembly.sim
    ctrl = assembly.controller
    sampled = sim.control_mode == "sampled"
    h = float(sim.timestep)
    n_z = int(ctrl.n_z)
    n_act = 0 if sampled else n_z
    n_ctrl = int(round(sim.control_period / h)) if sampled else 0
    grid = record_grid(sim.t_final, sim.record_dt)
    tape = Tape(grid, n_z, sim.divergence_bound, with_u=sampled)
    z0 = np.asarray(ctrl.initial_state(), dtype=float).reshape(n_z)
    xml = {}

    def build():
        spec = build_spec(assembly.plant, sim, n_act, assembly.disturbance.on)
        prepare = getattr(callback_set, "prepare_spec", None)
        if prepare is not None:
            prepare(spec, assembly, sampled)
        m = compile_spec(spec)
        xml["model"] = spec.to_xml()
        d = mujoco.MjData(m)
        cbs = callback_set(m, d, assembly, sampled)
        return (m, d, cbs), cbs.hooks()

    wall0 = time.perf_counter()
    log: list[str] = []
    with callbacks(build, log) as (m, d, cbs):
        run = RunState(m, d, cbs, assembly, tape, sampled)
        set_state(m, d, assembly.x0)
        d.time = 0.0
        with np.errstate(**FP_RAISE):
            if sampled:
                run_sampled(run, z0, n_ctrl)
            else:
                run_continuous(run, z0)
        warns = warning_counts(d)
    wall = time.perf_counter() - wall0
    extra = {
        "model_xml": xml["model"],
        "mujoco_warnings": warns,
        "mujoco_log": log_text(log),
        "integrator": sim.integrator,
        "timestep": h,
        "control_mode": sim.control_mode,
    }
    if sampled:
        extra["control_period"] = n_ctrl * h
    return finish(assembly, "mujoco", tape, wall, extra)
