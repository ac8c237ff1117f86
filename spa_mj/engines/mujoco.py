"""The MuJoCo engine: models/cmd.xml with the controller in actuator callbacks.

Model building (public, also used by :mod:`spa_mj.linearize`)
------------------------------------------------------------
:func:`build_spec` loads models/cmd.xml and applies the scenario by
``mujoco.MjSpec`` edits: ``[plant]`` (inertias, damping, ``gr`` as the tendon
coefficient ``1/gr`` on the drive, ``k`` as the tendon stiffness, Coulomb
friction as joint ``frictionloss`` with tight stiction settings, backlash as the
tendon dead band ``springlength = [-b/2, b/2]``), ``[sim]`` (timestep,
integrator), the actuator's ``actdim`` (= ``controller.n_z``; ``dyntype none``
when the controller has no state or in sampled mode) and the shaft of the
disturbance actuator (``disturbance.on``). :func:`compile_model` compiles it.

Compiled without callbacks installed, the two user actuators produce no force
and ``act_dot = 0`` (MuJoCo's behaviour for user dynamics/bias without a
callback): the compiled model is then the passive CMD of CONTROL.md §1.

State order
-----------
MuJoCo's order is the joint order of cmd.xml: ``qpos = [θ1, θ2]`` (drive,
load), ``qvel = [θ1', θ2']``. The paper's state is ``x = [θ2, θ2', θ1, θ1']``
(CONTROL.md §1), so::

    x = [qpos[load], qvel[load], qpos[drive], qvel[drive]]

(addresses taken from the compiled model by joint name). :func:`state_from_data`
and :func:`set_state` convert; :func:`paper_indices` gives the addresses.
"""

from __future__ import annotations

import math
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import mujoco
import numpy as np

from . import EngineError

__all__ = [
    "MODEL_PATH",
    "STICTION_TIMECONST_STEPS",
    "stiction_solref",
    "STICTION_SOLIMP",
    "INTEGRATORS",
    "CallbacksBusyError",
    "build_spec",
    "compile_model",
    "n_act_for",
    "paper_indices",
    "state_from_data",
    "set_state",
    "model_xml",
    "callbacks",
    "simulate",
]

#: models/cmd.xml of the repository (``Path(spa_mj.__file__).parent.parent``; taken
#: from this file, which also works when ``spa_mj`` is seen as a namespace package).
MODEL_PATH = Path(__file__).resolve().parents[2] / "models" / "cmd.xml"

#: Tight stiction for joint frictionloss. Impedance at MuJoCo's maximum (0.9999);
#: the friction constraint's time constant is ``STICTION_TIMECONST_STEPS`` timesteps,
#: the smallest MuJoCo accepts (refsafe clamps it to 2 h). Measured: below the
#: breakaway torque the drive creeps at a speed proportional to the time constant,
#: 1.9e-6 rad/s at 2e-4 s (the shared notes' setting), 1.9e-7 rad/s at 2e-5 s = 2 h
#: for h = 1e-5 and 0.8 of the breakaway torque.
STICTION_TIMECONST_STEPS = 2.0
STICTION_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)


def stiction_solref(timestep: float) -> tuple[float, float]:
    """``solreffriction`` for a timestep: ``(2 h, 1)`` (critically damped)."""
    return (STICTION_TIMECONST_STEPS * float(timestep), 1.0)

#: ``[sim].integrator`` -> MuJoCo enum.
INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}


class CallbacksBusyError(EngineError):
    """A MuJoCo run is already using the process-global callbacks."""


# ------------------------------------------------------------ model building


def n_act_for(scenario) -> int:
    """Activation dimension of the ``motor`` actuator for ``scenario``.

    ``controller.n_z`` in continuous mode (the controller state lives in
    ``act``), 0 in sampled mode (the state is updated at the control rate,
    outside MuJoCo's integrator).
    """
    if scenario.sim.control_mode == "sampled":
        return 0
    from ..assemble import make_controller

    return int(make_controller(scenario).n_z)


def build_spec(scenario, n_act: int | None = None) -> mujoco.MjSpec:
    """models/cmd.xml with ``[plant]`` and ``[sim]`` applied by MjSpec edits.

    Parameters
    ----------
    scenario : Scenario
    n_act : int, optional
        ``actdim`` of the ``motor`` actuator (default :func:`n_act_for`).
        0 makes it ``dyntype none`` (bias callback only).
    """
    p = scenario.plant
    sim = scenario.sim
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))

    for name, J, c, fr in (
        ("drive", p.Jd, p.c11, p.drive_friction),
        ("load", p.Jl, p.c12, p.load_friction),
    ):
        body = spec.body(name)
        body.explicitinertial = True
        body.mass = 1.0
        body.ipos = [0.0, 0.0, 0.0]
        body.inertia = [J, J, J]  # hinge about z: only the zz entry matters
        jnt = spec.joint(name)
        jnt.damping = [c, 0.0, 0.0]
        jnt.armature = 0.0
        jnt.frictionloss = float(fr)
        if fr > 0.0:
            jnt.solref_friction = list(stiction_solref(sim.timestep))
            jnt.solimp_friction = list(STICTION_SOLIMP)

    # The gear and the spring: fixed tendon L = θ1/gr - θ2 (coefficients 1/gr on
    # the drive, -1 on the load), stiffness k, dead band [-b/2, b/2]. MjsWrap
    # coefficients are read-only, so the tendon is rebuilt with the same name.
    old = spec.tendon("shaft")
    if [w.target.name for w in _tendon_wraps(old)] != ["drive", "load"]:
        raise EngineError("models/cmd.xml: tendon 'shaft' must wrap the joints drive, load")
    spec.delete(old)
    half = 0.5 * p.backlash
    shaft = spec.add_tendon(name="shaft", stiffness=[p.k, 0.0, 0.0], springlength=[-half, half])
    shaft.wrap_joint("drive", 1.0 / p.gr)
    shaft.wrap_joint("load", -1.0)

    n = n_act_for(scenario) if n_act is None else int(n_act)
    motor = spec.actuator("motor")
    if n > 0:
        motor.dyntype = mujoco.mjtDyn.mjDYN_USER
        motor.actdim = n
    else:
        motor.dyntype = mujoco.mjtDyn.mjDYN_NONE
        motor.actdim = 0
    spec.actuator("disturbance").target = scenario.disturbance.on

    spec.option.timestep = float(sim.timestep)
    spec.option.integrator = INTEGRATORS[sim.integrator]
    return spec


def _tendon_wraps(tendon):
    return [w for w in tendon.path if w.type == mujoco.mjtWrap.mjWRAP_JOINT]


def compile_model(scenario, n_act: int | None = None) -> mujoco.MjModel:
    """Compile :func:`build_spec` (no callbacks may be installed: see :func:`callbacks`)."""
    return build_spec(scenario, n_act).compile()


def model_xml(spec: mujoco.MjSpec) -> str:
    """The MJCF of a (compiled) spec: the exact physics of a run."""
    return spec.to_xml()


def paper_indices(m: mujoco.MjModel) -> tuple[int, int, int, int]:
    """``(qpos_load, qvel_load, qpos_drive, qvel_drive)`` addresses of ``x1..x4``."""
    jl, jd = m.joint("load"), m.joint("drive")
    return int(jl.qposadr[0]), int(jl.dofadr[0]), int(jd.qposadr[0]), int(jd.dofadr[0])


def state_from_data(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """The paper's ``x = [θ2, θ2', θ1, θ1']`` from MuJoCo's ``qpos``, ``qvel``."""
    ql, vl, qd, vd = paper_indices(m)
    return np.array([d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd]])


def set_state(m: mujoco.MjModel, d: mujoco.MjData, x) -> None:
    """Write the paper's ``x`` into ``qpos``, ``qvel`` (call ``mj_forward`` after if needed)."""
    ql, vl, qd, vd = paper_indices(m)
    d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd] = (float(v) for v in x)


# ------------------------------------------------------------------ callbacks

_BUSY = threading.Lock()

#: The MuJoCo callbacks this module may install (all saved and restored).
_HOOKS = ("control", "act_dyn", "act_gain", "act_bias", "passive")


def _get(name):
    return getattr(mujoco, f"get_mjcb_{name}")()


def _set(name, fn):
    getattr(mujoco, f"set_mjcb_{name}")(fn)


@contextmanager
def callbacks(build):
    """Compile first, install MuJoCo's process-global callbacks after, always restore.

    Parameters
    ----------
    build : callable () -> (value, hooks)
        Compiles the model (and whatever must exist before the callbacks:
        compiling runs the control callback once, which fails for a Python
        callback) and returns ``value`` (what the context yields) and
        ``hooks``, a dict from ``"control"``, ``"act_dyn"``, ``"act_gain"``,
        ``"act_bias"``, ``"passive"`` to the callbacks to install; the others
        are ``None`` for the duration of the context.

    The previous callbacks are restored on every exit: normal, an exception
    raised inside a callback (it propagates out of ``mj_step`` unchanged), or
    KeyboardInterrupt. A second run while one is active in this process (any
    thread) raises :class:`CallbacksBusyError` before anything is touched.
    """
    if not _BUSY.acquire(blocking=False):
        raise CallbacksBusyError(
            "a MuJoCo simulation is already running in this process: MuJoCo's callbacks are "
            "process-global, so runs cannot overlap (run parallel studies in separate processes)"
        )
    try:
        previous = {name: _get(name) for name in _HOOKS}
        try:
            for name in _HOOKS:  # a foreign Python callback would break compilation
                _set(name, None)
            value, hooks = build()
            unknown = set(hooks) - set(_HOOKS)
            if unknown:
                raise TypeError(f"unknown MuJoCo callbacks {sorted(unknown)}")
            for name in _HOOKS:
                _set(name, hooks.get(name))
            yield value
        finally:
            for name in _HOOKS:
                _set(name, previous[name])
    finally:
        _BUSY.release()


def running() -> bool:
    """True while a MuJoCo run of this module holds the callbacks."""
    return _BUSY.locked()


class _Loop:
    """Per-run state shared by the callbacks: one controller evaluation per stage.

    Continuous mode. At every integrator stage (once per step under Euler and
    implicitfast, four times under RK4 at t, t+h/2, t+h/2, t+h, each with
    that stage's qpos, qvel and act) ``mj_fwdActuation`` first computes the
    activation derivatives of all actuators, then their forces. So:

    * n_z > 0: ``act_dyn`` of ``motor`` (the first actuator callback of the
      stage) reads the stage's ``x`` (qpos, qvel), ``z`` (``act``) and time
      ``d.time``, evaluates ``u, z' = controller.evaluate(t, x, z)`` once,
      keeps ``u`` and hands ``z'`` to MuJoCo as ``act_dot`` (the return value
      when n_z = 1; written into ``d.act_dot`` when n_z > 1, where MuJoCo
      ignores the return value); ``act_bias`` of ``motor`` returns the kept ``u``;
    * n_z = 0 (``motor`` has ``dyntype none``): ``act_bias`` of ``motor``
      evaluates and returns ``u``;
    * ``act_bias`` of ``disturbance`` returns ``d(t)`` at the same stage time.

    Sampled mode: ``act_bias`` of ``motor`` returns the held ``u``.
    """

    def __init__(self, m, d, assembly, sampled):
        ctrl = assembly.controller
        self.evaluate = ctrl.evaluate
        self.dist_value = assembly.disturbance.value
        self.motor = int(m.actuator("motor").id)
        self.n_z = int(ctrl.n_z)
        self.sampled = sampled
        self.ql, self.vl, self.qd, self.vd = paper_indices(m)
        self.qpos, self.qvel = d.qpos, d.qvel  # views, stable for the life of d
        self.x = np.zeros(4)
        if not sampled and self.n_z:
            adr = int(m.actuator_actadr[self.motor])
            self.z = d.act[adr : adr + self.n_z]
            self.act_dot = d.act_dot[adr : adr + self.n_z]
        else:
            self.z = np.zeros(self.n_z)
            self.act_dot = None
        self.u = 0.0
        self.error = None  # (exception, x at the failing stage)

    # -- the hot path ---------------------------------------------------------
    def _stage(self, t):
        """Evaluate the controller at this stage; return ``(u, z')``."""
        x = self.x
        qpos, qvel = self.qpos, self.qvel
        x[0] = qpos[self.ql]
        x[1] = qvel[self.vl]
        x[2] = qpos[self.qd]
        x[3] = qvel[self.vd]
        try:
            return self.evaluate(t, x, self.z)
        except BaseException as exc:
            self.error = (exc, x.copy())
            raise

    def act_dyn_scalar(self, m, d, i):
        self.u, zdot = self._stage(d.time)
        return zdot[0]

    def act_dyn_vector(self, m, d, i):
        self.u, zdot = self._stage(d.time)
        self.act_dot[:] = zdot
        return 0.0

    def act_bias_held(self, m, d, i):
        if i == self.motor:
            return self.u
        return self.dist_value(d.time)

    def act_bias_eval(self, m, d, i):
        if i == self.motor:
            return self._stage(d.time)[0]
        return self.dist_value(d.time)

    def hooks(self) -> dict:
        if self.sampled:
            return {"act_bias": self.act_bias_held}
        if self.n_z == 1:
            return {"act_dyn": self.act_dyn_scalar, "act_bias": self.act_bias_held}
        if self.n_z > 1:
            return {"act_dyn": self.act_dyn_vector, "act_bias": self.act_bias_held}
        return {"act_bias": self.act_bias_eval}


def _warnings(d) -> dict[str, int]:
    """MuJoCo's warning counters that are nonzero, name -> count."""
    out = {}
    for name, w in _WARNING_NAMES:
        n = int(d.warning[w].number)
        if n:
            out[name] = n
    return out


_WARNING_NAMES = tuple(
    (name, int(value)) for name, value in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"
)


def _bad(x, z, bound) -> str | None:
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(z))):
        return "non-finite state"
    if np.max(np.abs(x)) > bound:
        return f"|x| exceeded divergence_bound = {bound:g}"
    return None


def _check(d, x, z, bound) -> str | None:
    why = _bad(x, z, bound)
    if why is None:
        w = _warnings(d)
        if w:
            why = "MuJoCo warning " + ", ".join(f"{k} (x{v})" for k, v in w.items())
    return why


def simulate(assembly):
    """Run ``assembly`` on models/cmd.xml; return a :class:`~spa_mj.record.Record`.

    The record is on ``record_grid(sim.t_final, sim.record_dt)``; ``steps``
    counts ``mj_step`` calls; ``extra["model_xml"]`` is the compiled model's
    MJCF and ``extra["mujoco_warnings"]`` MuJoCo's nonzero warning counters
    (name -> count). A run whose state (x or z) becomes non-finite, whose
    ``|x_i|`` exceeds ``sim.divergence_bound`` or which raises a MuJoCo
    warning stops at the first such grid point (checks run every
    ``record_dt``); it is returned up to the last good grid point with
    ``diverged = True``, ``diverged_at`` = the grid time of detection and the
    reason. A diverged run never raises.

    Raises
    ------
    CallbacksBusyError
        Another MuJoCo run is active in this process.
    EngineError
        ``timestep`` does not divide ``record_dt`` / ``control_period``.
    """
    from ..record import make_record, record_grid

    sc = assembly.scenario
    sim = sc.sim
    ctrl = assembly.controller
    sampled = sim.control_mode == "sampled"
    h = float(sim.timestep)
    grid = record_grid(sim.t_final, sim.record_dt)
    grid_steps = np.rint(grid / h).astype(np.int64)
    if np.any(np.abs(grid_steps * h - grid) > 1e-9 * max(1.0, sim.t_final)):
        raise EngineError(f"sim.timestep = {h:g} does not divide sim.record_dt = {sim.record_dt:g}")
    n_ctrl = 0
    if sampled:
        n_ctrl = int(round(sim.control_period / h))
        if n_ctrl < 1 or abs(n_ctrl * h - sim.control_period) > 1e-9 * sim.control_period:
            raise EngineError(
                f"sim.control_period = {sim.control_period:g} is not a whole number of timesteps ({h:g})"
            )
    n_z = int(ctrl.n_z)
    n_act = 0 if sampled else n_z
    xml = {}

    def build():
        spec = build_spec(sc, n_act)
        m = spec.compile()
        xml["model"] = spec.to_xml()
        d = mujoco.MjData(m)
        loop = _Loop(m, d, assembly, sampled)
        return (m, d, loop), loop.hooks()

    N = len(grid)
    X = np.empty((N, 4))
    Z = np.empty((N, n_z))
    U = np.empty(N) if sampled else None
    bound = float(sim.divergence_bound)
    status = {"diverged": False, "diverged_at": None, "reason": None}
    last = 0
    steps = 0
    wall0 = time.perf_counter()
    with callbacks(build) as (m, d, loop):
        z0 = np.asarray(ctrl.initial_state(), dtype=float).reshape(n_z)
        set_state(m, d, assembly.x0)
        d.time = 0.0
        if n_act:
            loop.z[:] = z0
        X[0] = assembly.x0
        Z[0] = z0
        try:
            if sampled:
                last, steps = _run_sampled(m, d, loop, assembly, grid, grid_steps, n_ctrl, z0, X, Z, U, bound, status)
            else:
                for i in range(1, N):
                    k = int(grid_steps[i] - grid_steps[i - 1])
                    mujoco.mj_step(m, d, nstep=k)
                    steps += k
                    d.time = grid[i]  # no round-off accumulated in the time
                    x = state_from_data(m, d)
                    z = loop.z.copy()
                    why = _check(d, x, z, bound)
                    if why is not None:
                        status.update(diverged=True, diverged_at=float(grid[i]), reason=why)
                        break
                    X[i] = x
                    Z[i] = z
                    last = i
        except Exception as exc:
            # A controller that fails on an already diverged state (e.g. an
            # overflow) is a diverged run; any other exception propagates.
            err = loop.error
            if err is None or err[0] is not exc or _bad(err[1], (), bound) is None:
                raise
            status.update(
                diverged=True, diverged_at=float(d.time),
                reason=f"{_bad(err[1], (), bound)}; the controller raised {type(exc).__name__}: {exc}",
            )
        warns = _warnings(d)
    wall = time.perf_counter() - wall0
    n = last + 1
    extra = {
        "model_xml": xml["model"],
        "mujoco_warnings": warns,
        "integrator": sim.integrator,
        "timestep": h,
        "control_mode": sim.control_mode,
    }
    if sampled:
        extra["control_period"] = n_ctrl * h
    return make_record(
        assembly, "mujoco", grid[:n], X[:n], Z[:n], u=None if U is None else U[:n],
        steps=steps, wall_time_s=wall, extra=extra, **status,
    )


def _run_sampled(m, d, loop, assembly, grid, grid_steps, n_ctrl, z0, X, Z, U, bound, status):
    """Sampled mode: zero-order hold at ``control_period`` = ``n_ctrl`` steps.

    At each sample instant ``t_k = k T`` the controller is evaluated once at
    ``(t_k, x(t_k), z_k)``; ``u_k`` is held over ``[t_k, t_k + T)`` (the bias
    callback returns it at every stage) and ``z_{k+1} = z_k + T z'_k``
    (forward Euler at the control rate). The record holds ``z_k`` and ``u_k``
    at grid times in ``[t_k, t_{k+1})``.
    """
    h = float(assembly.scenario.sim.timestep)
    T = n_ctrl * h
    evaluate = assembly.controller.evaluate
    N = len(grid)
    z = z0.copy()
    z_next = z0.copy()
    gi = 1  # next grid point to record
    step = 0
    steps = 0
    last = 0
    while True:
        d.time = step * h
        if step % n_ctrl == 0:  # sample instant t_k: z_k becomes current, u_k is held
            z = z_next
            x = state_from_data(m, d)
            try:
                u, zdot = evaluate(d.time, x, z)
            except Exception as exc:
                why = _bad(x, z, bound)
                if why is None:
                    raise
                status.update(diverged=True, diverged_at=float(d.time),
                              reason=f"{why}; the controller raised {type(exc).__name__}: {exc}")
                return last, steps
            loop.u = float(u)
            z_next = z + T * np.asarray(zdot, dtype=float)
            if step == 0:
                U[0] = loop.u
        if step == grid_steps[gi]:
            x = state_from_data(m, d)
            why = _check(d, x, z, bound)
            if why is None and not math.isfinite(loop.u):
                why = "non-finite torque"
            if why is not None:
                status.update(diverged=True, diverged_at=float(grid[gi]), reason=why)
                return last, steps
            X[gi], Z[gi], U[gi] = x, z, loop.u
            last = gi
            gi += 1
            if gi == N:
                return last, steps
        nxt = min(int(grid_steps[gi]), (step // n_ctrl + 1) * n_ctrl)
        mujoco.mj_step(m, d, nstep=nxt - step)
        steps += nxt - step
        step = nxt
