"""Linearization cross-checks of the CMD and of the Hurwitz choice of c1..c3.

``spa-mj linearize [SCENARIO] [--json] [--out DIR]`` (issue 4). At an operating
point (default ``x = 0``, ``u = 0``) the coupled motor drive of CONTROL.md §1 is
linearized three ways, each a python-control ``StateSpace`` in the paper's state
order ``x = [θ2, θ2', θ1, θ1']`` (rad, rad/s), input ``u = Td`` (N m, drive
torque) and output ``y = θ2`` (rad):

``analytic``
    the closed form :func:`spa_mj.plant.state_matrices` with the scenario's plant;
``python_control``
    ``control.linearize`` of a ``control.nlsys`` whose update function is the
    nonlinear model :func:`spa_mj.plant.dynamics` (with the scenario's backlash;
    Coulomb friction has no analytic model);
``mujoco``
    models/cmd.xml compiled with the scenario's plant
    (:func:`spa_mj.engines.mujoco.compile_model`, no controller state), ``A`` and
    ``B`` by central differences of ``d.qacc`` through ``mj_forward`` (w.r.t.
    ``qpos``, ``qvel`` and a torque in ``d.qfrc_applied`` on the drive dof), built
    in MuJoCo's ``[qpos, qvel]`` joint order and mapped to the paper's order.

Plus the discrete-time ``mjd_transitionFD`` matrices at the model's timestep,
compared with ``control.c2d`` (zero-order hold) of the analytic model, with the
order of agreement stated and measured (:func:`transition_check`); the Hurwitz
check of ``λ³ + c3 λ² + c2 λ + c1`` (:func:`hurwitz_check`); and the closed loop
under the ideal controller (:func:`closed_loop_ideal`).

Relative entry error
--------------------
:func:`rel_entry_error` is ``max_ij |M_ij − R_ij| / d_ij`` with ``d_ij = |R_ij|``
where the reference entry ``R_ij`` is non-zero and ``d_ij = max_kl |R_kl|`` (the
matrix's largest entry) where it is zero: entrywise relative where that is
defined, normwise at the structural zeros. The route's error is the larger of
its ``A`` and ``B`` errors against the analytic route.

Expected order of the discrete comparison
-----------------------------------------
MuJoCo's ``Euler`` is semi-implicit (velocity first, with joint damping treated
implicitly, then position with the new velocity); ``implicitfast`` treats the
velocity-dependent (damping) forces implicitly in the same way. Both are first
order: one step reproduces ``expm(A h)`` up to ``O(h²)``, while ``Ad − I`` is
``O(h)``. So ``max|Ad_mj − Ad_zoh| / max|Ad_zoh − I|`` and
``max|Bd_mj − Bd_zoh| / max|Bd_zoh|`` are ``O(h)``: a tenfold smaller timestep
gives a tenfold smaller relative difference (measured slope ≈ 1). The exact
one-step map of that scheme (:func:`semi_implicit_map`) is also compared: it
must agree to finite-difference accuracy. ``mjd_transitionFD`` refuses RK4.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import control
import numpy as np

from . import plant as _plant
from .results import write_text_atomic
from .surface import routh_hurwitz

__all__ = [
    "STATE_NAMES",
    "REL_ERROR_DEFINITION",
    "rel_entry_error",
    "refine_multiple_roots",
    "hurwitz_roots",
    "hurwitz_check",
    "classify_poles",
    "dc_behaviour",
    "transfer_zeros",
    "match_poles",
    "analytic_system",
    "python_control_system",
    "mujoco_system",
    "semi_implicit_map",
    "mujoco_transition",
    "transition_check",
    "closed_loop_ideal",
    "caveats",
    "report",
    "format_report",
    "bode_figure",
    "main",
]

#: The paper's state order (CONTROL.md §1).
STATE_NAMES = ("theta2", "theta2_dot", "theta1", "theta1_dot")

REL_ERROR_DEFINITION = (
    "max over entries of |M_route - M_analytic| / d, d = |M_analytic entry| where it is "
    "non-zero, d = max |M_analytic| (largest entry of that matrix) at zero entries; "
    "the route's error is the larger of its A and B errors"
)

#: Timesteps (s) of the measured order check of the discrete comparison.
ORDER_TIMESTEPS = (1e-4, 1e-5)


# ----------------------------------------------------------------- small math


def _pairs(values) -> list[list[float]]:
    """Complex numbers as JSON-able ``[re, im]`` pairs, sorted by real then imaginary part."""
    vals = sorted((complex(v) for v in np.atleast_1d(values)), key=lambda z: (z.real, z.imag))
    return [[float(z.real), float(z.imag)] for z in vals]


def _mat(M) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.atleast_2d(np.asarray(M, dtype=float))]


def rel_entry_error(M, ref) -> float:
    """Largest relative entry error of ``M`` against ``ref`` (dimensionless).

    Parameters
    ----------
    M, ref : array_like, same shape

    Returns
    -------
    float
        ``max_ij |M_ij − ref_ij| / d_ij`` with ``d_ij = |ref_ij|`` where
        ``ref_ij ≠ 0`` and ``d_ij = max |ref|`` where ``ref_ij = 0``
        (:data:`REL_ERROR_DEFINITION`). An all-zero ``ref`` gives the absolute error.
    """
    M = np.asarray(M, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if M.shape != ref.shape:
        raise ValueError(f"shape mismatch {M.shape} vs {ref.shape}")
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    diff = np.abs(M - ref)
    if scale == 0.0:
        return float(np.max(diff)) if diff.size else 0.0
    d = np.where(ref != 0.0, np.abs(ref), scale)
    return float(np.max(diff / d))


def refine_multiple_roots(roots, coeffs, cluster_tol: float = 1e-3, accept_tol: float = 1e-10) -> np.ndarray:
    """Replace clusters of numerically split multiple roots by their mean.

    A root of multiplicity ``m`` is found by any eigenvalue solver only to about
    ``eps_machine^(1/m)`` (``(λ + 3)³`` comes out as ``−3.00002``,
    ``−2.99999 ± 1.9e-5j``), while the mean of the cluster is well conditioned
    (sums of roots are coefficients). Roots closer than ``cluster_tol·max(1, |λ|)``
    are merged, and the merge is kept only if the polynomial rebuilt from the
    refined roots matches ``coeffs`` to ``accept_tol`` (relative, per
    coefficient, at least as well as the raw roots do), so distinct close roots
    are never merged.

    Parameters
    ----------
    roots : array_like of complex
    coeffs : array_like
        Monic polynomial coefficients, highest power first.

    Returns
    -------
    ndarray of complex, sorted by real part
    """
    r = np.atleast_1d(np.asarray(roots, dtype=complex))
    coeffs = np.asarray(coeffs, dtype=float)
    key = lambda z: (round(z.real, 12), z.imag)  # noqa: E731
    left = sorted(r, key=key)
    out = []
    while left:
        z = left[0]
        near = [i for i, w in enumerate(left) if abs(w - z) <= cluster_tol * max(1.0, abs(z))]
        group = [left[i] for i in near]
        left = [w for i, w in enumerate(left) if i not in near]
        mean = complex(np.mean(group))
        if len(group) > 1 and abs(mean.imag) <= 1e-9 * max(1.0, abs(mean)):
            mean = complex(mean.real, 0.0)
        out += [mean] * len(group)
    out = np.array(sorted(out, key=key))

    def err(rts):
        rebuilt = np.real(np.poly(rts))
        scale = np.maximum(np.abs(coeffs), 1e-300)
        return float(np.max(np.abs(rebuilt - coeffs) / scale))

    if err(out) <= max(accept_tol, err(r)):
        return out
    return np.array(sorted(r, key=key))


def hurwitz_roots(c) -> np.ndarray:
    """Roots of ``λ³ + c3 λ² + c2 λ + c1`` through python-control (1/s).

    Parameters
    ----------
    c : sequence of 3 floats
        ``(c1, c2, c3)`` of CONTROL.md §3.

    Returns
    -------
    ndarray of complex, shape (3,)
        The poles of ``control.tf([1], [1, c3, c2, c1])``, with numerically split
        multiple roots merged (:func:`refine_multiple_roots`), sorted by real part.
    """
    c1, c2, c3 = (float(v) for v in c)
    roots = control.tf([1.0], [1.0, c3, c2, c1]).poles()
    return refine_multiple_roots(roots, [1.0, c3, c2, c1])


def hurwitz_check(c) -> dict:
    """Hurwitz check of ``λ³ + c3 λ² + c2 λ + c1``: roots, Routh conditions, verdict.

    The verdict is :func:`spa_mj.surface.routh_hurwitz` (the same check that
    scenario validation uses); ``roots_agree`` says whether the roots found by
    python-control tell the same (all real parts < 0 exactly when Routh holds).

    Returns
    -------
    dict
        ``c``, ``polynomial`` (coefficients, highest power first), ``roots``
        (``[re, im]`` pairs, 1/s), ``routh`` (list of ``{condition, value, ok}``;
        ``value`` is the quantity that must be > 0), ``reason``, ``is_hurwitz``,
        ``roots_agree``.
    """
    c1, c2, c3 = (float(v) for v in c)
    ok, reason = routh_hurwitz((c1, c2, c3))
    roots = hurwitz_roots((c1, c2, c3))
    stable = bool(np.all(roots.real < 0.0))
    conds = [
        {"condition": "c1 > 0", "value": c1, "ok": c1 > 0.0},
        {"condition": "c3 > 0", "value": c3, "ok": c3 > 0.0},
        {"condition": "c3*c2 > c1", "value": c3 * c2 - c1, "ok": c3 * c2 > c1},
    ]
    raw = control.tf([1.0], [1.0, c3, c2, c1]).poles()
    return {
        "c": [c1, c2, c3],
        "polynomial": [1.0, c3, c2, c1],
        "roots": _pairs(roots),
        "roots_raw": _pairs(raw),
        "routh": conds,
        "reason": reason,
        "is_hurwitz": bool(ok),
        "roots_agree": stable == bool(ok),
    }


def classify_poles(poles, zero_tol: float = 1e-6) -> dict:
    """Sort the CMD's poles into rigid-body, real and torsional modes.

    Parameters
    ----------
    poles : array_like of complex
        1/s.
    zero_tol : float
        A pole with ``|λ| <= zero_tol * max(1, max|λ|)`` is a rigid-body mode
        (``λ = 0``); a pole with ``|Im λ|`` above the same bound is oscillatory.

    Returns
    -------
    dict
        ``rigid_body``: list of ``[re, im]`` (the pole at 0; no spring to ground);
        ``real``: list of the other real poles (1/s), ``time_constants`` (s);
        ``torsional``: list of ``{pole: [re, im], wn (rad/s), zeta, wd (rad/s)}``,
        one per complex pair (upper half plane).
    """
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    tol = zero_tol * max(1.0, float(np.max(np.abs(p))) if p.size else 1.0)
    rigid = [z for z in p if abs(z) <= tol]
    rest = [z for z in p if abs(z) > tol]
    real = sorted(float(z.real) for z in rest if abs(z.imag) <= tol)
    tors = []
    for z in sorted((z for z in rest if z.imag > tol), key=lambda z: abs(z)):
        wn = abs(z)
        tors.append(
            {"pole": [float(z.real), float(z.imag)], "wn": float(wn), "zeta": float(-z.real / wn), "wd": float(z.imag)}
        )
    return {
        "rigid_body": _pairs(rigid),
        "real": real,
        "time_constants": [float(-1.0 / r) if r != 0 else math.inf for r in real],
        "torsional": tors,
    }


def dc_behaviour(sys_, zero_tol: float = 1e-6) -> dict:
    """DC behaviour of ``y/u`` of a SISO state space.

    With a simple pole at ``λ ≈ 0`` (the CMD's rigid-body mode) ``y/u ≈ K/s`` near
    ``s = 0``: ``K`` is the residue of ``C (sI − A)⁻¹ B`` at that pole, computed
    from its right and left eigenvectors, ``K = (C v)(wᴴ B)/(wᴴ v)``. For the CMD
    ``K = gr/(c11 gr² + c12)`` (rad/s per N m: the steady load speed per drive
    torque). Without a pole at 0 the static gain ``D − C A⁻¹ B`` is returned.

    Returns
    -------
    dict
        ``integrators`` (number of poles at 0), ``velocity_gain`` (rad/s per N m
        or None), ``static_gain`` (rad per N m, ``inf`` with an integrator).
    """
    import scipy.linalg

    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_.A, sys_.B, sys_.C, sys_.D))
    w_, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    tol = zero_tol * max(1.0, float(np.max(np.abs(w_))))
    zero = [i for i in range(len(w_)) if abs(w_[i]) <= tol]
    if not zero:
        g = D - C @ np.linalg.solve(A, B)
        return {"integrators": 0, "velocity_gain": None, "static_gain": float(g[0, 0])}
    K = None
    if len(zero) == 1:
        i = zero[0]
        v, w = vr[:, i], vl[:, i]
        K = float(np.real((C @ v)[0] * (w.conj() @ B)[0] / (w.conj() @ v)))
    return {"integrators": len(zero), "velocity_gain": K, "static_gain": math.inf}


def match_poles(got, expected) -> float:
    """Largest distance between two pole sets after the best one-to-one matching (1/s)."""
    from scipy.optimize import linear_sum_assignment

    a = np.atleast_1d(np.asarray(got, dtype=complex))
    b = np.atleast_1d(np.asarray(expected, dtype=complex))
    if a.size != b.size:
        raise ValueError(f"{a.size} poles vs {b.size} expected")
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(cost[r, c]))


# ---------------------------------------------------------------- the routes


def analytic_system(p: _plant.CMDParams) -> control.StateSpace:
    """The closed form of CONTROL.md §1 as a python-control ``StateSpace``."""
    A, B, C, D = _plant.state_matrices(p)
    return control.ss(A, B, C, D, inputs=["Td"], outputs=["theta2"], states=list(STATE_NAMES), name="analytic")


def python_control_system(p: _plant.CMDParams, backlash: float = 0.0, x0=None, u0: float = 0.0) -> control.StateSpace:
    """``control.linearize`` of a ``control.nlsys`` built on :func:`spa_mj.plant.dynamics`.

    Parameters
    ----------
    p : CMDParams
    backlash : float
        Dead-band width (rad) of the nonlinear model; at ``z = 0`` inside the band
        the linearization has no spring coupling.
    x0 : array_like, shape (4,), optional
        Operating point (default 0).
    u0 : float
        Operating drive torque, N m.
    """
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)

    def upd(t, x, u, params):
        return _plant.dynamics(p, x, float(u[0]), backlash=backlash)

    def out(t, x, u, params):
        return np.array([x[0]])

    nl = control.nlsys(upd, out, inputs=["Td"], states=list(STATE_NAMES), outputs=["theta2"], name="cmd_nonlinear")
    lin = control.linearize(nl, x0, [float(u0)])
    return control.ss(lin.A, lin.B, lin.C, lin.D, inputs=["Td"], outputs=["theta2"], states=list(STATE_NAMES), name="python_control")


def _require_no_callbacks() -> None:
    import mujoco

    names = ("control", "act_dyn", "act_gain", "act_bias", "passive")
    busy = [n for n in names if getattr(mujoco, f"get_mjcb_{n}")() is not None]
    if busy:
        raise RuntimeError(
            "MuJoCo callbacks are installed in this process (" + ", ".join(f"mjcb_{n}" for n in busy) + "): "
            "finite differences would include a controller; linearize outside a running simulation"
        )


def _mujoco_setup(scenario, timestep: float | None = None):
    """Compiled passive model (``n_act = 0``), data, paper permutation ``T`` and drive dof."""
    import mujoco

    from .engines import mujoco as mjeng

    _require_no_callbacks()
    m = mjeng.compile_model(scenario, n_act=0)
    if timestep is not None:
        m.opt.timestep = float(timestep)
    d = mujoco.MjData(m)
    if m.nq != m.nv or m.nv != 2:
        raise RuntimeError(f"models/cmd.xml: expected two hinge joints, found nq = {m.nq}, nv = {m.nv}")
    ql, vl, qd, vd = mjeng.paper_indices(m)
    nv = m.nv
    T = np.zeros((4, 2 * nv))  # x = T [qpos; qvel]
    for row, col in enumerate((ql, nv + vl, qd, nv + vd)):
        T[row, col] = 1.0
    return m, d, T, vd, mjeng


def _load_state(mjeng, m, d, x, tau: float, drive_dof: int) -> None:
    import mujoco

    mujoco.mj_resetData(m, d)
    mjeng.set_state(m, d, x)
    d.qfrc_applied[:] = 0.0
    d.qfrc_applied[drive_dof] = tau


def mujoco_system(scenario, x0=None, u0: float = 0.0, eps: float = 1e-6) -> tuple[control.StateSpace, dict]:
    """Continuous-time ``A``, ``B`` of models/cmd.xml by central differences of ``qacc``.

    ``A_mj = [[0, I], [∂qacc/∂qpos, ∂qacc/∂qvel]]`` and ``B_mj = [0; ∂qacc/∂τ]``
    (``τ`` a torque in ``d.qfrc_applied`` on the drive dof: the ``motor`` actuator
    is a user-callback actuator and produces nothing without callbacks), in
    MuJoCo's ``[qpos, qvel]`` order, then ``A = T A_mj Tᵀ``, ``B = T B_mj`` with the
    permutation ``T`` from :func:`spa_mj.engines.mujoco.paper_indices`.

    Parameters
    ----------
    scenario : Scenario
    x0 : array_like, shape (4,), optional
        Operating point, paper order (default 0).
    u0 : float
        Operating drive torque, N m.
    eps : float
        Central-difference step (rad, rad/s, N m).

    Returns
    -------
    sys : control.StateSpace
        Paper order.
    info : dict
        ``A_native``, ``B_native`` (MuJoCo order), ``native_order``,
        ``actuator_force_max`` (must be 0), ``timestep``, ``integrator``.
    """
    import mujoco

    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    m, d, T, vd, mjeng = _mujoco_setup(scenario)
    nv = m.nv
    q0 = T.T @ x0  # [qpos; qvel]
    act_max = 0.0

    def qacc(z, tau):
        nonlocal act_max
        _load_state(mjeng, m, d, T @ z, tau, vd)
        mujoco.mj_forward(m, d)
        if m.nu:
            act_max = max(act_max, float(np.max(np.abs(d.actuator_force))))
        return d.qacc.copy()

    J = np.zeros((nv, 2 * nv))
    for j in range(2 * nv):
        e = np.zeros(2 * nv)
        e[j] = eps
        J[:, j] = (qacc(q0 + e, u0) - qacc(q0 - e, u0)) / (2 * eps)
    b = (qacc(q0, u0 + eps) - qacc(q0, u0 - eps)) / (2 * eps)
    A_mj = np.zeros((2 * nv, 2 * nv))
    A_mj[:nv, nv:] = np.eye(nv)
    A_mj[nv:, :] = J
    B_mj = np.zeros((2 * nv, 1))
    B_mj[nv:, 0] = b
    A = T @ A_mj @ T.T
    B = T @ B_mj
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    sys_ = control.ss(A, B, C, np.zeros((1, 1)), inputs=["Td"], outputs=["theta2"], states=list(STATE_NAMES), name="mujoco")
    jn = [m.joint(i).name for i in range(m.njnt)]
    info = {
        "A_native": _mat(A_mj),
        "B_native": _mat(B_mj),
        "native_order": [f"qpos[{n}]" for n in jn] + [f"qvel[{n}]" for n in jn],
        "actuator_force_max": act_max,
        "fd_step": eps,
    }
    return sys_, info


def semi_implicit_map(A, B, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of MuJoCo's Euler (implicit damping) / implicitfast for a linear CMD.

    With ``x`` in the paper's order split into positions ``q = (x1, x3)`` and
    velocities ``v = (x2, x4)``, ``v' = K q + Dv v + Bv u``::

        v+ = v + G (K q + Dv v + Bv u),   G = h (I − h Dv)⁻¹
        q+ = q + h v+

    Returns
    -------
    Ad, Bd : ndarray, shapes (4, 4), (4, 1)
        Paper order.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    qi, vi = [0, 2], [1, 3]
    K = A[np.ix_(vi, qi)]
    Dv = A[np.ix_(vi, vi)]
    Bv = B[vi, :]
    G = h * np.linalg.inv(np.eye(2) - h * Dv)
    Ad = np.zeros((4, 4))
    Bd = np.zeros((4, B.shape[1]))
    Ad[np.ix_(vi, qi)] = G @ K
    Ad[np.ix_(vi, vi)] = np.eye(2) + G @ Dv
    Ad[np.ix_(qi, qi)] = np.eye(2) + h * G @ K
    Ad[np.ix_(qi, vi)] = h * (np.eye(2) + G @ Dv)
    Bd[vi, :] = G @ Bv
    Bd[qi, :] = h * G @ Bv
    return Ad, Bd


def mujoco_transition(scenario, timestep: float | None = None, x0=None, u0: float = 0.0, eps: float = 1e-6) -> dict:
    """``mjd_transitionFD`` at ``timestep`` (default the scenario's), compared with ``c2d``.

    ``Ad`` is MuJoCo's ``mjd_transitionFD`` (centred) mapped to the paper's order;
    ``Bd`` (per N m of drive torque) is the centred difference of one ``mj_step``
    w.r.t. ``d.qfrc_applied`` on the drive dof (the user actuator has no ``ctrl``
    gain, so transitionFD's ``B`` is zero). References: ``control.c2d`` (zoh) of
    the analytic model, and :func:`semi_implicit_map` of the analytic ``A``, ``B``.

    Returns
    -------
    dict
        ``available`` (False under RK4, which transitionFD refuses, with
        ``reason``), ``timestep`` (s), ``integrator``, ``Ad``, ``Bd``,
        ``Ad_c2d``, ``Bd_c2d``, ``rel_error_A_vs_c2d``
        (``max|ΔAd| / max|Ad_c2d − I|``), ``rel_error_B_vs_c2d``
        (``max|ΔBd| / max|Bd_c2d|``), ``rel_error_vs_scheme`` (the same measures
        against :func:`semi_implicit_map`).
    """
    import mujoco

    integ = scenario.sim.integrator
    h = float(scenario.sim.timestep if timestep is None else timestep)
    if integ == "RK4":
        return {"available": False, "timestep": h, "integrator": integ, "reason": "mjd_transitionFD refuses the RK4 integrator"}
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    m, d, T, vd, mjeng = _mujoco_setup(scenario, timestep=h)
    n = 2 * m.nv
    _load_state(mjeng, m, d, x0, u0, vd)
    mujoco.mj_forward(m, d)
    A_mj = np.zeros((n + m.na, n + m.na))
    B_mj = np.zeros((n + m.na, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, A_mj, B_mj, None, None)
    Ad = T @ A_mj[:n, :n] @ T.T

    def step(tau):
        _load_state(mjeng, m, d, x0, tau, vd)
        mujoco.mj_step(m, d)
        return mjeng.state_from_data(m, d)

    Bd = ((step(u0 + eps) - step(u0 - eps)) / (2 * eps)).reshape(4, 1)
    an = analytic_system(scenario.plant.params)
    dz = control.c2d(an, h, method="zoh")
    Ad_ref, Bd_ref = np.asarray(dz.A), np.asarray(dz.B)
    Ad_si, Bd_si = semi_implicit_map(an.A, an.B, h)
    I = np.eye(4)

    def errs(Ar, Br):
        return (
            float(np.max(np.abs(Ad - Ar)) / np.max(np.abs(Ar - I))),
            float(np.max(np.abs(Bd - Br)) / np.max(np.abs(Br))),
        )

    eA, eB = errs(Ad_ref, Bd_ref)
    sA, sB = errs(Ad_si, Bd_si)
    return {
        "available": True,
        "timestep": h,
        "integrator": integ,
        "Ad": _mat(Ad),
        "Bd": _mat(Bd),
        "Ad_c2d": _mat(Ad_ref),
        "Bd_c2d": _mat(Bd_ref),
        "rel_error_A_vs_c2d": eA,
        "rel_error_B_vs_c2d": eB,
        "rel_error_vs_scheme": {"A": sA, "B": sB},
    }


def transition_check(scenario, timesteps=ORDER_TIMESTEPS) -> dict:
    """Discrete comparison at the scenario's timestep plus the measured order.

    Returns
    -------
    dict
        :func:`mujoco_transition` at the scenario's timestep, plus
        ``expected_order`` (1: relative difference ``O(h)``),
        ``expected_order_text``, and ``order_check``: the relative ``A`` and ``B``
        differences at each of ``timesteps`` (s) and the measured slopes
        ``log(e1/e2)/log(h1/h2)``.
    """
    out = mujoco_transition(scenario)
    out["expected_order"] = 1
    out["expected_order_text"] = (
        f"{scenario.sim.integrator} is a first-order (semi-implicit) scheme: Ad - expm(A h) = O(h^2) per step "
        "while Ad - I = O(h), so the relative difference to c2d (zoh) is O(h): "
        "10x smaller timestep -> 10x smaller difference"
    )
    if not out["available"]:
        return out
    h1, h2 = (float(h) for h in timesteps)
    r1, r2 = mujoco_transition(scenario, h1), mujoco_transition(scenario, h2)
    slope = lambda a, b: float(math.log(a / b) / math.log(h1 / h2)) if a > 0 and b > 0 else math.nan  # noqa: E731
    out["order_check"] = {
        "timesteps": [h1, h2],
        "rel_error_A": [r1["rel_error_A_vs_c2d"], r2["rel_error_A_vs_c2d"]],
        "rel_error_B": [r1["rel_error_B_vs_c2d"], r2["rel_error_B_vs_c2d"]],
        "measured_order_A": slope(r1["rel_error_A_vs_c2d"], r2["rel_error_A_vs_c2d"]),
        "measured_order_B": slope(r1["rel_error_B_vs_c2d"], r2["rel_error_B_vs_c2d"]),
    }
    return out


def closed_loop_ideal(scenario, eps: float | None = None) -> dict:
    """The CMD under the ideal controller (CONTROL.md §4), linearized by python-control.

    The loop is made autonomous by a reference of zero amplitude (``xd ≡ 0``), so
    ``x = 0`` is its equilibrium; the controller is the object of
    :func:`spa_mj.assemble.make_controller` with ``controller.kind = "ideal"``
    (nominal model of the scenario) and the plant is :func:`spa_mj.plant.dynamics`
    with the scenario's plant and backlash. The ``nlsys`` has one input, a torque
    ``w`` (N m) added on the drive, and output ``θ2``. With plant = nominal the
    output obeys ``s' = −s/ε`` and ``e0''' + c3 e0'' + c2 e0' + c1 e0 = s``, so the
    characteristic polynomial is ``(λ³ + c3 λ² + c2 λ + c1)(λ + 1/ε)``.

    The triple root of the paper's ``(λ + 3)³`` is ill-conditioned (a relative
    perturbation δ of the matrix moves it by about ``3 δ^(1/3)``), so the
    characteristic polynomial coefficients are compared as well as the poles.

    Returns
    -------
    dict
        ``eps`` (s), ``A``, ``B``, ``poles``, ``expected_poles`` (Hurwitz roots and
        ``−1/ε``), ``max_pole_error`` (1/s, after best matching),
        ``charpoly``, ``expected_charpoly``, ``max_rel_charpoly_error``,
        ``nominal_equals_plant``.
    """
    from .assemble import make_controller
    from .controllers.base import EMPTY
    from .signals import SineReference

    e = float(scenario.controller.eps if eps is None else eps)
    cc = dataclasses.replace(scenario.controller, kind="ideal", eps=e)
    sc = scenario.replace(controller=cc)
    ctrl = make_controller(sc, SineReference(0.0, scenario.reference.frequency))
    p = scenario.plant.params
    b = scenario.plant.backlash

    def upd(t, x, u, params):
        return _plant.dynamics(p, x, ctrl.u(t, x, EMPTY) + float(u[0]), backlash=b)

    def out(t, x, u, params):
        return np.array([x[0]])

    nl = control.nlsys(upd, out, inputs=["w"], states=list(STATE_NAMES), outputs=["theta2"], name="cmd_ideal_loop")
    lin = control.linearize(nl, np.zeros(4), [0.0])
    A = np.asarray(lin.A)
    poly = np.real(np.poly(A))
    raw = np.linalg.eigvals(A)
    poles = refine_multiple_roots(raw, poly)
    c1, c2, c3 = scenario.controller.c
    expected = np.concatenate([hurwitz_roots((c1, c2, c3)), [-1.0 / e]])
    expected_poly = np.polymul([1.0, c3, c2, c1], [1.0, 1.0 / e])
    return {
        "eps": e,
        "A": _mat(A),
        "B": _mat(lin.B),
        "poles": _pairs(poles),
        "poles_raw": _pairs(raw),
        "expected_poles": _pairs(expected),
        "max_pole_error": match_poles(poles, expected),
        "charpoly": [float(v) for v in poly],
        "expected_charpoly": [float(v) for v in expected_poly],
        "max_rel_charpoly_error": float(np.max(np.abs(poly - expected_poly) / np.abs(expected_poly))),
        "nominal_equals_plant": scenario.nominal == p,
    }


def caveats(scenario) -> list[str]:
    """What the linearization means when the scenario is not the linear CMD."""
    pl = scenario.plant
    out = []
    if pl.backlash > 0:
        out.append(
            f"backlash = {pl.backlash:g} rad: at z = 0 the spring sits inside the dead band, so the "
            "python_control and mujoco linearizations there have no spring coupling (k -> 0: two free "
            "inertias); the analytic route is the backlash-free closed form. Neither is the plant's "
            "behaviour outside the band (|z| > b/2), where the slope is k again. The transitionFD "
            "comparison and the ideal closed loop at x = 0 (no input path to theta2 there) are "
            "likewise the in-band, uncoupled linearization, not the Hurwitz design."
        )
    if pl.drive_friction > 0 or pl.load_friction > 0:
        out.append(
            f"Coulomb friction (drive {pl.drive_friction:g} N m, load {pl.load_friction:g} N m): at rest "
            "the mujoco finite differences see the stick regime (the friction constraint holds the shaft, "
            "softened by solref/solimp), not the sliding plant; the analytic and python_control routes "
            "(and the ideal closed loop) have no friction model, so their mismatch with mujoco is the "
            "friction constraint, not an error."
        )
    if scenario.nominal != pl.params:
        out.append(
            "the controller's nominal model differs from the plant: the ideal closed loop's poles are not "
            "exactly the Hurwitz roots and -1/eps (expected_poles assume plant = nominal)."
        )
    return out


# -------------------------------------------------------------------- report


def transfer_zeros(sys_, tol: float = 1e-12) -> tuple[list[complex], bool]:
    """Finite transmission zeros of SISO ``y/u`` and whether ``y/u`` is identically 0.

    ``y/u ≡ 0`` (all Markov parameters ``C Aᵏ B``, k < n, and ``D`` zero to ``tol``
    relative) happens when the dead band removes the coupling: then zeros are
    meaningless and an empty list is returned with ``True``.
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_.A, sys_.B, sys_.C, sys_.D))
    n = A.shape[0]
    an = max(1.0, float(np.max(np.abs(A))))
    scale = max(float(np.max(np.abs(B))), 1e-300) * max(float(np.max(np.abs(C))), 1e-300)
    mk, Ak = [float(np.max(np.abs(D)))], np.eye(n)
    ok = mk[0] <= tol * scale
    for k in range(n):
        if abs((C @ Ak @ B)[0, 0]) > tol * scale * an**k:
            ok = False
            break
        Ak = Ak @ A
    if ok:
        return [], True
    z = np.atleast_1d(sys_.zeros())
    return [complex(v) for v in z if np.isfinite(v)], False


def _route_entry(sys_, ref, method: str) -> dict:
    poles = sys_.poles()
    zeros, null = transfer_zeros(sys_)
    entry = {
        "method": method,
        "A": _mat(sys_.A),
        "B": _mat(sys_.B),
        "C": _mat(sys_.C),
        "D": _mat(sys_.D),
        "poles": _pairs(poles),
        "pole_classes": classify_poles(poles),
        "zeros": _pairs(zeros) if zeros else [],
        "transfer_identically_zero": null,
        "dc": dc_behaviour(sys_),
    }
    if ref is not None:
        eA = rel_entry_error(sys_.A, ref.A)
        eB = rel_entry_error(sys_.B, ref.B)
        entry["rel_error_A"] = eA
        entry["rel_error_B"] = eB
        entry["max_rel_error"] = max(eA, eB)
    return entry


def _jsonable(o):
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    if isinstance(o, (np.floating,)):
        return _jsonable(float(o))
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def report(scenario, x0=None, u0: float = 0.0, _systems: dict | None = None) -> dict:
    """The JSON-able linearization report of ``scenario`` (what ``--json`` prints).

    Keys (units SI; poles, roots and zeros as ``[re, im]`` pairs in 1/s):

    ``schema``
        ``"spa_mj.linearize/1"``.
    ``scenario``, ``plant``
        The scenario's source and its ``[plant]`` table.
    ``operating_point``
        ``{"x": [4 floats, paper order], "u": drive torque N m}``.
    ``state_order``, ``input``, ``output``
        ``["theta2", "theta2_dot", "theta1", "theta1_dot"]``, ``Td``, ``theta2``.
    ``torsional_frequency_undamped``
        ``sqrt(k (1/Jl + 1/(gr² Jd)))``, rad/s.
    ``velocity_gain_closed_form``
        ``gr/(c11 gr² + c12)``: steady ``θ2'`` per N m of ``Td``, rad/s per N m.
    ``routes.{analytic, python_control, mujoco}``
        ``method``; ``A`` (4×4), ``B`` (4×1), ``C``, ``D``; ``poles``;
        ``pole_classes`` (:func:`classify_poles`: ``rigid_body``, ``real``,
        ``time_constants``, ``torsional`` with ``pole``, ``wn``, ``zeta``, ``wd``);
        ``zeros`` of ``y/u``; ``transfer_identically_zero``; ``dc``
        (:func:`dc_behaviour`: ``integrators``, ``velocity_gain``,
        ``static_gain``); for python_control and mujoco also ``rel_error_A``,
        ``rel_error_B``, ``max_rel_error`` against analytic; mujoco also
        ``A_native``, ``B_native``, ``native_order`` (MuJoCo's joint order),
        ``actuator_force_max`` (0: no controller in the differences), ``fd_step``.
        A route that could not be computed has ``available: false`` and ``error``.
    ``max_rel_error``
        ``{"python_control": float, "mujoco": float}``;
        ``max_rel_error_definition`` says what it is (:func:`rel_entry_error`).
    ``transition_fd``
        :func:`transition_check`: ``available``, ``timestep``, ``integrator``,
        ``Ad``, ``Bd`` (MuJoCo, paper order), ``Ad_c2d``, ``Bd_c2d``,
        ``rel_error_A_vs_c2d``, ``rel_error_B_vs_c2d``, ``rel_error_vs_scheme``,
        ``expected_order`` (1), ``expected_order_text``, ``order_check``
        (``timesteps``, ``rel_error_A``, ``rel_error_B``, ``measured_order_A``,
        ``measured_order_B``); under RK4 ``available: false`` and ``reason``.
    ``hurwitz``
        :func:`hurwitz_check`: ``c``, ``polynomial``, ``roots``, ``roots_raw``,
        ``routh``, ``reason``, ``is_hurwitz``, ``roots_agree``.
    ``closed_loop_ideal``
        :func:`closed_loop_ideal`: ``eps``, ``A``, ``B``, ``poles``, ``poles_raw``,
        ``expected_poles``, ``max_pole_error``, ``charpoly``,
        ``expected_charpoly``, ``max_rel_charpoly_error``, ``nominal_equals_plant``.
    ``caveats``
        List of strings (:func:`caveats`): backlash, friction, nominal ≠ plant.
    ``figure``
        Path of ``bode.png`` (only in ``linearize.json`` / output with ``--out``).

    Non-finite floats are written as the strings ``"inf"``/``"-inf"`` (``null`` for NaN).

    Parameters
    ----------
    scenario : Scenario
    x0 : array_like, shape (4,), optional
        Operating point in the paper's order (default 0).
    u0 : float
        Operating drive torque, N m.
    """
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    p = scenario.plant.params
    an = analytic_system(p)
    pc = python_control_system(p, scenario.plant.backlash, x0, u0)
    doc: dict = {
        "schema": "spa_mj.linearize/1",
        "scenario": scenario.source,
        "plant": dataclasses.asdict(scenario.plant),
        "operating_point": {"x": [float(v) for v in x0], "u": float(u0)},
        "state_order": list(STATE_NAMES),
        "input": "Td (N m, drive torque)",
        "output": "theta2 (rad, load angle)",
        "torsional_frequency_undamped": _plant.torsional_frequency(p),
        "velocity_gain_closed_form": p.gr / (p.c11 * p.gr**2 + p.c12),
        "routes": {
            "analytic": _route_entry(an, None, "closed form of CONTROL.md section 1 (spa_mj.plant.state_matrices)"),
            "python_control": _route_entry(pc, an, "control.linearize of control.nlsys(spa_mj.plant.dynamics)"),
        },
        "max_rel_error_definition": REL_ERROR_DEFINITION,
    }
    systems = {"analytic": an, "python_control": pc}
    try:
        mj, info = mujoco_system(scenario, x0, u0)
    except Exception as exc:  # MuJoCo missing or refusing: report, do not hide
        doc["routes"]["mujoco"] = {"available": False, "error": f"{exc.__class__.__name__}: {exc}"}
    else:
        entry = _route_entry(mj, an, "central differences of qacc through mj_forward on models/cmd.xml, mapped to paper order")
        entry.update(info)
        doc["routes"]["mujoco"] = entry
        systems["mujoco"] = mj
        try:
            doc["transition_fd"] = transition_check(scenario)
        except Exception as exc:
            doc["transition_fd"] = {"available": False, "reason": f"{exc.__class__.__name__}: {exc}"}
    doc["max_rel_error"] = {
        k: doc["routes"][k].get("max_rel_error") for k in ("python_control", "mujoco")
    }
    doc["hurwitz"] = hurwitz_check(scenario.controller.c)
    if doc["hurwitz"]["is_hurwitz"]:
        doc["closed_loop_ideal"] = closed_loop_ideal(scenario)
    else:
        doc["closed_loop_ideal"] = {"eps": scenario.controller.eps, "poles": None, "reason": doc["hurwitz"]["reason"]}
    doc["caveats"] = caveats(scenario)
    if _systems is not None:
        _systems.update(systems)
    return _jsonable(doc)


def _fmt_c(z) -> str:
    re, im = z
    if abs(im) < 1e-12 * max(1.0, abs(re)):
        return f"{re:.6g}"
    return f"{re:.6g} {'+' if im >= 0 else '-'} {abs(im):.6g}j"


def format_report(doc: dict) -> str:
    """The human-readable side-by-side text of a :func:`report` document."""
    routes = [r for r in ("analytic", "python_control", "mujoco") if r in doc["routes"]]
    lines = []
    op = doc["operating_point"]
    lines.append(f"spa-mj linearize: {doc['scenario']}")
    lines.append(f"operating point x = {op['x']}, u = {op['u']:g} N m; state order {doc['state_order']}")
    lines.append("")
    w = 13
    labels = ("x1 th2", "x2 th2'", "x3 th1", "x4 th1'")
    avail = [r for r in routes if "A" in doc["routes"][r]]
    head = "         " + " | ".join(f"{r:^{4 * w}}" for r in avail)
    for name in ("A", "B"):
        lines.append(f"{name}:")
        lines.append(head)
        for i in range(4):
            cells = []
            for r in avail:
                row = doc["routes"][r][name][i]
                cells.append("".join(f"{v:>{w}.6g}" for v in row).ljust(4 * w))
            lines.append(f"  {labels[i]:<7}" + " | ".join(cells))
        lines.append("")
    lines.append(f"{'':18}" + "".join(f"{r:>26}" for r in avail))

    def row(label, f):
        lines.append(f"{label:<18}" + "".join(f"{f(doc['routes'][r]):>26}" for r in avail))

    def tors(e, key):
        t = e["pole_classes"]["torsional"]
        return f"{t[0][key]:.6g}" if t else "-"

    row("rigid-body pole", lambda e: ", ".join(_fmt_c(z) for z in e["pole_classes"]["rigid_body"]) or "-")
    row("real pole", lambda e: ", ".join(f"{v:.6g}" for v in e["pole_classes"]["real"]) or "-")
    row("torsional pair", lambda e: (_fmt_c(e["pole_classes"]["torsional"][0]["pole"]) if e["pole_classes"]["torsional"] else "-"))
    row("  wn (rad/s)", lambda e: tors(e, "wn"))
    row("  zeta", lambda e: tors(e, "zeta"))
    def dc(e):
        if e["transfer_identically_zero"]:
            return "y/u = 0 (uncoupled)"
        if e["dc"]["velocity_gain"] is not None:
            return f"{e['dc']['velocity_gain']:.6g}"
        return f"{e['dc']['integrators']} integrators" if e["dc"]["integrators"] else f"static {e['dc']['static_gain']:.6g}"

    row("zeros of y/u", lambda e: "-" if e["transfer_identically_zero"] else (", ".join(_fmt_c(z) for z in e["zeros"]) or "none"))
    row("y/u ~ K/s, K", dc)
    row("max rel error", lambda e: f"{e['max_rel_error']:.2e}" if "max_rel_error" in e else "(reference)")
    for r in routes:
        if "error" in doc["routes"][r]:
            lines.append(f"{r}: not available ({doc['routes'][r]['error']})")
    lines.append(
        f"undamped torsional frequency sqrt(k(1/Jl + 1/(gr^2 Jd))) = {doc['torsional_frequency_undamped']:.6g} rad/s; "
        f"K = gr/(c11 gr^2 + c12) = {doc['velocity_gain_closed_form']:.6g} rad/s per N m"
    )
    lines.append(f"relative error: {doc['max_rel_error_definition']}")
    tf = doc.get("transition_fd")
    if tf:
        lines.append("")
        if tf.get("available"):
            lines.append(
                f"mjd_transitionFD ({tf['integrator']}, h = {tf['timestep']:g} s) vs control.c2d(analytic, zoh): "
                f"rel diff A {tf['rel_error_A_vs_c2d']:.3e}, B {tf['rel_error_B_vs_c2d']:.3e}"
            )
            lines.append(f"  expected order: {tf['expected_order_text']}")
            oc = tf.get("order_check")
            if oc:
                lines.append(
                    f"  measured: h = {oc['timesteps'][0]:g} -> A {oc['rel_error_A'][0]:.3e}, B {oc['rel_error_B'][0]:.3e}; "
                    f"h = {oc['timesteps'][1]:g} -> A {oc['rel_error_A'][1]:.3e}, B {oc['rel_error_B'][1]:.3e}; "
                    f"order A {oc['measured_order_A']:.3f}, B {oc['measured_order_B']:.3f}"
                )
            s = tf["rel_error_vs_scheme"]
            lines.append(f"  vs the exact semi-implicit Euler map of the analytic model: A {s['A']:.2e}, B {s['B']:.2e}")
        else:
            lines.append(f"mjd_transitionFD: not available ({tf.get('reason')})")
    hz = doc["hurwitz"]
    lines.append("")
    c1, c2, c3 = hz["c"]
    lines.append(f"Hurwitz: l^3 + {c3:g} l^2 + {c2:g} l + {c1:g}; roots (python-control): " + ", ".join(_fmt_c(z) for z in hz["roots"]))
    lines.append("  Routh: " + "; ".join(f"{r['condition']} ({r['value']:g}) {'ok' if r['ok'] else 'FAILS'}" for r in hz["routh"]))
    lines.append(f"  verdict: {'Hurwitz' if hz['is_hurwitz'] else 'NOT Hurwitz: ' + hz['reason']}")
    cl = doc["closed_loop_ideal"]
    if cl.get("poles") is not None:
        lines.append(
            f"closed loop, ideal controller, eps = {cl['eps']:g} s: poles " + ", ".join(_fmt_c(z) for z in cl["poles"])
        )
        lines.append(
            "  expected (Hurwitz roots, -1/eps): " + ", ".join(_fmt_c(z) for z in cl["expected_poles"])
            + f"; max pole distance {cl['max_pole_error']:.2e}, char. polynomial rel error {cl['max_rel_charpoly_error']:.2e}"
        )
    for c in doc["caveats"]:
        lines.append(f"CAVEAT: {c}")
    if doc.get("figure"):
        lines.append(f"Bode figure: {doc['figure']}")
    return "\n".join(lines)


def bode_figure(systems: dict, path: Path, title: str = "") -> Path:
    """Bode plot of ``y/u`` overlaying the routes (analytic solid, MuJoCo dashed); PNG, atomic."""
    from .plots import pyplot

    plt = pyplot()

    omega = np.logspace(-2, 3.5, 800)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    styles = {"analytic": dict(color="k", lw=2.5), "python_control": dict(color="tab:green", ls=":", lw=1.5),
              "mujoco": dict(color="tab:red", ls="--", lw=1.5)}
    for name, sys_ in systems.items():
        r = control.frequency_response(sys_, omega)
        mag = np.asarray(r.magnitude).ravel()
        ph = np.unwrap(np.asarray(r.phase).ravel())
        with np.errstate(divide="ignore"):
            db = 20 * np.log10(mag)  # y/u ≡ 0 (dead band) gives -inf: not drawn
        ax1.semilogx(omega, db, label=name, **styles.get(name, {}))
        ax2.semilogx(omega, np.degrees(ph), label=name, **styles.get(name, {}))
    ax1.set_ylabel("|θ2/Td| (dB, rad per N m)")
    ax2.set_ylabel("phase (deg)")
    ax2.set_xlabel("ω (rad/s)")
    ax1.legend()
    ax1.grid(True, which="both", alpha=0.3)
    ax2.grid(True, which="both", alpha=0.3)
    ax1.set_title(title or "CMD linearizations, y = θ2, u = Td")
    fig.tight_layout()
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png", dpi=110)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def main(scenario, as_json: bool = False, out: Path | None = None) -> int:
    """``spa-mj linearize``: print the report (or only JSON), write ``out`` files.

    Parameters
    ----------
    scenario : Scenario
        Already validated (non-Hurwitz gains are refused by scenario loading).
    as_json : bool
        Print only the JSON document on stdout.
    out : pathlib.Path, optional
        Folder (created) for ``bode.png`` and ``linearize.json``, written atomically.

    Returns
    -------
    int
        0, or 1 when the MuJoCo route could not be computed (the report says why).
    """
    systems: dict = {}
    doc = report(scenario, _systems=systems)
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        bode_figure({k: systems[k] for k in ("analytic", "mujoco", "python_control") if k in systems}, out / "bode.png",
                    f"CMD y/u: analytic vs MuJoCo ({scenario.source})")
        doc["figure"] = str(out / "bode.png")
        write_text_atomic(out / "linearize.json", json.dumps(doc, indent=2) + "\n")
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2) + "\n")
    else:
        print(format_report(doc))
    ok = "A" in doc["routes"].get("mujoco", {})
    if not ok:
        print(f"spa-mj linearize: mujoco route failed: {doc['routes']['mujoco'].get('error')}", file=sys.stderr)
    return 0 if ok else 1
