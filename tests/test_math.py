"""Error surface, RBF layer and controllers (CONTROL.md §3–§7) on their own."""

from __future__ import annotations

import numpy as np
import pytest

from spa_mj import plant
from spa_mj.assemble import assemble
from spa_mj.rbf import PAPER_CENTERS, RBFLayer, auto_input_scale
from spa_mj.surface import ErrorSurface, routh_hurwitz

from .conftest import scenario

RNG = np.random.default_rng(1234)


def test_routh_agrees_with_roots():
    for _ in range(500):
        c = RNG.uniform(-5, 40, size=3)
        ok, reason = routh_hurwitz(c)
        roots = np.roots([1.0, c[2], c[1], c[0]])
        assert ok == bool(np.all(roots.real < 0)), (c, reason, roots)
    assert routh_hurwitz([27, 27, 9])[0]
    ok, reason = routh_hurwitz([27, 1, 1])
    assert not ok and "c3*c2 > c1" in reason


def test_paper_gains_triple_root_at_minus_three():
    roots = np.roots([1.0, 9.0, 27.0, 27.0])
    np.testing.assert_allclose(roots, -3.0, atol=1e-4)  # a triple root is ill-conditioned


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
    assert s0 == pytest.approx(-117, abs=1)  # CONTROL.md §5
    at = ctrl.layer.scaled(alpha0)
    assert np.all(np.abs(at) <= 5.0 + 1e-12)
    assert np.all(ctrl.layer.input_scale >= 1.0)
    np.testing.assert_array_equal(ctrl.layer.input_scale, auto_input_scale(alpha0, 5.0))
    # the literal preset at the same point: every Gaussian is numerically zero
    lit = assemble(scenario()).controller
    assert lit.layer.hth(alpha0) < 1e-20


def test_spa_formulas():
    """u and φ̂' of CONTROL.md §6 computed by hand from h_direct."""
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


def test_lqr_closed_loop_is_hurwitz():
    ctrl = assemble(scenario("controller.kind=lqr")).controller
    A, B, _, _ = plant.state_matrices(plant.PAPER)
    ev = np.linalg.eigvals(A - B @ ctrl.K[None, :])
    assert np.all(ev.real < 0)
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(ctrl.closed_loop_poles))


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
