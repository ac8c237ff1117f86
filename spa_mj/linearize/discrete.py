"""The discrete-time check: MuJoCo's one-step map against ``control.c2d``.

``mjd_transitionFD`` at the model's timestep is compared with the zero-order
hold discretization of the analytic model, and with the exact one-step map of
MuJoCo's scheme (:func:`semi_implicit_map`). docs/linearize.md ("Discrete-time
check") states the expected order and why:

MuJoCo's ``Euler`` is semi-implicit (velocity first, with joint damping treated
implicitly, then position with the new velocity); ``implicitfast`` treats the
velocity-dependent (damping) forces implicitly in the same way. Both are first
order: one step reproduces ``expm(A h)`` up to ``O(h²)``, while ``Ad − I`` is
``O(h)``. So ``max|Ad_mj − Ad_zoh| / max|Ad_zoh − I|`` and
``max|Bd_mj − Bd_zoh| / max|Bd_zoh|`` are ``O(h)``: a tenfold smaller timestep
gives a tenfold smaller relative difference. ``mjd_transitionFD`` refuses RK4.
"""

from __future__ import annotations

import math

import control
import numpy as np

from spa_mj.linearize.numerics import mat
from spa_mj.linearize.routes import analytic_system, load_state, passive_model

__all__ = ["ORDER_TIMESTEPS", "EXPECTED_ORDER", "semi_implicit_map", "mujoco_transition", "transition_check"]

#: Timesteps (s) of the measured order check of the discrete comparison.
ORDER_TIMESTEPS = (1e-4, 1e-5)

#: Order in h of the relative difference between MuJoCo's step and c2d (zoh).
EXPECTED_ORDER = 1


def semi_implicit_map(A, B, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of MuJoCo's Euler (implicit damping) / implicitfast for a linear CMD.

    With ``x`` in the paper's order split into positions ``q = (x1, x3)`` and
    velocities ``v = (x2, x4)``, ``v' = K q + Dv v + Bv u``::

        v+ = v + G (K q + Dv v + Bv u),   G = h (I − h Dv)⁻¹
        q+ = q + h v+

    Parameters
    ----------
    A, B : array_like, shapes (4, 4), (4, m)
        Continuous-time matrices, paper order.
    h : float
        Timestep, s.

    Returns
    -------
    Ad, Bd : ndarray, shapes (4, 4), (4, m)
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

    Parameters
    ----------
    scenario : Scenario
    timestep : float, optional
        s.
    x0 : array_like, shape (4,), optional
        Operating point, paper order (default 0).
    u0 : float
        Operating drive torque, N m.
    eps : float
        Finite-difference step (rad, rad/s, N m).

    Returns
    -------
    dict
        ``available`` (False under RK4, which transitionFD refuses, with
        ``reason``), ``timestep`` (s), ``integrator``, ``Ad``, ``Bd``,
        ``Ad_c2d``, ``Bd_c2d``, ``rel_error_A_vs_c2d``
        (``max|ΔAd| / max|Ad_c2d − I|``), ``rel_error_B_vs_c2d``
        (``max|ΔBd| / max|Bd_c2d|``), ``rel_error_vs_scheme`` (the same measures
        against :func:`semi_implicit_map`, keys ``A`` and ``B``).
    """
    import mujoco

    integ = scenario.sim.integrator
    h = float(scenario.sim.timestep if timestep is None else timestep)
    if integ == "RK4":
        return {"available": False, "timestep": h, "integrator": integ, "reason": "mjd_transitionFD refuses the RK4 integrator"}
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    mm = passive_model(scenario, timestep=h)
    m, d, T = mm.m, mm.d, mm.T
    n = 2 * m.nv
    load_state(mm, x0, u0)
    mujoco.mj_forward(m, d)
    A_mj = np.zeros((n + m.na, n + m.na))
    B_mj = np.zeros((n + m.na, m.nu))
    mujoco.mjd_transitionFD(m, d, eps, True, A_mj, B_mj, None, None)
    Ad = T @ A_mj[:n, :n] @ T.T

    def step(tau):
        load_state(mm, x0, tau)
        mujoco.mj_step(m, d)
        return mm.state_from_data(m, d)

    Bd = ((step(u0 + eps) - step(u0 - eps)) / (2 * eps)).reshape(4, 1)
    an = analytic_system(scenario.plant.model.params)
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
        "Ad": mat(Ad),
        "Bd": mat(Bd),
        "Ad_c2d": mat(Ad_ref),
        "Bd_c2d": mat(Bd_ref),
        "rel_error_A_vs_c2d": eA,
        "rel_error_B_vs_c2d": eB,
        "rel_error_vs_scheme": {"A": sA, "B": sB},
    }


def _slope(e1: float, e2: float, h1: float, h2: float) -> float:
    """Measured order ``log(e1/e2)/log(h1/h2)`` (NaN unless both errors are positive)."""
    return float(math.log(e1 / e2) / math.log(h1 / h2)) if e1 > 0 and e2 > 0 else math.nan


def transition_check(scenario, timesteps=ORDER_TIMESTEPS) -> dict:
    """Discrete comparison at the scenario's timestep plus the measured order.

    Parameters
    ----------
    scenario : Scenario
    timesteps : pair of float
        The two timesteps (s) of the order measurement.

    Returns
    -------
    dict
        :func:`mujoco_transition` at the scenario's timestep, plus
        ``expected_order`` (:data:`EXPECTED_ORDER`: relative difference ``O(h)``),
        ``expected_order_text``, and ``order_check``: the relative ``A`` and ``B``
        differences at each of ``timesteps`` (s) and the measured slopes
        ``measured_order_A``, ``measured_order_B`` (``log(e1/e2)/log(h1/h2)``).
    """
    if scenario.sim.integrator == "RK4":
        # transitionFD refuses RK4 (the default integrator): check the same model and
        # timestep under Euler, which is what transitionFD can linearize, and say so.
        import dataclasses

        euler = scenario.replace(sim=dataclasses.replace(scenario.sim, integrator="Euler"))
        out = transition_check(euler, timesteps)
        out["scenario_integrator"] = "RK4"
        out["note"] = ("mjd_transitionFD refuses the scenario's RK4 integrator: the discrete check uses Euler "
                       "on the same model and timestep")
        return out
    out = mujoco_transition(scenario)
    out["expected_order"] = EXPECTED_ORDER
    out["expected_order_text"] = (
        f"{scenario.sim.integrator} is a first-order (semi-implicit) scheme: Ad - expm(A h) = O(h^2) per step "
        "while Ad - I = O(h), so the relative difference to c2d (zoh) is O(h): "
        "10x smaller timestep -> 10x smaller difference"
    )
    if not out["available"]:
        return out
    h1, h2 = (float(h) for h in timesteps)
    r1, r2 = mujoco_transition(scenario, h1), mujoco_transition(scenario, h2)
    eA = [r1["rel_error_A_vs_c2d"], r2["rel_error_A_vs_c2d"]]
    eB = [r1["rel_error_B_vs_c2d"], r2["rel_error_B_vs_c2d"]]
    out["order_check"] = {
        "timesteps": [h1, h2],
        "rel_error_A": eA,
        "rel_error_B": eB,
        "measured_order_A": _slope(*eA, h1, h2),
        "measured_order_B": _slope(*eB, h1, h2),
    }
    return out
