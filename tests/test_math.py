"""Error surface, RBF layer and controllers (docs/equations.md §3–§7) on their own."""

from __future__ import annotations

import numpy as np
import pytest

from spa_mj.model import plant
from spa_mj.run.assemble import assemble
from spa_mj.model.rbf import PAPER_CENTERS, RBFLayer, auto_input_scale
from spa_mj.model.surface import ErrorSurface, routh_hurwitz

from .conftest import scenario

RNG = np.random.default_rng(1234)


def _cubic_from_roots(r1, r2, r3):
    """(c1, c2, c3) of (λ - r1)(λ - r2)(λ - r3) = λ³ + c3 λ² + c2 λ + c1 (Vieta)."""
    c3 = -(r1 + r2 + r3)
    c2 = r1 * r2 + r1 * r3 + r2 * r3
    c1 = -(r1 * r2 * r3)
    return float(np.real(c1)), float(np.real(c2)), float(np.real(c3))


def test_routh_against_polynomials_built_from_known_roots():
    """Cubics built from chosen roots: Hurwitz exactly when every chosen root has Re < 0."""
    for _ in range(500):
        if RNG.random() < 0.5:  # three real roots
            roots = RNG.uniform(-10, 3, size=3)
        else:  # a real root and a complex pair
            re, im = RNG.uniform(-10, 3, size=2)
            roots = np.array([RNG.uniform(-10, 3), re + 1j * abs(im), re - 1j * abs(im)])
        if np.min(np.abs(roots.real)) < 1e-3:
            continue  # too close to the boundary for a float verdict
        ok, reason = routh_hurwitz(_cubic_from_roots(*roots))
        assert ok == bool(np.all(roots.real < 0)), (roots, reason)
    # the paper's gains are (λ + 3)³
    assert _cubic_from_roots(-3, -3, -3) == (27.0, 27.0, 9.0)
    assert routh_hurwitz([27, 27, 9]) == (True, "c1 > 0, c3 > 0, c3*c2 > c1")
    ok, reason = routh_hurwitz([27, 1, 1])
    assert not ok and "c3*c2 > c1" in reason


def test_routh_at_the_imaginary_axis():
    """(λ + p)(λ² + q) = λ³ + p λ² + q λ + p q has roots ±i√q: the boundary c3 c2 = c1 is not Hurwitz,
    and moving c1 by a relative 1e-6 to either side gives the strict verdicts."""
    for p, q in [(9.0, 27.0), (0.5, 100.0), (40.0, 0.3)]:
        c1 = p * q
        assert not routh_hurwitz([c1, q, p])[0]
        assert routh_hurwitz([c1 * (1 - 1e-6), q, p])[0]
        assert not routh_hurwitz([c1 * (1 + 1e-6), q, p])[0]


def test_routh_against_lyapunov():
    """A companion matrix is Hurwitz iff Aᵀ P + P A = -I has a positive definite solution P."""
    from scipy.linalg import solve_continuous_lyapunov

    for _ in range(300):
        c = RNG.uniform(-5, 40, size=3)
        A = np.array([[0, 1, 0], [0, 0, 1], [-c[0], -c[1], -c[2]]])
        try:
            P = solve_continuous_lyapunov(A.T, -np.eye(3))
            lyap = bool(np.all(np.linalg.eigvalsh(0.5 * (P + P.T)) > 0))
        except np.linalg.LinAlgError:  # eigenvalues symmetric about the axis: not Hurwitz
            lyap = False
        ok, reason = routh_hurwitz(c)
        if abs(c[2] * c[1] - c[0]) < 1e-6 * max(1.0, abs(c[0])):
            continue
        assert ok == lyap, (c, reason)


def test_surface_fast_path_equals_slow_path():
    sc = scenario()
    a = assemble(sc)
    surf = a.controller.surface
    for _ in range(20):
        x = RNG.normal(size=4) * [1, 3, 4, 20]
        t = RNG.uniform(0, 20)
        e0, s, v, F = surf.evaluate(t, x)
        st = surf.state(t, x)
        assert e0 == pytest.approx(st.e[0], rel=1e-13, abs=1e-13)
        assert s == pytest.approx(st.s, rel=1e-12, abs=1e-9)
        assert v == pytest.approx(st.v, rel=1e-12, abs=1e-9)
        assert F == pytest.approx(st.F, rel=1e-12, abs=1e-9)


def test_rbf_layer_equals_textbook_formula():
    layer = RBFLayer(PAPER_CENTERS, 5.0, input_scale=[1, 2, 3, 4, 5, 6, 7])
    for _ in range(50):
        alpha = RNG.normal(size=7) * RNG.choice([0.1, 1, 10, 100])
        np.testing.assert_allclose(layer.h(alpha), layer.h_direct(alpha), rtol=1e-9, atol=1e-300)
    widths = np.linspace(1, 3, 9)
    layer = RBFLayer(PAPER_CENTERS, widths)
    alpha = RNG.normal(size=7)
    np.testing.assert_allclose(layer.h(alpha), layer.h_direct(alpha), rtol=1e-12)
    assert np.all(layer.h(alpha) <= 1.0) and np.all(layer.h(alpha) > 0)


def test_auto_scale_puts_initial_input_within_one_width():
    sc = scenario("controller.rbf.input_scale=auto")
    ctrl = assemble(sc).controller
    x0 = np.array(sc.sim.x0)
    _, s0, v0, _ = ctrl.surface.evaluate(0.0, x0)
    alpha0 = ErrorSurface.alpha(x0, s0, v0, sc.controller.eps)
    assert s0 == pytest.approx(-117, abs=1)  # docs/equations.md §5
    at = ctrl.layer.scaled(alpha0)
    assert np.all(np.abs(at) <= 5.0 + 1e-12)
    assert np.all(ctrl.layer.input_scale >= 1.0)
    np.testing.assert_array_equal(ctrl.layer.input_scale, auto_input_scale(alpha0, 5.0))
    # the literal preset at the same point: every Gaussian is numerically zero
    lit = assemble(scenario()).controller
    assert lit.layer.hth(alpha0) < 1e-20


def test_spa_formulas():
    """u and φ̂' of docs/equations.md §6 computed by hand from h_direct."""
    sc = scenario("controller.rbf.input_scale=auto", "controller.a=0.7", "controller.gamma=3", "controller.eta=2")
    ctrl = assemble(sc).controller
    for _ in range(10):
        x = RNG.normal(size=4)
        t = RNG.uniform(0, 5)
        phi = RNG.uniform(0, 3)
        st = ctrl.surface.state(t, x)
        h = ctrl.layer.h_direct(ErrorSurface.alpha(x, st.s, st.v, sc.controller.eps))
        hh = h @ h
        u, zdot = ctrl.evaluate(t, x, [phi])
        assert u == pytest.approx(-st.s * phi * hh / (2 * 0.7**2), rel=1e-10, abs=1e-300)
        assert zdot[0] == pytest.approx(3 / (2 * 0.7**2) * st.s**2 * hh - 2 * phi, rel=1e-10, abs=1e-12)
    assert ctrl.initial_state().tolist() == [0.0]


def test_full_rbf_formulas():
    sc = scenario("controller.kind=full_rbf", "controller.rbf.input_scale=auto", "controller.gamma=4", "controller.eta=3")
    ctrl = assemble(sc).controller
    assert ctrl.n_z == ctrl.n_adaptive == 9
    x = RNG.normal(size=4)
    W = RNG.normal(size=9)
    st = ctrl.surface.state(1.3, x)
    h = ctrl.layer.h_direct(ErrorSurface.alpha(x, st.s, st.v, sc.controller.eps))
    u, Wdot = ctrl.evaluate(1.3, x, W)
    assert u == pytest.approx(W @ h, rel=1e-10)
    np.testing.assert_allclose(Wdot, -4 * h * st.s - 3 * W, rtol=1e-10, atol=1e-12)


def test_ideal_gives_first_order_surface():
    """With the ideal u, F + v + f4 u = -s/ε exactly (Theorem 1)."""
    sc = scenario("controller.kind=ideal", "controller.eps=0.05")
    ctrl = assemble(sc).controller
    for _ in range(10):
        x = RNG.normal(size=4) * 3
        t = RNG.uniform(0, 10)
        st = ctrl.surface.state(t, x)
        u = ctrl.u(t, x, [])
        assert st.F + st.v + ctrl.surface.f4 * u == pytest.approx(-st.s / 0.05, rel=1e-9, abs=1e-8)


def test_lqr_gain_is_the_riccati_optimum():
    """K = R⁻¹ Bᵀ P with P the stabilizing solution of the Riccati equation (SciPy's solver,
    independent of python-control), and the cost of u = -K x from x0 equals x0ᵀ P x0 (the
    closed-loop Lyapunov equation)."""
    from scipy.linalg import solve_continuous_are, solve_continuous_lyapunov

    for q, r in [(None, None), ((100.0, 0.0, 1.0, 0.0), 0.01)]:
        sets = ["controller.kind=lqr"]
        if q is not None:
            sets += [f"controller.lqr_q={list(q)}", f"controller.lqr_r={r}"]
        sc = scenario(*sets)
        ctrl = assemble(sc).controller
        Q, R = np.diag(sc.controller.lqr_q), np.array([[sc.controller.lqr_r]])
        A, B, _, _ = plant.state_matrices(plant.PAPER)
        P = solve_continuous_are(A, B, Q, R)
        K = np.linalg.solve(R, B.T @ P).ravel()
        np.testing.assert_allclose(ctrl.K, K, rtol=1e-6, atol=1e-9 * np.abs(K).max())
        Acl = A - B @ ctrl.K[None, :]
        assert np.all(np.linalg.eigvals(Acl).real < 0)
        # cost matrix of the closed loop: Aclᵀ S + S Acl = -(Q + Kᵀ R K); optimal: S = P
        S = solve_continuous_lyapunov(Acl.T, -(Q + np.outer(ctrl.K, ctrl.K) * R[0, 0]))
        np.testing.assert_allclose(S, P, rtol=1e-6, atol=1e-9 * np.abs(P).max())


def test_lqr_weights_without_a_stabilizing_gain_are_refused():
    """No weight on any angle leaves the rigid-body pole at 0: the scenario is refused."""
    from spa_mj.scenario import ScenarioError

    with pytest.raises(ScenarioError, match=r"controller.kind = 'lqr' cannot be built from .*controller.lqr_q"):
        scenario("controller.kind=lqr", "controller.lqr_q=[0, 0, 0, 0]")
    # the Riccati solver itself fails (Hamiltonian eigenvalues on the axis): one line, not a traceback
    with pytest.raises(ScenarioError, match=r"^--set controller.lqr_q: .*LinAlgError"):
        scenario("controller.kind=lqr", "controller.lqr_q=[0, 0, 0, 1e-3]", "controller.lqr_r=1e12")


def test_pid_default_closed_loop_is_stable():
    """Plant + PID (states [x, ∫e0, ζ]) with the documented default gains is Hurwitz."""
    ctrl = assemble(scenario("controller.kind=pid")).controller
    A, B, _, _ = plant.state_matrices(plant.PAPER)
    kp, ki, kd, tau = ctrl.kp, ctrl.ki, ctrl.kd, ctrl.tau_d
    # u = -(kp e0 + ki I + kd (e0 - ζ)/tau), I' = e0, ζ' = (e0 - ζ)/tau, e0 = x1 (xd = 0)
    Acl = np.zeros((6, 6))
    Acl[:4, :4] = A
    gain_x1 = -(kp + kd / tau)
    Acl[:4, 0] += B[:, 0] * gain_x1
    Acl[:4, 4] = -B[:, 0] * ki
    Acl[:4, 5] = B[:, 0] * kd / tau
    Acl[4, 0] = 1.0
    Acl[5, 0], Acl[5, 5] = 1 / tau, -1 / tau
    assert np.all(np.linalg.eigvals(Acl).real < 0)


def test_hth_fast_path_equals_h_squared():
    layer = RBFLayer(PAPER_CENTERS, 5.0, input_scale=[1, 1, 1, 1, 23.4, 234, 480])
    for _ in range(50):
        alpha = RNG.normal(size=7) * RNG.choice([0.1, 1, 10, 100])
        h = layer.h_direct(alpha)
        assert layer.hth(alpha) == pytest.approx(float(h @ h), rel=1e-9, abs=1e-300)
