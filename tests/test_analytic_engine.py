"""The analytic engine: closed-loop identities, convergence, divergence, determinism."""

from __future__ import annotations

import dataclasses
import numpy as np
import pytest

from spa_mj.model import plant
from spa_mj.run.assemble import assemble
from spa_mj.controllers.base import Controller
from spa_mj.engines.analytic import simulate
from spa_mj.run.metrics import compute_metrics
from spa_mj.engines.record import record_grid
from spa_mj.model.signals import NoiseDisturbance

from .conftest import run_analytic, scenario


def test_surface_identity_along_closed_loop():
    """s' = F + v + f4 u + (a3/Jd) d along a closed-loop SPA run (numerical derivative of s)."""
    a, r = run_analytic(
        "controller.rbf.input_scale=auto", "sim.t_final=3", "sim.t_steady=1", "sim.record_dt=0.0001",
        "sim.rtol=1e-11", "sim.atol=1e-12",
    )
    nom = a.controller.surface.nominal
    a1, a2, a3 = plant.output_coefficients(nom)
    dt = 1e-4
    i = np.arange(np.searchsorted(r.t, 1.0), r.t.size - 2)
    ds = (r.s[i - 2] - 8 * r.s[i - 1] + 8 * r.s[i + 1] - r.s[i + 2]) / (12 * dt)
    rhs = np.empty(i.size)
    for n, k in enumerate(i):
        st = a.controller.surface.state(r.t[k], r.x[k])
        rhs[n] = st.F + st.v + plant.f4(nom) * r.u[k] + a3 / nom.Jd * a.disturbance.value(r.t[k])
    assert np.max(np.abs(ds - rhs)) <= 1e-4 * np.max(np.abs(rhs))


def test_ideal_controller_gives_exponential_surface_and_zero_error():
    a, r = run_analytic("controller.kind=ideal", "disturbance.kind=none")
    eps = a.scenario.controller.eps
    s0 = r.s[0]
    assert abs(s0) > 100
    assert np.max(np.abs(r.s - s0 * np.exp(-r.t / eps))) <= 1e-6 * abs(s0)
    assert np.max(np.abs(r.e[r.t >= 10])) < 1e-6
    assert np.max(np.abs(r.e[r.t >= 19])) < np.max(np.abs(r.e[r.t <= 1])) * 1e-6


def test_ideal_with_step_disturbance_matches_closed_form():
    """s' = -s/ε + (a3/Jd) d: a step at t_start adds ε (a3/Jd) A (1 - exp(-(t - t_s)/ε))."""
    A, ts = 0.01, 1.3
    a, r = run_analytic("controller.kind=ideal", "disturbance.kind=step", f"disturbance.amplitude={A}",
                        f"disturbance.t_start={ts}", "sim.t_final=3", "sim.t_steady=2")
    nom = a.controller.surface.nominal
    eps = a.scenario.controller.eps
    a3 = plant.output_coefficients(nom)[2]
    forced = np.where(r.t >= ts, eps * a3 / nom.Jd * A * (1 - np.exp(-(r.t - ts) / eps)), 0.0)
    expected = r.s[0] * np.exp(-r.t / eps) + forced
    assert np.max(np.abs(r.s - expected)) <= 1e-6 * abs(r.s[0])


def test_spa_literal_never_engages(run1_literal):
    a, r = run1_literal
    assert np.max(r.hh) < 1e-20
    # φ̂ >= 0 holds for the ODE; the solver keeps it to within its absolute tolerance
    # (its interpolant reaches -3e-221 here, a rounding artefact far below atol)
    assert np.min(r.adaptive) >= -a.scenario.sim.atol
    assert np.max(np.abs(r.u)) < 1e-20  # the literal controller never acts


def test_spa_engaged_tracks(run1_engaged):
    a, r = run1_engaged
    m = compute_metrics(r, a.scenario.sim.t_steady)
    assert not r.diverged
    assert np.min(r.adaptive) >= -a.scenario.sim.atol
    assert m["rms_error_ss"] < 0.05
    assert np.max(r.hh) > 1e-3  # the network is engaged


def test_phi_hat_nonnegative_from_zero_any_preset():
    """φ̂' = (γ/2a²) s² hᵀh − η φ̂ ≥ −η φ̂: φ̂ cannot cross zero from φ̂(0) = 0."""
    for ov in (("controller.eps=0.01", "controller.gamma=100", "controller.eta=100"),
               ("controller.gamma=1", "controller.eta=50")):
        a, r = run_analytic("controller.rbf.input_scale=auto", "sim.t_final=5", "sim.t_steady=2", *ov)
        assert np.min(r.adaptive) >= -a.scenario.sim.atol  # to the solver's absolute tolerance


def test_lqr_tracks_the_sine():
    a, r = run_analytic("controller.kind=lqr", "disturbance.kind=none")
    assert np.max(np.abs(r.e[r.t >= 10])) < 1e-6  # exact feed-forward + stable feedback
    a, r = run_analytic("controller.kind=lqr")
    assert compute_metrics(r, 10.0)["rms_error_ss"] < 0.05


@pytest.mark.slow
def test_default_tolerances_converge_metrics(run1_engaged):
    """Every metric at the default tolerances is within 0.1% of a 100x tighter run."""
    a, r = run1_engaged
    _, tight = run_analytic("controller.rbf.input_scale=auto", "sim.rtol=1e-10", "sim.atol=1e-12")
    m, mt = compute_metrics(r, 10.0), compute_metrics(tight, 10.0)
    for key in ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy", "final_adaptive"):
        assert m[key] == pytest.approx(mt[key], rel=1e-3), key


def test_same_scenario_gives_identical_arrays(run1_engaged):
    _, r1 = run1_engaged
    _, r2 = run_analytic("controller.rbf.input_scale=auto")
    for name in ("t", "x", "z", "u", "s", "e", "hh"):
        np.testing.assert_array_equal(getattr(r1, name), getattr(r2, name))


def test_noise_disturbance_is_seeded_and_continuous():
    d1 = NoiseDisturbance(0.5, 0.01, seed=3, t_final=2.0)
    d2 = NoiseDisturbance(0.5, 0.01, seed=3, t_final=2.0)
    d3 = NoiseDisturbance(0.5, 0.01, seed=4, t_final=2.0)
    t = np.linspace(0, 2, 777)
    v1 = [d1.value(x) for x in t]
    assert v1 == [d2.value(x) for x in t]
    assert v1 != [d3.value(x) for x in t]
    assert abs(d1.value(0.015 - 1e-12) - d1.value(0.015 + 1e-12)) < 1e-9
    samples = np.array([d1.value(k * 0.01) for k in range(200)])
    assert 0.4 < samples.std() < 0.6


def test_divergence_is_detected_with_its_time():
    """Positive feedback (kp < 0) blows up: the run is reported, not crashed."""
    a, r = run_analytic("controller.kind=pid", "controller.kp=-50", "controller.kd=0", "controller.ki=0",
                        "sim.divergence_bound=100", "disturbance.kind=none")
    assert r.diverged and 0 < r.diverged_at < a.scenario.sim.t_final
    assert "divergence_bound" in r.reason
    assert np.all(np.isfinite(r.x)) and r.t[-1] <= r.diverged_at
    m = compute_metrics(r, 10.0)
    assert m["diverged"] and m["rms_error_ss"] is None and m["diverged_at"] == r.diverged_at


class _OverflowOnce(Controller):
    """The ideal law, but the first evaluation after ``t_bad`` raises OverflowError."""

    name = "overflow_once"

    def __init__(self, inner, t_bad):
        super().__init__(inner.surface)
        self.inner, self.t_bad, self.raised = inner, t_bad, False
        self.n_z = inner.n_z

    def evaluate(self, t, x, z):
        if t > self.t_bad and not self.raised:
            self.raised = True
            raise OverflowError("a trial point of a long step")
        return self.inner.evaluate(t, x, z)


def test_a_failure_the_trajectory_does_not_have_is_stepped_past():
    """A floating-point failure inside a long solver step sends the engine back to the last
    accepted step, one grid interval at a time; when the trajectory itself is fine there,
    the run goes on to t_final (and matches the undisturbed run to the tolerances)."""
    a = assemble(scenario("controller.kind=ideal", "sim.t_final=1", "sim.t_steady=0.5"))
    ref = simulate(a)
    b = dataclasses.replace(a, controller=_OverflowOnce(a.controller, 0.3))
    r = simulate(b)
    assert b.controller.raised
    assert not r.diverged and r.t.size == ref.t.size
    np.testing.assert_allclose(r.x, ref.x, rtol=0, atol=1e-6)


def test_stepped_solver_equals_solve_ivp_on_the_grid():
    """The engine steps the SciPy solver itself (to keep the tape of a failing run);
    on a run without breakpoints it reproduces solve_ivp(t_eval = grid) bit for bit."""
    from scipy.integrate import solve_ivp

    from spa_mj.engines.analytic import closed_loop_rhs

    a = assemble(scenario("controller.rbf.input_scale=auto", "sim.t_final=0.5", "sim.t_steady=0.2"))
    r = simulate(a)
    grid = record_grid(0.5, a.sim.record_dt)
    y0 = np.concatenate([a.x0, a.controller.initial_state()])
    sol = solve_ivp(closed_loop_rhs(a), (0.0, 0.5), y0, method=a.sim.method, t_eval=grid,
                    rtol=a.sim.rtol, atol=a.sim.atol)
    assert sol.status == 0
    np.testing.assert_array_equal(r.x, sol.y[:4].T)
    np.testing.assert_array_equal(r.z, sol.y[4:].T)
    assert r.steps == sol.nfev


def test_backlash_keeps_the_loop_honest():
    """A dead band inside ±b/2 (analytic engine): small b barely changes LQR tracking,
    and the spring carries no torque while |z| < b/2."""
    _, r0 = run_analytic("controller.kind=lqr", "sim.t_final=5", "sim.t_steady=2")
    _, rb = run_analytic("controller.kind=lqr", "plant.backlash=0.002", "sim.t_final=5", "sim.t_steady=2")
    assert not rb.diverged
    assert np.max(np.abs(rb.x[:, 0] - r0.x[:, 0])) > 1e-6  # it is simulated
    assert compute_metrics(rb, 2.0)["rms_error_ss"] < 0.05


@pytest.mark.slow
def test_eps_cancels_under_the_engaged_preset():
    """With σ from α(0), the scaled input s/(ε σ6) = s b/|s(0)| does not depend on ε, and ε
    enters SPA only through α (docs/equations.md §6): two ε give the same run."""
    _, ra = run_analytic("controller.rbf.input_scale=auto", "controller.eps=0.1", "sim.t_final=3", "sim.t_steady=1")
    _, rb = run_analytic("controller.rbf.input_scale=auto", "controller.eps=0.01", "sim.t_final=3", "sim.t_steady=1")
    np.testing.assert_allclose(ra.x, rb.x, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(ra.adaptive, rb.adaptive, rtol=1e-6, atol=1e-9)
    # under a fixed scaling, ε does change the run
    scale = "controller.rbf.input_scale=[1,1,1,1,23.4,234,500]"
    _, rc = run_analytic(scale, "controller.eps=0.1", "sim.t_final=3", "sim.t_steady=1")
    _, rd = run_analytic(scale, "controller.eps=0.01", "sim.t_final=3", "sim.t_steady=1")
    assert np.max(np.abs(rc.x[:, 0] - rd.x[:, 0])) > 1e-4


@pytest.mark.slow
def test_transient_torque_spike_is_hidden_by_the_record_grid():
    """Run 1's transient holds a torque spike two orders above what the 1 ms grid shows
    (measured: 325 N m near t = 0.156 s on a 1 µs grid, 1.85 N m on the 1 ms grid)."""
    ov = ("controller.rbf.input_scale=auto", "sim.t_final=0.3", "sim.t_steady=0.1")
    _, coarse = run_analytic(*ov)
    _, fine = run_analytic(*ov, "sim.record_dt=1e-5", "sim.rtol=1e-10", "sim.atol=1e-12")
    assert np.max(np.abs(coarse.u)) < 10.0
    assert np.max(np.abs(fine.u)) > 100.0
    # the same trajectory: the fine grid's every 100th point is the coarse grid
    np.testing.assert_allclose(fine.x[::100], coarse.x, atol=1e-5)
    # peak_abs_u sees the spike at the default tolerances, on the 1 ms grid's run
    # (measured 325.150 N m; 325.154 at rtol 1e-10; the 1 µs grid's max |u| is 324.965)
    assert coarse.peak_abs_u > 100.0
    assert 0.99 * np.max(np.abs(fine.u)) <= coarse.peak_abs_u <= 1.01 * fine.peak_abs_u


def _accepted_peak(a):
    """max |u| over the grid and over every accepted step of a Radau solver stepped here
    (independently of the engine), and max |u| over every right-hand-side evaluation."""
    import scipy.integrate

    from spa_mj.engines.analytic import closed_loop_rhs

    f = closed_loop_rhs(a)
    every = []
    evaluate = f.evaluate

    def logged(t, x, z):
        u, zdot = evaluate(t, x, z)
        every.append(abs(u))
        return u, zdot

    f.evaluate = logged
    u_of = a.controller.u
    y0 = np.concatenate([a.x0, a.controller.initial_state()])
    accepted = [abs(u_of(0.0, y0[:4], y0[4:]))]
    with np.errstate(over="raise", invalid="raise", divide="raise"):
        solver = scipy.integrate.Radau(f, 0.0, y0, a.sim.t_final, rtol=a.sim.rtol, atol=a.sim.atol)
        while solver.status == "running":
            solver.step()
            accepted.append(abs(u_of(solver.t, solver.y[:4], solver.y[4:])))
    return max(accepted), max(every)


@pytest.mark.parametrize("overrides", [
    ("controller.rbf.input_scale=auto", "sim.t_final=0.3", "sim.t_steady=0.1"),
    ("controller.kind=full_rbf", "controller.rbf.input_scale=auto", "sim.t_final=0.25", "sim.t_steady=0.1"),
], ids=["spa", "full_rbf"])
def test_peak_abs_u_is_over_the_accepted_steps_only(overrides):
    """The engine's peak equals max |u| over the accepted steps of an independently stepped
    solver (and the grid), and differs from the max over every evaluation: the Newton
    iterates and rejected trial points, which overshoot the spike, never enter."""
    a, r = run_analytic(*overrides)
    accepted, every = _accepted_peak(a)
    assert r.peak_abs_u == max(accepted, float(np.max(np.abs(r.u))))
    assert every > r.peak_abs_u


@pytest.mark.parametrize("overrides", [
    ("controller.kind=ideal",),
    ("controller.kind=lqr",),
    ("controller.kind=pid", "sim.x0=[0,0,0,0]"),
    ("controller.rbf.input_scale=literal",),
    pytest.param(("controller.kind=full_rbf", "controller.rbf.input_scale=auto"), marks=pytest.mark.slow),
    ("controller.kind=lqr", "disturbance.kind=step", "disturbance.t_start=0.5005"),
    ("controller.kind=pid", "controller.kp=-50", "controller.kd=0", "controller.ki=0",
     "sim.divergence_bound=100", "disturbance.kind=none"),
], ids=["ideal", "lqr", "pid", "spa_literal", "full_rbf", "step", "diverged"])
def test_peak_abs_u_is_at_least_the_grid_max(overrides):
    _, r = run_analytic(*overrides, "sim.t_final=1", "sim.t_steady=0.5")
    assert r.peak_abs_u is not None and r.u.size > 0
    assert r.peak_abs_u >= float(np.max(np.abs(r.u)))


@pytest.mark.parametrize("kind", ["ideal", "lqr", "pid"])
def test_peak_of_a_smooth_torque_is_the_grid_max_to_the_sampling_error(kind):
    """Smooth controllers from rest, whose accepted steps are coarser than the 1 ms grid: the
    peak is not always the grid max (measured: ideal 1.5e-7 N m above it, at an interior
    maximum), but within the grid's sampling error of a maximum, |u''| dt²/8 <= max|Δ²u|/8."""
    _, r = run_analytic(f"controller.kind={kind}", "sim.x0=[0,0,0,0]", "sim.t_final=3", "sim.t_steady=1")
    assert r.extra["accepted_steps"] < r.t.size
    grid_max = float(np.max(np.abs(r.u)))
    bound = float(np.max(np.abs(np.diff(r.u, 2)))) / 8
    assert grid_max <= r.peak_abs_u <= grid_max + bound


def test_setup_time_is_separate_from_the_loop():
    """setup_time_s (assembly to loop) and wall_time_s (the loop alone) are disjoint parts of
    one call: both finite and >= 0, and together no longer than the call itself (counting
    the loop in both would exceed it; no ratio of two timings is asserted, which load can flip)."""
    import math
    import time

    a = assemble(scenario("controller.kind=lqr", "sim.t_final=1", "sim.t_steady=0.5"))
    t0 = time.perf_counter()
    r = simulate(a)
    elapsed = time.perf_counter() - t0
    assert all(math.isfinite(v) and v >= 0.0 for v in (r.setup_time_s, r.wall_time_s))
    assert r.wall_time_s > 0.0 and r.steps > 0  # the loop ran and was timed
    assert r.setup_time_s + r.wall_time_s <= elapsed
