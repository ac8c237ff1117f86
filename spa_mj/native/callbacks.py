"""The native MuJoCo actuator callbacks (numba ``@cfunc``) and their installation on an MjData.

MuJoCo's ``mjfAct`` is ``mjtNum (*)(const mjModel* m, const mjData* d, int id)``;
the callbacks here have that signature (``float64(intp, intp, int32)``) and are
handed to ``mujoco.set_mjcb_act_dyn`` / ``set_mjcb_act_bias`` as their ctypes
objects. Per stage they do what the Python callbacks of the MuJoCo engine do:

* continuous mode, ``n_z > 0``: ``act_dyn`` of ``motor`` reads the stage's
  ``x`` (qpos, qvel; the angles through the run's encoders, when it has
  any), ``z`` (``act``) and ``d->time``, evaluates the
  controller kernel once, writes ``z'`` into ``d->act_dot`` (and returns
  ``z'[0]``, which MuJoCo stores itself when ``actdim = 1``) and keeps ``u``
  in the run's scratch; ``act_bias`` of ``motor`` returns that ``u``;
* continuous mode, ``n_z = 0``: ``act_bias`` of ``motor`` evaluates and returns ``u``;
* sampled mode: ``act_bias`` of ``motor`` returns the held ``u`` (written by
  the engine at each sample instant with :meth:`NativeRun.hold`);
* ``act_bias`` of ``disturbance`` returns ``d(t)`` at the stage time.

Every evaluation also updates the running peak ``|u|`` (``peak_abs_u``) and
counts evaluations whose ``u`` or ``z'`` is not finite.

Thread safety: all per-run data (parameters and scratch) live in that
``MjData``'s ``userdata`` (:mod:`spa_mj.native.layout`); the compiled code
holds only per-process constants (the verified field offsets and the
kernels). A callback whose ``MjData`` has no completed header (never
installed, or cleared by ``mj_resetData``) returns NaN, and writes NaN into
``act_dot``, so such a run diverges visibly instead of running uncontrolled.
"""

from __future__ import annotations

import math
import threading
import time

import mujoco
import numpy as np
from numba import carray, cfunc, njit, types

from spa_mj.native import layout as L
from spa_mj.native import memory as M
from spa_mj.native.kernels import JIT
from spa_mj.native.memory import NativeError, f64_ptr, load_f64, load_i64
from spa_mj.native.specs import native_disturbance_for, native_for, pack, why_not

__all__ = ["SIGNATURE", "NativeRun", "prepare", "install", "paper_addresses", "compiled_callbacks", "compile_stats"]

#: numba signature of MuJoCo's ``mjfAct``: (mjModel*, mjData*, actuator id) -> mjtNum.
SIGNATURE = types.float64(types.intp, types.intp, types.int32)

_LOCK = threading.Lock()
_COMPILED: dict[tuple, tuple] = {}
_STATS: dict[tuple, float] = {}


def _build(ctrl_kernel, dist_kernel, offs: M.Offsets):
    """Compile the act_dyn / act_bias cfuncs for one kernel pair and one (verified) layout."""
    OT = offs["time"]
    OQP = offs["qpos"]
    OQV = offs["qvel"]
    OA = offs["act"]
    OAD = offs["act_dot"]
    OUD = offs["userdata"]
    ONU = offs["model.nuserdata"]
    MAGIC = L.MAGIC
    HEADER = L.HEADER
    CTRL_START = L.CTRL_START
    H_MAGIC, H_LEN, H_NZ, H_MOTOR, H_DIST, H_MODE, H_ACTADR = (
        L.H_MAGIC, L.H_LEN, L.H_NZ, L.H_MOTOR, L.H_DIST, L.H_MODE, L.H_ACTADR)
    H_QL, H_VL, H_QD, H_VD = L.H_QL, L.H_VL, L.H_QD, L.H_VD
    H_CTRL, H_NCTRL, H_DISTB, H_NDIST = L.H_CTRL, L.H_NCTRL, L.H_DISTB, L.H_NDIST
    H_ENC_CL, H_ENC_QL, H_ENC_CD, H_ENC_QD = L.H_ENC_CL, L.H_ENC_QL, L.H_ENC_CD, L.H_ENC_QD
    S_U, S_PEAK, S_HELD, S_NEVAL, S_NBAD, S_TBAD = L.S_U, L.S_PEAK, L.S_HELD, L.S_NEVAL, L.S_NBAD, L.S_TBAD
    SAMPLED = L.MODE_SAMPLED
    nan = math.nan

    @njit(**JIT)
    def params(m, d):
        """The run's parameter array in d->userdata, or an empty array when absent/incomplete."""
        nu = load_i64(m + ONU)
        ud = load_i64(d + OUD)
        if ud == 0 or nu < HEADER:
            return carray(f64_ptr(d + OT), 0)
        head = carray(f64_ptr(ud), HEADER)
        n = head[H_LEN]
        if head[H_MAGIC] != MAGIC or not (CTRL_START <= n <= nu):
            return carray(f64_ptr(d + OT), 0)
        return carray(f64_ptr(ud), int(n))

    @njit(**JIT)
    def note(P, t, u, zdot, nz):
        """Peak |u| (NaN sticks) and the non-finite count, after one evaluation."""
        a = abs(u)
        pk = P[S_PEAK]
        if a > pk or a != a:
            if pk == pk:
                P[S_PEAK] = a
        bad = not math.isfinite(u)
        for k in range(nz):
            if not math.isfinite(zdot[k]):
                bad = True
        P[S_NEVAL] += 1.0
        if bad:
            if P[S_NBAD] == 0.0:
                P[S_TBAD] = t
            P[S_NBAD] += 1.0

    @njit(**JIT)
    def evaluate(P, d, t, z, zdot, nz):
        qpos = load_i64(d + OQP)
        qvel = load_i64(d + OQV)
        x1 = load_f64(qpos + 8 * int(P[H_QL]))
        x2 = load_f64(qvel + 8 * int(P[H_VL]))
        x3 = load_f64(qpos + 8 * int(P[H_QD]))
        x4 = load_f64(qvel + 8 * int(P[H_VD]))
        cl = P[H_ENC_CL]
        if cl != 0.0:  # the encoders: floor(θ c) q, as spa_mj.model.sensors.Sensor.quantise
            x1 = math.floor(x1 * cl) * P[H_ENC_QL]
        cd = P[H_ENC_CD]
        if cd != 0.0:
            x3 = math.floor(x3 * cd) * P[H_ENC_QD]
        c0 = int(P[H_CTRL])
        pc = P[c0 : c0 + int(P[H_NCTRL])]
        u = ctrl_kernel(pc, t, x1, x2, x3, x4, z, zdot)
        P[S_U] = u
        note(P, t, u, zdot, nz)
        return u

    def act_dyn(m, d, i):
        P = params(m, d)
        if P.size == 0:
            return nan
        nz = int(P[H_NZ])
        if i != int(P[H_MOTOR]) or nz == 0 or int(P[H_MODE]) == SAMPLED:
            return 0.0
        adr = int(P[H_ACTADR])
        z = carray(f64_ptr(load_i64(d + OA) + 8 * adr), nz)
        zdot = carray(f64_ptr(load_i64(d + OAD) + 8 * adr), nz)
        evaluate(P, d, load_f64(d + OT), z, zdot, nz)
        return zdot[0]

    def act_bias(m, d, i):
        P = params(m, d)
        if P.size == 0:
            return nan
        t = load_f64(d + OT)
        if i == int(P[H_MOTOR]):
            if int(P[H_MODE]) == SAMPLED:
                u = P[S_HELD]
                a = abs(u)
                pk = P[S_PEAK]
                if (a > pk or a != a) and pk == pk:
                    P[S_PEAK] = a
                return u
            if int(P[H_NZ]) > 0:
                return P[S_U]
            empty = P[0:0]
            return evaluate(P, d, t, empty, empty, 0)
        if i == int(P[H_DIST]):
            b = int(P[H_DISTB])
            return dist_kernel(P[b : b + int(P[H_NDIST])], t)
        return 0.0

    t0 = time.perf_counter()
    dyn = cfunc(SIGNATURE, nopython=True, error_model="numpy")(act_dyn)
    bias = cfunc(SIGNATURE, nopython=True, error_model="numpy")(act_bias)
    return dyn, bias, time.perf_counter() - t0


def compiled_callbacks(ctrl_kernel, dist_kernel, offs: M.Offsets):
    """``(act_dyn, act_bias)`` numba cfuncs for a kernel pair (compiled once per process)."""
    key = (ctrl_kernel, dist_kernel, offs.key())
    with _LOCK:
        if key not in _COMPILED:
            dyn, bias, seconds = _build(ctrl_kernel, dist_kernel, offs)
            _COMPILED[key] = (dyn, bias)
            _STATS[key] = seconds
        return _COMPILED[key]


def compile_stats() -> dict[str, float]:
    """Seconds spent compiling each cfunc pair so far, ``"<controller kernel>+<disturbance kernel>"``."""
    return {f"{k[0].__name__}+{k[1].__name__}": v for k, v in _STATS.items()}


class NativeRun:
    """The native callbacks installed on one ``MjData``; created by :func:`install`.

    Attributes
    ----------
    hooks : dict
        ``{"act_dyn": ..., "act_bias": ...}`` (``act_dyn`` only when the motor
        has user dynamics, i.e. continuous mode with ``n_z > 0``): the cfuncs'
        ctypes objects, for ``mujoco.set_mjcb_<name>`` or the engine's
        callbacks context. Runs with the same kernel pair share the same objects.
    params : ndarray
        The packed array as installed (a copy; the live one is ``d.userdata``).
    setup_time_s : float
        Seconds :func:`install` took, compilation included.
    """

    def __init__(self, d, params, spec, dspec, hooks, setup_time_s):
        self._d = d
        self.params = params
        self.spec = spec
        self.dspec = dspec
        self.hooks = hooks
        self.setup_time_s = setup_time_s
        c0 = int(params[L.H_CTRL])
        self._block = params[c0 : c0 + int(params[L.H_NCTRL])].copy()
        self.n_z = int(params[L.H_NZ])

    def params_for(self, m, controller, disturbance, *, sampled: bool = False, sensor=None) -> np.ndarray:
        """:func:`prepare` for another point that can share these hooks (same kernel pair).

        Raises
        ------
        NativeError
            The point has no kernel, or a different one (it needs other hooks).
        """
        p = prepare(m, controller, disturbance, sampled=sampled, sensor=sensor)
        if native_for(controller).kernel is not self.spec.kernel or (
            native_disturbance_for(disturbance).kernel is not self.dspec.kernel
        ):
            raise NativeError("this point needs other native callbacks (a different controller or disturbance kind)")
        return p

    @property
    def userdata(self) -> np.ndarray:
        """The live parameter array (a view of ``d.userdata``)."""
        return self._d.userdata[: self.params.size]

    def rewrite(self) -> None:
        """Write the parameters again (after ``mj_resetData``, which zeroes ``userdata``)."""
        self._d.userdata[: self.params.size] = self.params

    def hold(self, u: float) -> None:
        """Sampled mode: the torque (N m) the motor applies until the next call."""
        self._d.userdata[L.S_HELD] = float(u)

    def evaluate(self, t: float, x, z) -> tuple[float, np.ndarray]:
        """``(u, z')`` from the compiled kernel, called from Python (e.g. at a sample instant)."""
        zz = np.ascontiguousarray(z, dtype=np.float64).reshape(self.n_z)
        zdot = np.zeros(self.n_z)
        x1, x2, x3, x4 = (float(v) for v in x)
        u = self.spec.kernel(self._block, float(t), x1, x2, x3, x4, zz, zdot)
        return float(u), zdot

    @property
    def peak_abs_u(self) -> float:
        """Largest ``|u|`` over every stage evaluation so far (sampled: every held value applied), N m."""
        return float(self._d.userdata[L.S_PEAK])

    @property
    def evaluations(self) -> int:
        """Number of controller evaluations in the callbacks so far."""
        return int(self._d.userdata[L.S_NEVAL])

    @property
    def nonfinite(self) -> tuple[int, float]:
        """``(count, first stage time)`` of evaluations whose ``u`` or ``z'`` was not finite."""
        ud = self._d.userdata
        return int(ud[L.S_NBAD]), float(ud[L.S_TBAD])


def _check_model(m, n_z, sampled, params):
    motor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "motor")
    dist = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "disturbance")
    if motor < 0 or dist < 0:
        raise NativeError("the model needs the actuators 'motor' and 'disturbance'")
    user, none = mujoco.mjtDyn.mjDYN_USER, mujoco.mjtDyn.mjDYN_NONE
    for i, name in ((motor, "motor"), (dist, "disturbance")):
        if m.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_USER:
            raise NativeError(f"actuator '{name}' must have biastype user")
        if m.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED or m.actuator_gainprm[i, 0] != 0.0:
            raise NativeError(f"actuator '{name}' must have a fixed gain 0 (force = bias)")
    want_act = 0 if sampled else n_z
    dyn = m.actuator_dyntype[motor]
    if int(m.actuator_actnum[motor]) != want_act or (dyn != (user if want_act else none)):
        raise NativeError(
            f"actuator 'motor' has actdim {int(m.actuator_actnum[motor])}, {mujoco.mjtDyn(int(dyn)).name}; "
            f"this run needs actdim {want_act} with {'mjDYN_USER' if want_act else 'mjDYN_NONE'}"
        )
    if m.actuator_dyntype[dist] != none:
        raise NativeError("actuator 'disturbance' must have dyntype none")
    if m.nuserdata < params.size:
        raise NativeError(
            f"the model has nuserdata = {m.nuserdata}, the native callbacks need {params.size} "
            f"(set MjSpec.nuserdata before compiling)"
        )
    return motor, dist


def paper_addresses(m) -> tuple[int, int, int, int]:
    """``(qpos_load, qvel_load, qpos_drive, qvel_drive)``: where ``x1..x4`` sit in qpos/qvel
    (the joints ``load`` and ``drive``, as the engine's ``paper_indices``)."""
    jl, jd = m.joint("load"), m.joint("drive")
    return int(jl.qposadr[0]), int(jl.dofadr[0]), int(jd.qposadr[0]), int(jd.dofadr[0])


def prepare(m, controller, disturbance, *, sampled: bool = False, params=None, sensor=None) -> np.ndarray:
    """The run's parameter array completed for model ``m``: what goes into ``d.userdata``.

    :func:`pack` plus the model-dependent header (actuator ids, ``act``
    address, the qpos/qvel addresses of ``x``, the mode) and ``MAGIC``, after
    checking that ``m`` is built as :func:`install` requires. For a batch
    (``mujoco.batch.Batch``, which keeps each simulation's ``userdata``),
    write one such array per simulation into its ``userdata`` row.

    Raises
    ------
    NativeError
        The pair has no kernel or the model is not built for it.
    """
    why = why_not(controller, disturbance)
    if why is not None:
        raise NativeError(why)
    p = pack(controller, disturbance) if params is None else np.array(params, dtype=np.float64)
    n_z = int(controller.n_z)
    if p.ndim != 1 or p.size < L.CTRL_START or int(p[L.H_LEN]) != p.size or int(p[L.H_NZ]) != n_z:
        raise NativeError("params is not a pack() result for this controller")
    motor, dist = _check_model(m, n_z, sampled, p)
    ql, vl, qd, vd = paper_addresses(m)
    p[L.H_MOTOR] = motor
    p[L.H_DIST] = dist
    p[L.H_MODE] = L.MODE_SAMPLED if sampled else L.MODE_CONTINUOUS
    p[L.H_ACTADR] = int(m.actuator_actadr[motor]) if (n_z and not sampled) else 0
    p[L.H_QL], p[L.H_VL], p[L.H_QD], p[L.H_VD] = ql, vl, qd, vd
    p[L.H_ENC_CL] = p[L.H_ENC_QL] = p[L.H_ENC_CD] = p[L.H_ENC_QD] = 0.0
    if sensor is not None and not sampled:
        if not sensor.memoryless or sensor.noisy:
            raise NativeError("the native callbacks model encoders only (sensor noise, delay and differenced "
                              "velocities run in the Python callbacks)")
        p[L.H_ENC_CL], p[L.H_ENC_QL] = sensor.c[0], sensor.q[0]
        p[L.H_ENC_CD], p[L.H_ENC_QD] = sensor.c[1], sensor.q[1]
    p[L.H_MAGIC] = L.MAGIC
    return p


def install(m, d, controller, disturbance, *, sampled: bool = False, params=None, sensor=None) -> NativeRun:
    """Verify, write the run's parameters into ``d.userdata`` and return the callbacks.

    Parameters
    ----------
    m, d : mujoco.MjModel, mujoco.MjData
        Compiled as the MuJoCo engine builds them: actuator ``motor`` with
        ``dyntype user``, ``actdim = controller.n_z`` (continuous mode) or
        ``dyntype none`` (sampled mode, or ``n_z = 0``), actuator
        ``disturbance`` with ``biastype user``, both with gain 0, and
        ``m.nuserdata >= params.size`` (set ``MjSpec.nuserdata`` to
        ``pack(controller, disturbance).size`` before compiling).
    controller, disturbance :
        The assembled Python objects (the run's reference is the controller's).
    sampled : bool
        Sampled (zero-order hold) mode: the motor applies :meth:`NativeRun.hold`'s value.
    params : ndarray, optional
        A :func:`pack` result for the same objects (packed here when omitted).
    sensor : spa_mj.model.sensors.Sensor, optional
        Continuous mode: its encoders quantise the angles the kernel sees
        (one with noise, delay or differenced velocities raises NativeError;
        sampled mode measures in the engine's loop, not here).

    Returns
    -------
    NativeRun
        Its ``hooks`` are to be installed (after compiling, as for Python
        callbacks); nothing global is touched here. ``mj_resetData`` clears
        ``userdata``: call :meth:`NativeRun.rewrite` after a reset.

    Raises
    ------
    NativeError
        The pair has no kernel, the model is not built as above, or the
        mjData field offsets do not verify against the bindings.
    """
    t0 = time.perf_counter()
    p = prepare(m, controller, disturbance, sampled=sampled, params=params, sensor=sensor)
    offs = M.offsets(m, d)  # derived once per process, verified for this pair every time
    spec = native_for(controller)
    dspec = native_disturbance_for(disturbance)
    dyn, bias = compiled_callbacks(spec.kernel, dspec.kernel, offs)
    run_python_once(spec, dspec, p)  # compiles the Python-callable kernels, warms BLAS
    d.userdata[: p.size] = p
    hooks = {"act_bias": bias.ctypes}
    if int(controller.n_z) and not sampled:
        hooks = {"act_dyn": dyn.ctypes, "act_bias": bias.ctypes}
    return NativeRun(d, p, spec, dspec, hooks, time.perf_counter() - t0)


def run_python_once(spec, dspec, p) -> None:
    """Call both kernels once from Python on a copy of ``p`` (compiles them; for ``np.dot``
    it resolves numba's BLAS pointer while the GIL is held, before any callback needs it)."""
    q = p.copy()
    c0 = int(q[L.H_CTRL])
    n_z = int(q[L.H_NZ])
    spec.kernel(q[c0 : c0 + int(q[L.H_NCTRL])], 0.0, 0.0, 0.0, 0.0, 0.0, np.zeros(n_z), np.zeros(n_z))
    b = int(q[L.H_DISTB])
    dspec.kernel(q[b : b + int(q[L.H_NDIST])], 0.0)
