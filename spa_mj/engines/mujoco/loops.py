"""The MuJoCo run loops: continuous control in the integrator, sampled control with a hold.

Both loops step MuJoCo between record grid points (``mj_step(nstep=k)``),
read the paper's ``x`` and the controller state ``z`` there and hand them to
the shared :class:`~spa_mj.engines.outcome.Tape`, which checks every point
from ``t = 0`` on. MuJoCo's own warnings (e.g. a non-finite ``qacc``) found
at a grid point end the run too. The time is reset to the grid time after
each chunk, so no round-off accumulates in ``d.time``.

A callback set that cannot raise (the native one) counts the evaluations
that gave a non-finite ``u`` or ``z'``; a nonzero count found at a grid point
ends the run at the first such stage time, with the reason the shared
outcome rules give a floating-point failure
(:func:`~spa_mj.engines.outcome.exception_problem`), as the Python path's
raised error does.

:class:`RunState` holds one run: model, data, the callback set
(:mod:`.pycallbacks`, :mod:`.natcallbacks`: what computes the torque), the
tape and the step plan. Each loop is a *plan*: a generator that does all of
a run's work except the stepping, and yields how many steps to take next;
its driver steps ``d`` by that many and resumes it (or throws into it what
stepping raised). :func:`step_serially` is ``mujoco.mj_step``; a batch
(:mod:`.batch`) steps many plans' ``MjData`` at once on
``mujoco.batch.Batch``. The loops keep no global state.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from spa_mj.engines.support import EngineError
from spa_mj.engines.outcome import Tape, exception_problem
from spa_mj.engines.mujoco.model import paper_indices

__all__ = ["RunState", "RunCancelled", "continuous_plan", "sampled_plan", "step_serially", "warning_counts"]


class RunCancelled(EngineError):
    """The run's ``cancel`` event was set (a batch being interrupted)."""

_WARNING_NAMES = tuple(
    (name, int(value)) for name, value in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"
)


def warning_counts(d: mujoco.MjData) -> dict[str, int]:
    """MuJoCo's warning counters that are nonzero, name -> count."""
    out = {}
    for name, w in _WARNING_NAMES:
        n = int(d.warning[w].number)
        if n:
            out[name] = n
    return out


class RunState:
    """One MuJoCo run in progress.

    Parameters
    ----------
    m, d : MjModel, MjData
    cbs : callback set
        Built by the callback-set factory for this ``m``, ``d``
        (:class:`~spa_mj.engines.mujoco.pycallbacks.PythonCallbacks`).
    assembly : Assembly
    tape : Tape
        The record grid to fill; its times must be whole multiples of
        ``m.opt.timestep`` (checked before the run by
        :func:`spa_mj.engines.support.unsupported`).
    sampled : bool
        ``sim.control_mode == "sampled"``.
    cancel : threading.Event, optional
        When set, the run raises :class:`RunCancelled` at its next grid point.

    Attributes
    ----------
    h : float
        Timestep, s.
    grid_steps : ndarray of int
        The step index of every grid time.
    act : ndarray or None
        The motor's activation (a view of ``d.act``): the controller state
        in continuous mode with ``n_z > 0``.
    """

    def __init__(self, m, d, cbs, assembly, tape: Tape, sampled: bool, cancel=None):
        self.m, self.d, self.cbs, self.tape = m, d, cbs, tape
        self.cancel = cancel
        self._warnings = d.warning.number  # a view of MuJoCo's warning counters
        self._qpos, self._qvel = d.qpos, d.qvel  # views, stable for the life of d
        self._counts_nonfinite = hasattr(type(cbs), "nonfinite")
        self.assembly = assembly
        self.sampled = bool(sampled)
        self.h = float(m.opt.timestep)
        self.grid_steps = np.rint(tape.t / self.h).astype(np.int64)
        self.n_z = int(assembly.controller.n_z)
        self.idx = paper_indices(m)
        if not self.sampled and self.n_z:
            adr = int(m.actuator_actadr[m.actuator("motor").id])
            self.act = d.act[adr : adr + self.n_z]
        else:
            self.act = None

    def x(self) -> np.ndarray:
        """The paper's ``x`` from ``qpos``, ``qvel``."""
        ql, vl, qd, vd = self.idx
        qpos, qvel = self._qpos, self._qvel
        return np.array([qpos[ql], qvel[vl], qpos[qd], qvel[vd]])

    def keep(self, z, u: float | None = None, xm=None) -> bool:
        """Check and keep the current grid point (MuJoCo warnings and the callback set's
        non-finite evaluations included); False: the run stopped."""
        if self.cancel is not None and self.cancel.is_set():
            raise RunCancelled("the run was cancelled")
        x = self.x()
        if self._counts_nonfinite:
            n, t_bad = self.cbs.nonfinite
            if n:
                exc = FloatingPointError(
                    f"{n} compiled controller evaluation(s) gave a non-finite u or z', the first at t = {t_bad:.9g} s")
                self.tape.stop(t_bad, exception_problem(exc, x, z, self.tape.bound))
                return False
        problem = None
        if self._warnings.any():
            w = warning_counts(self.d)
            problem = "MuJoCo warning " + ", ".join(f"{k} (x{v})" for k, v in w.items())
        return self.tape.keep(x, z, u, problem, xm)

    def callback_failure(self, exc: BaseException) -> None:
        """An exception came out of ``mj_step``: a divergence, or re-raised.

        It is a divergence when it was raised by the controller inside a
        callback and :func:`~spa_mj.engines.outcome.exception_problem` says so.
        """
        err = getattr(self.cbs, "error", None)
        why = None
        if err is not None and err[0] is exc:
            why = exception_problem(exc, err[1], (), self.tape.bound)
        if why is None:
            raise exc
        self.tape.stop(float(self.d.time), why)


def step_serially(run: RunState, plan) -> None:
    """Drive ``plan`` with ``mujoco.mj_step`` on ``run``'s own model and data."""
    m, d = run.m, run.d
    try:
        k = next(plan)
        while True:
            try:
                mujoco.mj_step(m, d, nstep=k)
            except Exception as exc:  # a Python callback raised: the plan decides
                k = plan.throw(exc)
            else:
                k = next(plan)
    except StopIteration:
        pass


def continuous_plan(run: RunState, z0):
    """Continuous control: the controller runs in the actuator callbacks at every stage.

    ``z0`` (the controller's initial state) is written into ``act``; the
    grid point ``t = 0`` is checked before the first step. Yields the steps
    to each next grid point.
    """
    d, tape = run.d, run.tape
    grid, grid_steps = tape.t, run.grid_steps
    if run.act is not None:
        run.act[:] = z0
    z = run.act if run.act is not None else np.zeros(0)
    if not run.keep(z.copy()):
        return
    try:
        for i in range(1, grid.size):
            k = int(grid_steps[i] - grid_steps[i - 1])
            yield k
            tape.steps += k
            d.time = grid[i]  # no round-off accumulated in the time
            if not run.keep(z.copy()):
                return
    except Exception as exc:
        run.callback_failure(exc)


def sampled_plan(run: RunState, z0, n_ctrl: int):
    """Sampled mode: zero-order hold at ``control_period`` = ``n_ctrl`` steps.

    At each sample instant ``t_k = k T`` the controller is evaluated once at
    ``(t_k, x(t_k), z_k)``; ``u_k`` is held over ``[t_k, t_k + T)`` (the
    callback set's :meth:`hold`; the motor's bias callback returns it at
    every stage) and ``z_{k+1} = z_k + T z'_k`` (forward Euler at the control
    rate). The controller sees the sensor's reading at ``t_k``
    (:class:`~spa_mj.model.sensors.SampledReader`: encoders, noise drawn once per
    control period, delay, differenced velocities); ``u_k`` is the commanded
    torque (MuJoCo clips it to the motor's ``forcerange``). The tape holds
    ``z_k``, ``u_k`` and the reading at grid times in ``[t_k, t_{k+1})``. The evaluation at a sample instant is the callback
    set's ``evaluate`` when it has one (the compiled kernel), else the
    controller's; a non-finite ``u_k`` or ``z'_k`` ends the run there, as a
    floating-point failure. Yields the steps to each next sample instant or
    grid point, whichever comes first.
    """
    d, tape, cbs = run.d, run.tape, run.cbs
    grid_steps = run.grid_steps
    N = tape.t.size
    h = run.h
    T = n_ctrl * h
    evaluate = getattr(cbs, "evaluate", None) or run.assembly.controller.evaluate
    sensor = run.assembly.sensor
    reader = None if sensor is None or sensor.ideal else sensor.reader(T, run.assembly.x0)
    isfinite = math.isfinite
    z = np.array(z0, dtype=float)
    z_next = z.copy()
    u = 0.0
    xm = None
    gi = 0  # next grid point to keep
    step = 0
    while True:
        d.time = step * h
        if step % n_ctrl == 0:  # sample instant t_k: z_k becomes current, u_k is held
            z = z_next
            x = run.x()
            try:
                if reader is not None:
                    xm = reader.read(step // n_ctrl, x)
                u, zdot = evaluate(d.time, x if xm is None else xm, z)
                u = float(u)
                zdot = np.asarray(zdot, dtype=float)
                if not (isfinite(u) and np.isfinite(zdot).all()):
                    raise FloatingPointError(f"the controller gave a non-finite u = {u!r} or z' at t = {d.time:.9g} s")
            except Exception as exc:
                why = exception_problem(exc, x, z, tape.bound)
                if why is None:
                    raise
                tape.stop(float(d.time), why)
                return
            cbs.hold(u)
            z_next = z + T * zdot
        if step == grid_steps[gi]:
            if not run.keep(z, u, xm):
                return
            gi += 1
            if gi == N:
                return
        nxt = min(int(grid_steps[gi]), (step // n_ctrl + 1) * n_ctrl)
        try:
            yield nxt - step
        except Exception as exc:
            run.callback_failure(exc)
            return
        tape.steps += nxt - step
        step = nxt
