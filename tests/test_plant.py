"""The analytic CMD against the closed forms of docs/equations.md §1 and §3."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from spa_mj.model import plant
from spa_mj.model.plant import CMDParams

OTHER = CMDParams(Jd=0.0011, Jl=0.21, c11=0.013, c12=0.09, gr=2.5, k=5.3)


def _jacobian(p, x, u, h=1e-6):
    """Central-difference Jacobian of plant.dynamics (independent of state_matrices)."""
    A = np.zeros((4, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        A[:, j] = (plant.dynamics(p, x + dx, u) - plant.dynamics(p, x - dx, u)) / (2 * h)
    B = ((plant.dynamics(p, x, u + h) - plant.dynamics(p, x, u - h)) / (2 * h)).reshape(4, 1)
    return A, B


@pytest.mark.parametrize("p", [plant.PAPER, OTHER])
def test_state_matrices_match_closed_form_and_dynamics(p):
    A, B, C, D = plant.state_matrices(p)
    Jd, Jl, c11, c12, gr, k = p.Jd, p.Jl, p.c11, p.c12, p.gr, p.k
    closed = np.array([
        [0, 1, 0, 0],
        [-k / Jl, -c12 / Jl, k / (gr * Jl), 0],
        [0, 0, 0, 1],
        [k / (gr * Jd), 0, -k / (gr**2 * Jd), -c11 / Jd],
    ])
    np.testing.assert_allclose(A, closed, rtol=1e-15, atol=0)
    np.testing.assert_allclose(B.ravel(), [0, 0, 0, 1 / Jd], rtol=1e-15)
    np.testing.assert_array_equal(C, [[1, 0, 0, 0]])
    np.testing.assert_array_equal(D, [[0]])
    # the model is linear: its Jacobian anywhere is A, B
    Aj, Bj = _jacobian(p, np.array([0.3, -1.2, 2.0, 5.0]), 0.7)
    np.testing.assert_allclose(Aj, A, rtol=1e-8, atol=1e-8 * np.abs(A).max())
    np.testing.assert_allclose(Bj, B, rtol=1e-8)


@pytest.mark.parametrize("p", [plant.PAPER, OTHER])
def test_relative_degree_four_and_f4(p):
    """y'''' is the first output derivative that sees u: C A^i B = 0 (i < 3), C A^3 B = f4."""
    A, B, C, _ = plant.state_matrices(p)
    for i in range(3):
        assert abs((C @ np.linalg.matrix_power(A, i) @ B).item()) < 1e-12
    cab3 = (C @ np.linalg.matrix_power(A, 3) @ B).item()
    assert cab3 == pytest.approx(p.k / (p.gr * p.Jl * p.Jd), rel=1e-12)
    assert plant.f4(p) == pytest.approx(p.k / (p.gr * p.Jl * p.Jd), rel=1e-15)
    a1, a2, a3 = plant.output_coefficients(p)
    assert plant.f4(p) == pytest.approx(a3 * plant.f3(p), rel=1e-15)


def test_paper_eigenvalues():
    """One zero (rigid body), a slow real mode and the torsional pair (docs/equations.md §1)."""
    A, *_ = plant.state_matrices(plant.PAPER)
    ev = np.sort_complex(np.linalg.eigvals(A))
    assert np.min(np.abs(ev)) < 1e-9
    real = ev[np.abs(ev.imag) < 1e-9]
    pair = ev[ev.imag > 1e-9]
    assert len(real) == 2 and len(pair) == 1
    assert real.real.min() == pytest.approx(-0.31, abs=0.01)
    assert pair[0].real == pytest.approx(-4.62, abs=0.01)
    assert pair[0].imag == pytest.approx(35.26, abs=0.01)
    # undamped torsional frequency of the two-mass system
    wn = plant.torsional_frequency(plant.PAPER)
    assert abs(pair[0]) == pytest.approx(wn, rel=0.01)


def test_output_derivatives_match_numerical_derivatives():
    """y1, y2, y3 from the state equal time derivatives of y along an open-loop run,
    and y'''' = F(x) + f4 u."""
    p = plant.PAPER

    def u_of(t):
        return 0.3 * np.sin(2.0 * t) + 0.1

    sol = solve_ivp(lambda t, x: plant.dynamics(p, x, u_of(t)), (0, 2), [0.2, -0.1, 0.5, 1.0],
                    method="DOP853", rtol=1e-12, atol=1e-12, dense_output=True)
    h = 1e-4
    for t in np.linspace(0.2, 1.8, 9):
        ys = np.array([plant.output_derivatives(p, sol.sol(t + k * h)) for k in (-2, -1, 0, 1, 2)])
        # 4th-order central difference
        d = (ys[0] - 8 * ys[1] + 8 * ys[3] - ys[4]) / (12 * h)
        y = ys[2]
        scale = np.abs(ys).max(axis=0)
        for i in range(3):
            assert abs(d[i] - y[i + 1]) <= 1e-7 * max(1.0, scale[i + 1]), (t, i)
        y4 = plant.big_f(p, sol.sol(t)) + plant.f4(p) * u_of(t)
        assert abs(d[3] - y4) <= 1e-6 * max(1.0, abs(y4))


def test_flat_feedforward_tracks_open_loop():
    """From the consistent initial state, Td_ff alone makes the load follow xd to 1e-6 rad."""
    from spa_mj.model.signals import SineReference

    p = plant.PAPER
    ref = SineReference(1.0, 1.0)
    x0, _ = plant.flat_reference(p, ref.derivatives(0.0))

    def rhs(t, x):
        _, u = plant.flat_reference(p, ref.derivatives(t))
        return plant.dynamics(p, x, u)

    t = np.linspace(0, 20, 2001)
    sol = solve_ivp(rhs, (0, 20), x0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t)
    err = sol.y[0] - np.sin(t)
    assert np.max(np.abs(err)) < 1e-6
    # and the whole state follows the flat reference state
    xr = np.array([plant.flat_reference(p, ref.derivatives(tt))[0] for tt in t]).T
    assert np.max(np.abs(sol.y - xr)) < 1e-5


def test_deadzone():
    b = 0.02
    assert plant.deadzone(0.005, b) == 0.0
    assert plant.deadzone(-0.0099, b) == 0.0
    assert plant.deadzone(0.03, b) == pytest.approx(0.02)
    assert plant.deadzone(-0.03, b) == pytest.approx(-0.02)
    assert plant.deadzone(0.03, 0.0) == 0.03
    # backlash enters the spring torque on both shafts with the gear ratio
    p = plant.PAPER
    x = np.array([0.0, 0.0, 4 * 0.03, 0.0])  # z = 0.03
    xdot = plant.dynamics(p, x, 0.0, backlash=b)
    assert xdot[1] == pytest.approx(p.k * 0.02 / p.Jl)
    assert xdot[3] == pytest.approx(-p.k * 0.02 / p.gr / p.Jd)


def test_energy_balance_frictionless():
    """E(t) − E(0) = ∫ (u θ1' − c11 θ1'² − c12 θ2'²) dt: the input power less the damping loss,
    the integral carried as a fifth ODE state."""
    p = plant.PAPER

    def rhs(t, y):
        x = y[:4]
        u = 0.2 * np.cos(t)
        power = u * x[3] - p.c11 * x[3] ** 2 - p.c12 * x[1] ** 2
        return np.append(plant.dynamics(p, x, u), power)

    def energy(x):
        z = x[2] / p.gr - x[0]
        return 0.5 * p.Jl * x[1] ** 2 + 0.5 * p.Jd * x[3] ** 2 + 0.5 * p.k * z * z

    t = np.linspace(0, 3, 301)
    sol = solve_ivp(rhs, (0, 3), [0.1, 0.0, -0.2, 3.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-13, t_eval=t)
    E = np.array([energy(sol.y[:4, i]) for i in range(t.size)])
    np.testing.assert_allclose(E - E[0], sol.y[4], atol=1e-9 * E.max())
