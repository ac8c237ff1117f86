"""Theorem 2 of the paper, evaluated along a recorded SPA run (docs/equations.md §6).

The reconstructed Lyapunov argument gives, for ``V = s²/(2 f4) + φ̃²/(2γ)``
(``φ̃ = φ - φ̂``, ``φ = ‖W*‖²``)::

    V' <= -c V + C,   c = min(1/ε, η),
    C  = a²/2 + (η/(2γ)) φ² + (ε f4/2) (μ0 + d0)²

so that ``V(t) <= C/c + (V(0) - C/c) e^{-c t}`` and, since ``s² <= 2 f4 V``,
``|s(t)| <= sqrt(2 f4 V_env(t))``. On the error function the tracking error
obeys ``e''' + c3 e'' + c2 e' + c1 e = s``, so ``|e|`` is bounded by the free
response of that filter plus ``|g| * |s|`` (``g`` its impulse response).

What the bound needs and the paper does not give is estimated from the run:

* ``μ0``, the approximation error of the ideal network: the desired control
  ``ū = -(F(x) + v)/f4 - s/(ε f4)`` (§4) is computed at every record point,
  and the network's Gaussians ``h(α)`` at the same points; ideal weights
  ``W*`` are fitted by ridge-regularised least squares, and ``μ0`` is the
  largest residual ``|ū - W*ᵀh|`` along the run. The argument holds for any
  ``W*`` with its own ``μ0``, so the fit reported is the one of a ridge path
  (from the plain least-squares fit, through increasing regularisation, to
  ``W* = 0``) that gives the smallest ``C``: the tightest bound the family
  proves.
* ``d0``: the largest ``|d(t)|`` of the run's disturbance on the record grid.

Pure functions of a :class:`~spa_mj.engines.record.Record` and its scenario;
nothing here runs a simulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Fit", "Check", "desired_control", "network_matrix", "fit_ideal_weights", "bound_constant",
           "envelope", "envelope_rate", "error_envelope", "premises", "check"]


@dataclass(frozen=True)
class Fit:
    """Ideal weights fitted along a run.

    Attributes
    ----------
    W : ndarray (m,)
        The ideal weight vector ``W*`` (N m per unit of ``h``).
    mu0 : float
        ``max |ū - W*ᵀh|`` over the fitted points, N m.
    phi : float
        ``‖W*‖²``, N² m².
    ridge : float or None
        The ridge parameter of the chosen fit, relative to the largest squared
        singular value of ``H`` (0: plain least squares; None: ``W* = 0``).
    """

    W: np.ndarray
    mu0: float
    phi: float
    ridge: float | None


@dataclass(frozen=True)
class Check:
    """The theorem's bound against one run.

    Attributes
    ----------
    mu0, d0, phi : float
        Estimated approximation error (N m), disturbance bound (N m), ``‖W*‖²``.
    ridge : float or None
        See :class:`Fit`.
    c : float
        Guaranteed rate ``min(1/ε, η)``, 1/s.
    C : float
        The constant of ``V' <= -c V + C``.
    V0 : float
        ``V(0) = s(0)²/(2 f4) + (φ - φ̂(0))²/(2γ)``.
    s_bound, s_measured : float
        Bound on ``|s|`` over the steady window (the envelope's largest value
        there) and the measured ``max |s|`` there, rad/s³ (the units of ``s``).
    s_ultimate : float
        ``sqrt(2 f4 C/c)``, the bound as t → ∞.
    e_bound, e_measured : float
        Bound on ``|e|`` over the steady window and the measured ``max |e|``, rad.
    g_l1 : float
        ``∫|g|``, s³: the tracking error per unit of ``|s|`` in steady state.
    rate_holds : bool
        ``V(t) <= V_env(t)`` at every record point (the rate-c envelope).
    rate_used : float
        ``max V(t)/V_env(t)`` over the run (<= 1 when the envelope holds).
    rate_measured : float or None
        The largest rate r whose envelope ``C/c + (V0 - C/c) e^{-r t}`` still
        contains ``V`` (1/s), when ``V0 > C/c``; None when ``V0 <= C/c`` (the
        run starts inside the ultimate level, the rate is not exercised) or
        when every rate would do.
    rate_observed : float or None
        The run's own rate, 1/s: the largest r with
        ``V(t) <= V_ss + (V_peak - V_ss) e^{-r (t - t_peak)}`` after the
        largest ``V`` before the steady window (at ``t_peak``), where ``V_ss``
        is the largest ``V`` over the steady window (None: no decay to measure).
    t_peak, V_peak : float
        Where and how large ``V`` is largest before the steady window (s).
    mu0_ss : float
        The same fit's largest residual over the steady window alone, N m.
    premises : list of str
        Premises of the derivation the run does not meet (empty: the bound
        must hold up to the numerics).
    """

    mu0: float
    d0: float
    phi: float
    ridge: float | None
    c: float
    C: float
    V0: float
    s_bound: float
    s_measured: float
    s_ultimate: float
    e_bound: float
    e_measured: float
    g_l1: float
    rate_holds: bool
    rate_used: float
    rate_measured: float | None
    rate_observed: float | None
    t_peak: float
    V_peak: float
    mu0_ss: float
    premises: list


def desired_control(ctrl, t, x) -> np.ndarray:
    """The network's target at every point, N m: ``ū = -(F(x) + v)/f4 - s/(ε f4)`` (docs/equations.md §4).

    Under ``eps_law = "law"`` the law applies ``-s/(ε f̂4)`` itself, so the
    network's target is ``-(F(x) + v)/f4`` alone (docs/equations.md §6,
    "Where ε enters"; ``f̂4 = f4`` under the theorem's premises), and μ0 is its
    residual.

    Parameters
    ----------
    ctrl : SPAController
        Gives the error function (nominal model) and ``ε``.
    t : array (N,)
        Times, s.
    x : array (N, 4)
        States ``[θ2, θ2', θ1, θ1']``.
    """
    surf = ctrl.surface
    k_eps = 0.0 if ctrl.eps_law == "law" else 1.0 / (ctrl.eps * surf.f4)
    out = np.empty(len(t))
    for i, (ti, xi) in enumerate(zip(np.asarray(t, dtype=float), np.asarray(x, dtype=float))):
        _, s, v, F = surf.evaluate(float(ti), tuple(float(q) for q in xi))
        out[i] = -(F + v) / surf.f4 - k_eps * s
    return out


def _alpha(ctrl, t, x) -> np.ndarray:
    rows = []
    for ti, xi in zip(np.asarray(t, dtype=float), np.asarray(x, dtype=float)):
        _, a = ctrl.surface.s_alpha(float(ti), xi, ctrl.eps)
        rows.append(a)
    return np.asarray(rows, dtype=float).reshape(-1, 7)


def network_matrix(layer, alpha) -> np.ndarray:
    """The Gaussians at every input: ``H[k, j] = h_j(α_k)``, shape (N, m).

    Parameters
    ----------
    layer : RBFLayer
    alpha : array (N, 7)
        Unscaled network inputs ``α = [x1, x2, x3, x4, s, s/ε, v]``.
    """
    at = np.asarray(alpha, dtype=float) / layer.input_scale
    d2 = np.sum((at[:, None, :] - layer.centers[None, :, None]) ** 2, axis=2)
    return np.exp(-d2 / (2.0 * layer.widths[None, :] ** 2))


def fit_ideal_weights(H, y, cost=None, ridges=None) -> Fit:
    """Ideal weights ``W*`` with ``y ≈ H W*``: the ridge path's fit of least ``cost``.

    Parameters
    ----------
    H : array (N, m)
        Network outputs.
    y : array (N,)
        The function to approximate.
    cost : callable (mu0, phi) -> float, optional
        What the choice minimises; default ``mu0`` (the plain least-squares
        fit then usually wins).
    ridges : sequence of float, optional
        Ridge parameters relative to the largest squared singular value of
        ``H``; default ``0`` and ``10^k`` for k = -16, -15.5, ..., 4. ``W* = 0``
        is always a candidate.

    Returns
    -------
    Fit
    """
    H = np.asarray(H, dtype=float)
    y = np.asarray(y, dtype=float)
    cost = cost or (lambda mu0, phi: mu0)
    ridges = (0.0, *10.0 ** np.arange(-16.0, 4.01, 0.5)) if ridges is None else tuple(ridges)
    U, sv, Vt = np.linalg.svd(H, full_matrices=False)
    uy = U.T @ y
    zero = Fit(np.zeros(H.shape[1]), float(np.max(np.abs(y))) if y.size else 0.0, 0.0, None)
    best, best_cost = zero, cost(zero.mu0, zero.phi)
    top = float(sv[0]) if sv.size else 0.0
    if top <= 0.0:
        return best
    cut = top * np.finfo(float).eps * max(H.shape)
    for r in ridges:
        lam = r * top**2
        keep = sv > cut
        gain = np.where(keep, sv / (sv**2 + lam) if lam > 0 else 1.0 / np.where(keep, sv, 1.0), 0.0)
        W = Vt.T @ (gain * uy)
        mu0 = float(np.max(np.abs(y - H @ W)))
        phi = float(W @ W)
        k = cost(mu0, phi)
        if np.isfinite(k) and k < best_cost:
            best, best_cost = Fit(W, mu0, phi, float(r)), k
    return best


def bound_constant(mu0, d0, phi, eps, eta, gamma, a, f4) -> tuple[float, float]:
    """``(c, C)`` of ``V' <= -c V + C`` (docs/equations.md §6, step 4).

    Parameters
    ----------
    mu0, d0 : float
        Approximation-error and disturbance bounds, N m.
    phi : float
        ``‖W*‖²``.
    eps : float
        ε, s.
    eta, gamma, a : float
        η (1/s), γ, the design constant a.
    f4 : float
        Input gain of ``y''''``, rad/s⁴ per N m.
    """
    c = min(1.0 / eps, eta)
    C = a**2 / 2.0 + eta / (2.0 * gamma) * phi**2 + eps * f4 / 2.0 * (mu0 + d0) ** 2
    return float(c), float(C)


def envelope(t, V0, c, C) -> np.ndarray:
    """``V_env(t) = C/c + (V0 - C/c) e^{-c t}``, the comparison bound on ``V``."""
    k = C / c
    return k + (V0 - k) * np.exp(-c * np.asarray(t, dtype=float))


def envelope_rate(t, V, level, start: int = 0) -> float | None:
    """The largest r with ``V(t) <= level + (V(t0) - level) e^{-r (t - t0)}`` for t > t0, 1/s.

    ``t0 = t[start]``. None when ``V(t0) <= level`` (nothing to decay) or
    when no later point lies above ``level`` (every rate would do); 0 or
    less when ``V`` rises above ``V(t0)``.
    """
    t = np.asarray(t, dtype=float)[start:]
    V = np.asarray(V, dtype=float)[start:]
    V0 = float(V[0])
    if not V0 > level:
        return None
    above = (t > t[0]) & (V > level)
    if not above.any():
        return None
    with np.errstate(divide="ignore"):
        r = np.log((V0 - level) / (V[above] - level)) / (t[above] - t[0])
    return float(r.min())


def _filter(cgains):
    """Impulse-response data of ``1/(p³ + c3 p² + c2 p + c1)``: (A, B) of its companion form."""
    c1, c2, c3 = cgains
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-c1, -c2, -c3]])
    return A, np.array([0.0, 0.0, 1.0])


def error_envelope(t, s_env, e_init, cgains) -> tuple[np.ndarray, float]:
    """Bound on ``|e(t)|`` from a bound ``s_env(t)`` on ``|s|``, rad.

    ``e'''+ c3 e'' + c2 e' + c1 e = s`` gives ``e = e_free + g * s``, hence
    ``|e(t)| <= |e_free(t)| + ∫_0^t |g(t - τ)| s_env(τ) dτ`` (trapezoid rule on
    the grid ``t``, which must be uniform).

    Parameters
    ----------
    t : array (N,)
        Uniform grid from 0, s.
    s_env : array (N,)
        Bound on ``|s|`` at the grid times.
    e_init : sequence of 3 floats
        ``(e0, e1, e2)`` at t = 0.
    cgains : sequence of 3 floats
        ``(c1, c2, c3)`` (Hurwitz).

    Returns
    -------
    bound : ndarray (N,)
    g_l1 : float
        ``∫_0^∞ |g|``, s³.
    """
    from scipy.linalg import expm
    from scipy.signal import fftconvolve

    t = np.asarray(t, dtype=float)
    A, B = _filter(cgains)
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    step = expm(A * dt)
    n = t.size
    g = np.empty(n)
    free = np.empty(n)
    xg, xf = B.copy(), np.asarray(e_init, dtype=float).copy()
    for i in range(n):
        g[i], free[i] = xg[0], xf[0]
        xg, xf = step @ xg, step @ xf
    ag = np.abs(g)
    conv = fftconvolve(ag, s_env)[:n] * dt - 0.5 * dt * (ag[0] * s_env + ag * s_env[0])
    # g_l1 on a long enough grid: the slowest root sets the horizon
    slow = -max(np.linalg.eigvals(A).real)
    horizon = 40.0 / slow
    tt = np.linspace(0.0, horizon, 20001)
    h = tt[1] - tt[0]
    st, x, vals = expm(A * h), B.copy(), np.empty(tt.size)
    for i in range(tt.size):
        vals[i] = abs(x[0])
        x = st @ x
    g_l1 = float(np.sum(vals) * h - 0.5 * h * (vals[0] + vals[-1]))
    return np.abs(free) + np.maximum(conv, 0.0), g_l1


def premises(sc, rec) -> list[str]:
    """The premises of the derivation that the run ``rec`` of ``sc`` does not meet.

    The argument needs the exact surface identity ``s' = F + v + f4 (u + d)``:
    the plant is the nominal model (no mismatch, friction or backlash), the
    disturbance acts on the drive, the applied torque is the SPA law's
    (no torque limit, continuous control) and the controller sees the state.
    """
    out = []
    plant = sc.plant.model
    if plant.params != sc.nominal:
        out.append("the plant differs from the nominal model")
    if plant.has_friction:
        out.append("Coulomb friction")
    if plant.backlash > 0.0:
        out.append("backlash")
    if plant.torque_limit > 0.0:
        out.append("a torque limit")
    if getattr(sc.disturbance, "on", "drive") != "drive":
        out.append("the disturbance acts on the load")
    if sc.sim.control_mode != "continuous":
        out.append("sampled control")
    if rec.x_measured is not None:
        out.append("the controller measures the state through a sensor")
    return out


def check(rec, sc, assembly=None) -> Check | None:
    """Evaluate the theorem's bound along ``rec``, the run of scenario ``sc``.

    Parameters
    ----------
    rec : Record
        A run of the ``spa`` controller on a uniform grid.
    sc : Scenario
        Its scenario (the controller's ε, η, γ, a, the network, the disturbance).
    assembly : Assembly, optional
        ``assemble(sc)``, when already built.

    Returns
    -------
    Check or None
        None when the run is not an SPA run, diverged, or has fewer than two
        points in the steady window.
    """
    if sc.controller.kind != "spa" or rec.diverged or len(rec.t) < 3:
        return None
    if assembly is None:
        from spa_mj.run.assemble import assemble

        assembly = assemble(sc)
    ctrl = assembly.controller
    t = np.asarray(rec.t, dtype=float)
    steady = t >= sc.sim.t_steady - 1e-12
    if steady.sum() < 2:
        return None
    f4 = ctrl.surface.f4
    ubar = desired_control(ctrl, t, rec.x)
    H = network_matrix(ctrl.layer, _alpha(ctrl, t, rec.x))
    d0 = float(np.max(np.abs([assembly.disturbance.value(float(ti)) for ti in t])))

    def cost(mu0, phi):
        return bound_constant(mu0, d0, phi, ctrl.eps, ctrl.eta, ctrl.gamma, ctrl.a, f4)[1]

    fit = fit_ideal_weights(H, ubar, cost)
    c, C = bound_constant(fit.mu0, d0, fit.phi, ctrl.eps, ctrl.eta, ctrl.gamma, ctrl.a, f4)
    s = np.asarray(rec.s, dtype=float)
    phihat = np.asarray(rec.adaptive, dtype=float)[:, 0]
    V = s**2 / (2.0 * f4) + (fit.phi - phihat) ** 2 / (2.0 * ctrl.gamma)
    V0 = float(V[0])
    env = envelope(t, V0, c, C)
    s_env = np.sqrt(2.0 * f4 * np.maximum(env, 0.0))
    e0 = ctrl.surface.state(float(t[0]), rec.x[0]).e
    e_env, g_l1 = error_envelope(t, s_env, e0[:3], ctrl.surface.c)
    k = C / c
    later = t > 0
    peak = int(np.argmax(np.where(steady, -np.inf, V)))
    return Check(
        mu0=fit.mu0, d0=d0, phi=fit.phi, ridge=fit.ridge, c=c, C=C, V0=V0,
        s_bound=float(s_env[steady].max()), s_measured=float(np.abs(s[steady]).max()),
        s_ultimate=float(np.sqrt(2.0 * f4 * k)),
        e_bound=float(e_env[steady].max()), e_measured=float(np.abs(np.asarray(rec.e)[steady]).max()),
        g_l1=g_l1, rate_holds=bool(np.all(V[later] <= env[later] * (1 + 1e-12))),
        rate_used=float(np.max(V[later] / env[later])),
        rate_measured=envelope_rate(t, V, k), rate_observed=envelope_rate(t, V, float(V[steady].max()), peak),
        t_peak=float(t[peak]), V_peak=float(V[peak]),
        mu0_ss=float(np.max(np.abs(ubar - H @ fit.W)[steady])),
        premises=premises(sc, rec),
    )
