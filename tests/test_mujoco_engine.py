"""The MuJoCo engine against the analytic one (callback machinery: test_mujoco_callbacks.py).

Parity bounds: Euler 3e-4 rad, RK4 1e-5 rad on the load angle, steady-state metrics 2%;
convergence orders are measured against a tight analytic reference.
The runs use the default native callbacks (the same trajectories as the Python
ones, bit for bit: tests/test_mujoco_native.py); one short parity run keeps the
Python callback path honest against the analytic engine. The 20 s runs are
marked slow and each analytic reference is computed once per module.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spa_mj.run.assemble import assemble
from spa_mj.controllers.base import EMPTY, Controller
from spa_mj.engines import analytic as A
from spa_mj.engines import mujoco as E
from spa_mj.run.metrics import compute_metrics
from spa_mj.scenario import load_scenario

#: The paper's run 1 (a file of the repository, found from this file, not from the cwd).
RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")


def kind_set(kind):
    """The ``--set`` that switches run 1 to controller ``kind``, keeping run 1's values.

    Run 1's network keys (eps, eta, gamma, rbf) belong to spa and full_rbf;
    the other kinds get their own section (ideal with run 1's eps).
    """
    if kind in ("spa", "full_rbf"):
        return f'controller.kind="{kind}"'
    if kind == "ideal":
        return 'controller={kind="ideal", eps=0.1}'
    return f'controller={{kind="{kind}"}}'


def sc_of(*overrides, t_final=None):
    """Run 1 under Euler at h = 1e-5 s, the former MuJoCo default (step counts and stage times below derive from it)."""
    ov = ["sim.integrator=Euler", "sim.timestep=1e-5", *overrides]
    if t_final is not None:
        ov += [f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}"]
    return load_scenario(RUN1, ov)


def mj(sc, integrator="Euler", h=1e-5, *more):
    sim = dataclasses.replace(sc.sim, engine="mujoco", integrator=integrator, timestep=h)
    for kv in more:
        k, v = kv
        sim = dataclasses.replace(sim, **{k: v})
    return E.simulate(assemble(sc.replace(sim=sim)))


def tight(sc):
    return A.simulate(assemble(sc.replace(sim=dataclasses.replace(sc.sim, rtol=1e-12, atol=1e-14))))


# ------------------------------------------------------------------ parity (20 s)


@pytest.fixture(scope="module")
def analytic_run1():
    cache = {}

    def get(kind):
        if kind not in cache:
            cache[kind] = A.simulate(assemble(sc_of(kind_set(kind))))
        return cache[kind]

    return get


def _metric_close(rm, ra, sc):
    mm = compute_metrics(rm, sc.sim.t_steady)
    ma = compute_metrics(ra, sc.sim.t_steady)
    # the steady-state metrics (window [t_steady, t_final]); whole-run ones such as
    # max|u| are not compared: SPA under Euler at 1e-5 peaks at |u| = 6.79 in the
    # first second against 1.85 analytic (h f4 K near its stability limit, docs/equations.md §9)
    for key in ("rms_error_ss", "max_error_ss"):
        assert mm[key] == pytest.approx(ma[key], rel=0.02), key
    return mm, ma


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["spa", "ideal"])
def test_parity_euler_20s(kind, analytic_run1):
    sc = sc_of(kind_set(kind))
    ra = analytic_run1(kind)
    rm = mj(sc, "Euler")
    assert not rm.diverged and rm.t.shape == ra.t.shape and rm.steps == 2_000_000
    err = np.abs(rm.x[:, 0] - ra.x[:, 0])
    print(f"{kind} Euler 1e-5 20 s: max|dx1| = {err.max():.3g} at t = {rm.t[err.argmax()]:.3f}")
    assert err.max() < 3e-4
    _metric_close(rm, ra, sc)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["spa", "ideal"])
def test_parity_rk4_20s(kind, analytic_run1):
    sc = sc_of(kind_set(kind))
    ra = analytic_run1(kind)
    rm = mj(sc, "RK4")
    assert not rm.diverged
    err = np.abs(rm.x[:, 0] - ra.x[:, 0])
    print(f"{kind} RK4 1e-5 20 s: max|dx1| = {err.max():.3g} at t = {rm.t[err.argmax()]:.3f}")
    assert err.max() < 1e-5
    _metric_close(rm, ra, sc)


@pytest.mark.slow
def test_parity_full_rbf():
    """full_rbf, run 1 engaged: the network disengages near 0.8 s and the
    tracking error then grows to tens of rad along the plant's rigid mode.
    There the loop amplifies any O(h) difference (Euler at 1e-5 and at 5e-6
    both end ~0.1 rad away from the analytic run, not in proportion to h),
    so the Euler bound is checked where the loop is well conditioned
    (first 0.5 s) and the RK4 bound over 1.5 s (measured 2e-8 there; over 5 s
    RK4 too drifts away, 6.1e-4 rad at 5 s)."""
    sc = sc_of(kind_set("full_rbf"), t_final=1.5)
    ra = tight(sc)  # at rtol 1e-8 the analytic run itself is 1e-4 off here
    rk = mj(sc, "RK4")
    err = np.abs(rk.x[:, 0] - ra.x[:, 0])
    print(f"full_rbf RK4 1e-5 1.5 s: max|dx1| = {err.max():.3g}")
    assert err.max() < 1e-5
    sc_e = sc_of(kind_set("full_rbf"), t_final=0.5)
    re = mj(sc_e, "Euler")
    err = np.abs(re.x[:, 0] - ra.x[: re.t.size, 0])
    print(f"full_rbf Euler 1e-5 0.5 s: max|dx1| = {err.max():.3g}")
    assert err.max() < 3e-4


@pytest.mark.slow
def test_parity_full_rbf_20s_where_it_tracks():
    """full_rbf over the full 20 s where its loop is well conditioned: run 1 without
    the disturbance, where the full-weight network keeps tracking (steady rms
    4.4e-4 rad). Both parity bounds hold over the whole run (measured:
    Euler 2.5e-4 rad near t = 1.1 s, RK4 9.6e-10 rad, at the level of the analytic
    run's own error at default tolerances), and the steady metrics agree."""
    sc = sc_of(kind_set("full_rbf"), 'disturbance.kind="none"')
    ra = A.simulate(assemble(sc))  # default tolerances: 1e-9 rad from a 100x tighter run
    for integrator, bound in (("Euler", 3e-4), ("RK4", 1e-5)):
        rm = mj(sc, integrator)
        assert not rm.diverged
        err = np.abs(rm.x[:, 0] - ra.x[:, 0])
        print(f"full_rbf d=0 {integrator} 20 s: max|dx1| = {err.max():.3g} at t = {rm.t[err.argmax()]:.3g}")
        assert err.max() < bound
        _metric_close(rm, ra, sc)


def test_parity_python_callbacks_1s():
    """The readable Python callback path (sim.callbacks = "python") against the analytic
    engine: SPA, run 1, first second (the transient), Euler at 1e-5."""
    sc = sc_of(t_final=1.0)
    ra = A.simulate(assemble(sc))
    rp = mj(sc, "Euler", 1e-5, ("callbacks", "python"))
    assert rp.extra["callbacks"] == "python" and not rp.diverged
    err = np.abs(rp.x[:, 0] - ra.x[:, 0])
    print(f"spa Euler 1e-5 1 s, Python callbacks: max|dx1| = {err.max():.3g}")
    assert err.max() < 3e-4


# --------------------------------------------------------- convergence orders


def _order(sc, integrator, h1, ref):
    e = []
    for h in (2 * h1, h1):
        r = mj(sc, integrator, h)
        assert not r.diverged
        e.append(np.max(np.abs(r.x - ref.x)))
    return math.log2(e[0] / e[1]), e


def test_convergence_order_ideal():
    sc = sc_of(kind_set("ideal"), "sim.record_dt=0.002", t_final=1.0)
    ref = tight(sc)
    p_euler, e = _order(sc, "Euler", 5e-5, ref)
    print(f"ideal Euler errors {e}, order {p_euler:.3f}")
    assert 0.9 < p_euler < 1.1
    p_rk4, e = _order(sc, "RK4", 1e-3, ref)  # above the reference floor ~1e-11
    print(f"ideal RK4 errors {e}, order {p_rk4:.3f}")
    assert 3.7 < p_rk4 < 4.3


@pytest.mark.slow
def test_convergence_order_spa():
    """SPA, run 1's first 0.1 s (the transient, phi grows to 2.5): Euler first order, RK4 fourth.

    The loop is stiff (s-pole near -f4 K, docs/equations.md §9), so the steps must be small
    for either method to be in its asymptotic regime. Measured (max error over the four
    states against the analytic engine at rtol 1e-12): the observed RK4 order for the step
    pairs (1e-5, 5e-6), (5e-6, 2.5e-6), (2.5e-6, 1.25e-6), (1.25e-6, 6.25e-7) is 4.34,
    3.49, 3.76, 3.90, the deficit from 4 shrinking by about half per halving once h is
    small enough; Euler's for (2e-5, 1e-5) ... (2.5e-6, 1.25e-6) is 1.27, 1.04, 1.02, 1.01.
    The last pair of each is used (RK4 errors 1.2e-7 and 8.3e-9, far above the reference's
    floor). Tolerances: RK4 +-0.2, twice its measured deficit 0.10; Euler +-0.05, over twice
    the previous pair's deficit 0.02. Both are far from the neighbouring orders (3 or 5,
    0 or 2). Over 0.5 s the same RK4 steps give 4.5 (the later, stiffer dynamics are not
    yet asymptotic there): the short window is the one that is.
    """
    sc = sc_of("sim.record_dt=0.001", t_final=0.1)
    ref = tight(sc)
    p_euler, e1 = _order(sc, "Euler", 1.25e-6, ref)
    p_rk4, e2 = _order(sc, "RK4", 6.25e-7, ref)
    print(f"SPA observed order: Euler {p_euler:.3f} {e1}, RK4 {p_rk4:.3f} {e2}")
    assert 0.95 < p_euler < 1.05  # measured 1.008
    assert 3.8 < p_rk4 < 4.2  # measured 3.899


@pytest.mark.parametrize("on", [pytest.param("drive", marks=pytest.mark.slow), "load"])
def test_time_varying_disturbance_at_rk4_stages(on):
    """A disturbance frozen per step would make RK4 first order."""
    sc = sc_of(kind_set("ideal"), "disturbance.frequency=40.0", "disturbance.amplitude=2.0",
               f'disturbance.on="{on}"', "sim.record_dt=0.002", t_final=1.0)
    ref = tight(sc)
    p, e = _order(sc, "RK4", 1e-3, ref)
    print(f"disturbance on {on}: RK4 errors {e}, order {p:.3f}")
    assert 3.7 < p < 4.3
    assert e[1] < 1e-6


def test_disturbance_and_controller_called_at_stage_times():
    sc = sc_of(t_final=0.002)
    a = assemble(sc)
    seen_d, seen_c = [], []
    value, evaluate = a.disturbance.value, a.controller.evaluate
    a.disturbance.value = lambda t: (seen_d.append(t), value(t))[1]
    a.controller.evaluate = lambda t, x, z: (seen_c.append(t), evaluate(t, x, z))[1]
    a = dataclasses.replace(a, sim=dataclasses.replace(sc.sim, integrator="RK4", engine="mujoco"))
    r = E.simulate(a)
    h = 1e-5
    n = r.steps
    assert n == 200
    stages = np.array([[k * h, k * h + h / 2, k * h + h / 2, k * h + h] for k in range(n)]).ravel()
    # one controller evaluation and one disturbance evaluation per stage, at the stage time
    # (make_record then evaluates u once per grid point: the remaining calls)
    assert len(seen_c) == 4 * n + r.t.size and len(seen_d) == 4 * n
    assert np.allclose(seen_c[: 4 * n], stages, rtol=0, atol=1e-12)
    assert np.allclose(seen_d, stages, rtol=0, atol=1e-12)


# ------------------------------------------------------------- sampled mode


def _sampled(sc, period):
    sim = dataclasses.replace(sc.sim, engine="mujoco", control_mode="sampled", control_period=period)
    return E.simulate(assemble(sc.replace(sim=sim)))


@pytest.mark.parametrize("kind", ["ideal", pytest.param("lqr", marks=pytest.mark.slow)])
def test_sampled_small_period_is_first_order(kind):
    sc = sc_of(kind_set(kind), t_final=1.0)
    cont = mj(sc, "Euler")
    same = _sampled(sc, 1e-5)  # period = timestep: continuous Euler, up to round-off
    assert np.max(np.abs(same.x - cont.x)) < 1e-9
    e = []
    for T in (2e-4, 1e-4):
        r = _sampled(sc, T)
        assert not r.diverged and r.extra["control_period"] == pytest.approx(T)
        e.append(np.max(np.abs(r.x - cont.x)))
    print(f"{kind} sampled vs continuous: {e}")
    assert 1.6 < e[0] / e[1] < 2.4  # O(period)


def test_sampled_large_period_diverges_not_crashes():
    # LQR at 20 ms grows without bound. (SPA and the ideal law sampled at 1-100 ms
    # lose tracking, |e| up to 1e2-1e4 rad, but stay bounded: their networks /
    # cancellations saturate, so they are not "diverged" by the bound.)
    sc = sc_of(kind_set("lqr"), t_final=3.0)
    r = _sampled(sc, 2e-2)
    assert r.diverged and r.reason and 0.0 < r.diverged_at <= 3.0
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.u))
    assert r.t[-1] < r.diverged_at
    print(f"lqr sampled T = 20 ms: diverged at {r.diverged_at} s: {r.reason}")


def test_mujoco_warning_is_divergence():
    sc = sc_of(kind_set("lqr"), t_final=3.0)
    sc = sc.replace(sim=dataclasses.replace(sc.sim, divergence_bound=1e300))
    r = _sampled(sc, 2e-2)
    assert r.diverged and ("MuJoCo warning" in r.reason or "non-finite" in r.reason)
    assert np.all(np.isfinite(r.x))
    print(f"bound 1e300: {r.reason} at {r.diverged_at}")


# ------------------------------------------------------------ record contract


class _Const(Controller):
    name = "const"

    def __init__(self, surface, torque):
        super().__init__(surface)
        self.torque = torque

    def evaluate(self, t, x, z):
        return self.torque, EMPTY


def test_friction_engine_stick_and_slide():
    """Coulomb friction on the drive: stuck below the breakaway torque, sliding above it."""
    sc = load_scenario(RUN1, ["plant.drive_friction=0.1", 'disturbance.kind="none"', "sim.t_final=0.5",
                              "sim.t_steady=0.25", 'sim.engine="mujoco"', "sim.x0=[0.0, 0.0, 0.0, 0.0]"])
    a = assemble(sc)
    for torque, moves in ((0.08, False), (0.3, True)):
        b = dataclasses.replace(a, controller=_Const(a.controller.surface, torque))
        r = E.simulate(b)
        assert not r.diverged
        if moves:
            assert r.x[-1, 2] > 1e-2
        else:
            assert np.max(np.abs(r.x[:, 2])) < 1e-6


def test_backlash_parity_rk4():
    """Both engines model the dead band: they must agree."""
    sc = sc_of(kind_set("ideal"), "plant.backlash=0.01", t_final=1.0)
    ra = tight(sc)
    r = mj(sc, "RK4")
    err = np.max(np.abs(r.x[:, 0] - ra.x[:, 0]))
    print(f"backlash 0.01 rad, ideal, RK4 1e-5: max|dx1| = {err:.3g}")
    assert err < 1e-6


@pytest.mark.slow
def test_cli_simulate_writes_model_xml(tmp_path):
    out = tmp_path / "res"
    cmd = [sys.executable, "-m", "spa_mj.cli", "simulate", RUN1, "--engine", "mujoco",
           "--set", "sim.t_final=0.02", "--set", "sim.t_steady=0.01", "--set", "sim.timestep=1e-5", "--set", "sim.integrator=Euler",
           "--no-plots", "--out", str(out)]
    subprocess.run(cmd, check=True, cwd=str(tmp_path), capture_output=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res"]  # nothing else in the cwd
    assert (out / "model.xml").read_text(encoding="utf-8").startswith("<mujoco")
    meta = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert meta["engine"] == "mujoco" and meta["steps"] == 2000
