"""The MuJoCo engine's entry point: choose the callbacks, build the model, own the hooks, run a loop.

:func:`simulate` is :func:`build_point` (model, data, callback set: the
setup) inside :func:`~spa_mj.engines.mujoco.callbacks.callbacks` (the
process-global hooks), then :func:`run_point` (the stepping loop and the
record). A batch (:mod:`.batch`) calls the same two functions for each of
its points, so a point run in a batch is the same computation as the point
run alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import mujoco
import numpy as np

from spa_mj.engines.record import Record, record_grid
from spa_mj.engines.support import require_supported
from spa_mj.engines.outcome import FP_RAISE, Tape, finish
from spa_mj.engines.mujoco.callbacks import callbacks, log_text
from spa_mj.engines.mujoco.loops import RunState, continuous_plan, sampled_plan, step_serially, warning_counts
from spa_mj.engines.mujoco.model import build_spec, compile_spec, set_state
from spa_mj.engines.mujoco.natcallbacks import NativeCallbacks, choose, native_module
from spa_mj.engines.mujoco.pycallbacks import PythonCallbacks

__all__ = ["simulate", "Point", "build_point", "run_point", "start_point", "end_point"]


def simulate(assembly, callback_set=None, *, hold=None) -> Record:
    """Run ``assembly`` on models/cmd.xml; return a :class:`~spa_mj.engines.record.Record`.

    Parameters
    ----------
    assembly : Assembly
        Read: ``plant``, ``sim``, ``controller``, ``disturbance``, ``x0``.
        ``sim.callbacks`` chooses what computes the torque inside MuJoCo:
        ``"native"`` (:class:`~spa_mj.engines.mujoco.natcallbacks.NativeCallbacks`,
        compiled; falls back to Python when the controller or disturbance
        has no compiled kernel or the mjData offsets do not verify) or
        ``"python"`` (:class:`~spa_mj.engines.mujoco.pycallbacks.PythonCallbacks`).
    callback_set : callable (m, d, assembly, sampled) -> callback set, optional
        An explicit callback-set factory (the protocol is in
        :mod:`spa_mj.engines.mujoco.pycallbacks`), overriding ``sim.callbacks``.
        If it has an attribute ``prepare_spec(spec, assembly, sampled)``, that
        is called on the MjSpec before compiling.
    hold : CallbacksHold, optional
        A batch's lock on the hooks (:func:`~.callbacks.hold_callbacks`): the
        run installs its hooks under it instead of taking the lock itself.

    Returns
    -------
    Record
        On ``record_grid(sim.t_final, sim.record_dt)``, under the outcome
        contract of :mod:`spa_mj.engines.outcome` (checked at every grid point
        from ``t = 0``; a MuJoCo warning or a non-finite compiled evaluation
        found at a grid point is a divergence too). ``steps`` counts
        ``mj_step`` calls; ``wall_time_s`` is the stepping loop alone,
        ``setup_time_s`` everything before it (choosing the callbacks,
        importing and JIT-compiling the native ones, building and compiling
        the model); ``peak_abs_u`` the largest ``|u|`` the motor received at
        any integrator stage (sampled mode: any applied held value) or on the
        grid, N m. ``extra``: ``callbacks`` (``"native"`` / ``"python"``: what
        ran), ``callbacks_fallback`` (why Python ran when native was asked;
        absent otherwise), ``model_xml`` (the compiled model's MJCF: the exact
        physics of the run), ``mujoco_warnings`` (MuJoCo's nonzero warning
        counters, name -> count), ``mujoco_log`` (the text MuJoCo would have
        written to ``MUJOCO_LOG.TXT``, ``""`` when it warned of nothing;
        nothing is written to the current directory), ``integrator``,
        ``timestep``, ``control_mode`` and, in sampled mode, ``control_period``.

    Raises
    ------
    ScenarioError
        The timestep does not divide ``record_dt`` / ``t_final`` /
        ``control_period``, or too many steps
        (:func:`spa_mj.engines.support.unsupported`).
    CallbacksBusyError
        Another MuJoCo run is active in this process.
    EngineError
        MuJoCo cannot compile the model for this plant.
    """
    t0 = time.perf_counter()
    require_supported(assembly, "mujoco")
    factory, fallback = choose(assembly, callback_set)

    def build():
        point = build_point(assembly, factory, fallback, t0=t0)
        return point, point.cbs.hooks()

    log: list[str] = []
    with callbacks(build, log, hold=hold) as point:
        return run_point(point, log)


@dataclass
class Point:
    """One run, built and ready to step (:func:`build_point`).

    Attributes
    ----------
    assembly : Assembly
    m, d : MjModel, MjData
    cbs : callback set
    sampled : bool
    model_xml : str
    fallback : str or None
        Why the Python callbacks run although native ones were asked.
    setup_time_s : float
        s, from the start of the run's setup to the end of :func:`build_point`.
    """

    assembly: object
    m: mujoco.MjModel
    d: mujoco.MjData
    cbs: object
    sampled: bool
    model_xml: str
    fallback: str | None
    setup_time_s: float


def build_point(assembly, factory, fallback: str | None = None, *, t0: float | None = None,
                allow_fallback: bool = True) -> Point:
    """Build the spec, compile, and build the callback set for ``assembly`` (no hook touched).

    Call with every MuJoCo hook cleared (inside ``callbacks(build)``'s
    ``build``): compiling runs callbacks. A native factory whose install
    raises ``NativeError`` (the mjData offsets do not verify, or the model
    is not built for it) is replaced by :class:`PythonCallbacks` and the
    reason recorded, unless ``allow_fallback`` is False (then it propagates).

    Parameters
    ----------
    assembly : Assembly
    factory : callback-set factory
    fallback : str, optional
        A reason already known (from :func:`~.natcallbacks.choose`).
    t0 : float, optional
        ``time.perf_counter()`` at the start of the setup (default: now).
    allow_fallback : bool
    """
    t0 = time.perf_counter() if t0 is None else t0
    sim = assembly.sim
    sampled = sim.control_mode == "sampled"
    n_act = 0 if sampled else int(assembly.controller.n_z)
    spec = build_spec(assembly.plant, sim, n_act, assembly.disturbance.on)
    prepare = getattr(factory, "prepare_spec", None)
    if prepare is not None:
        prepare(spec, assembly, sampled)
    m = compile_spec(spec)
    xml = spec.to_xml()
    d = mujoco.MjData(m)
    try:
        cbs = factory(m, d, assembly, sampled)
    except Exception as exc:
        if not (allow_fallback and factory is NativeCallbacks and isinstance(exc, native_module().NativeError)):
            raise
        fallback = f"the native callbacks refused this run: {exc}"
        cbs = PythonCallbacks(m, d, assembly, sampled)
    return Point(assembly, m, d, cbs, sampled, xml, fallback, time.perf_counter() - t0)


def run_point(point: Point, log: list, cancel=None) -> Record:
    """Step a built point with its hooks installed; return its record.

    :func:`start_point`, :func:`~.loops.step_serially`, :func:`end_point`.

    Parameters
    ----------
    point : Point
    log : list of str
        Where MuJoCo's warnings of this run were captured (``mujoco_log``).
    cancel : threading.Event, optional
        Set by a batch being interrupted: the run raises
        :class:`~spa_mj.engines.mujoco.loops.RunCancelled` at its next grid point.
    """
    run, plan = start_point(point, cancel)
    wall0 = time.perf_counter()
    with np.errstate(**FP_RAISE):
        step_serially(run, plan)
    return end_point(point, run, log, time.perf_counter() - wall0)


def start_point(point: Point, cancel=None):
    """The initial state set and the run's step plan: ``(RunState, plan)``.

    The plan (a generator, :mod:`.loops`) does every part of the run but
    the stepping; it must be driven under ``np.errstate(**FP_RAISE)``.
    """
    assembly, m, d, cbs, sampled = point.assembly, point.m, point.d, point.cbs, point.sampled
    sim = assembly.sim
    ctrl = assembly.controller
    n_z = int(ctrl.n_z)
    sensor = assembly.sensor
    tape = Tape(record_grid(sim.t_final, sim.record_dt), n_z, sim.divergence_bound, with_u=sampled,
                with_measured=sampled and sensor is not None and not sensor.ideal)
    z0 = np.asarray(ctrl.initial_state(), dtype=float).reshape(n_z)
    run = RunState(m, d, cbs, assembly, tape, sampled, cancel)
    set_state(m, d, assembly.x0)
    d.time = 0.0
    if sampled:
        return run, sampled_plan(run, z0, _n_ctrl(sim))
    return run, continuous_plan(run, z0)


def _n_ctrl(sim) -> int:
    return int(round(sim.control_period / float(sim.timestep)))


def end_point(point: Point, run: RunState, log: list, wall: float) -> Record:
    """The record of a point whose plan has ended; ``wall`` is its stepping loop's time, s."""
    assembly, d, cbs, sampled = point.assembly, point.d, point.cbs, point.sampled
    sim = assembly.sim
    h = float(sim.timestep)
    tape = run.tape
    extra = {
        "callbacks": getattr(cbs, "kind", "python"),
        "model_xml": point.model_xml,
        "mujoco_warnings": warning_counts(d),
        "mujoco_log": log_text(log),
        "integrator": sim.integrator,
        "timestep": h,
        "control_mode": sim.control_mode,
    }
    if point.fallback is not None:
        extra["callbacks_fallback"] = point.fallback
    if sampled:
        extra["control_period"] = _n_ctrl(sim) * h
    peak = getattr(cbs, "peak_abs_u", None)
    return finish(assembly, "mujoco", tape, wall, extra, setup_time_s=float(point.setup_time_s),
                  peak_abs_u=None if peak is None else float(peak))
