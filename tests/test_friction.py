"""Coulomb friction with stick-slip on the analytic engine: closed forms, energy, MuJoCo parity.

The closed forms are those of a rigid inertia ``J`` under Coulomb friction
``F`` (spring and damping removed from the simulated plant): a free shaft
with velocity ``v0`` decelerates at ``F/J`` and stops at ``t = J v0 / F``; a
constant torque ``|T| <= F`` never moves it, ``|T| > F`` accelerates it at
``(|T| - F)/J``; a torque ramp ``r t`` releases it at ``t* = F/r`` and
``θ = r (t - t*)³ / (6 J)`` afterwards.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from spa_mj.controllers.base import Controller
from spa_mj.engines import simulate
from spa_mj.engines.analytic import simulate as simulate_analytic
from spa_mj.engines.friction import friction_work_rate
from spa_mj.run import pipeline
from spa_mj.run.assemble import assemble
from spa_mj.scenario import load_scenario

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")
EMPTY = np.empty(0)


class _Torque(Controller):
    """A stateless torque ``f(t)`` (N m) on the drive, whatever the state."""

    name = "torque"

    def __init__(self, surface, f):
        super().__init__(surface)
        self.f = f

    def evaluate(self, t, x, z):
        return self.f(t), EMPTY

    def u(self, t, x, z):
        return self.f(t)


FREE = {"k": 0.0, "c11": 0.0, "c12": 0.0}


def _run(f, overrides=(), params=FREE, **plant):
    """The analytic engine on the drive with torque ``f(t)``; no disturbance.

    ``params`` replaces fields of the simulated plant's parameters (default:
    k = c11 = c12 = 0, two free inertias; values the scenario would refuse);
    ``plant`` sets ``drive_friction``/``load_friction`` (N m).
    """
    sc = load_scenario(None, ['disturbance.kind="none"', *overrides])
    a = assemble(sc)
    pl = dataclasses.replace(a.plant, params=dataclasses.replace(a.plant.params, **params), **plant)
    a = dataclasses.replace(a, controller=_Torque(a.controller.surface, f), plant=pl)
    return a, simulate_analytic(a)


# ------------------------------------------------------------------ closed forms


@pytest.mark.parametrize("shaft, v0", [("drive", 0.7), ("drive", -1.3), ("load", 0.93)])
def test_free_inertia_decelerates_at_F_over_J_and_stops_exactly_at_J_v0_over_F(shaft, v0):
    F = 0.1
    ivel = 3 if shaft == "drive" else 1
    x0 = [0.0, 0.0, 0.0, 0.0]
    x0[ivel] = v0
    a, r = _run(lambda t: 0.0, [f"sim.x0={x0}", "sim.t_final=4", "sim.t_steady=2", "sim.record_dt=1e-4"],
                **{f"{shaft}_friction": F})
    J = a.plant.params.Jd if shaft == "drive" else a.plant.params.Jl
    t_stop = J * abs(v0) / F
    assert 0.0 < t_stop < 4.0 and not r.diverged
    v = r.x[:, ivel]
    v_exp = np.where(r.t < t_stop, v0 - np.sign(v0) * F / J * r.t, 0.0)
    theta_exp = np.where(r.t < t_stop, v0 * r.t - np.sign(v0) * 0.5 * F / J * r.t**2, 0.5 * v0 * t_stop)
    assert np.max(np.abs(v - v_exp)) <= 1e-12 * abs(v0)
    assert np.max(np.abs(r.x[:, ivel - 1] - theta_exp)) <= 1e-12 * abs(v0 * t_stop)
    after = r.t > t_stop * (1 + 1e-12)  # the stop is located to rounding
    assert np.all(v[after] == 0.0), "stuck: the velocity is held at exactly 0"
    assert np.all(r.x[after, ivel - 1] == r.x[after, ivel - 1][0]), "stuck: the angle does not creep"
    assert r.extra["friction_events"] == 1  # the stop; never released (no torque)


@pytest.mark.parametrize("T", [0.08, -0.099, 0.3, -0.25])
def test_constant_torque_below_F_never_moves_above_F_accelerates_at_T_minus_F_over_J(T):
    F = 0.1
    a, r = _run(lambda t: T, ["sim.x0=[0, 0, 0, 0]", "sim.t_final=1", "sim.t_steady=0.5"], drive_friction=F)
    Jd = a.plant.params.Jd
    if abs(T) <= F:
        assert np.all(r.x == 0.0)
    else:
        acc = np.sign(T) * (abs(T) - F) / Jd
        assert np.max(np.abs(r.x[:, 3] - acc * r.t)) <= 1e-12 * abs(acc)
        assert np.max(np.abs(r.x[:, 2] - 0.5 * acc * r.t**2)) <= 1e-12 * abs(acc)
    assert r.extra["friction_events"] == 0  # decided at t = 0, never changed


def test_torque_ramp_releases_at_F_over_r_and_follows_the_cubic():
    F, rate = 0.1, 0.37  # N m, N m/s: breakaway at t* = 0.27027... s, off the record grid
    a, r = _run(lambda t: rate * t, ["sim.x0=[0, 0, 0, 0]", "sim.t_final=0.6", "sim.t_steady=0.3"],
                drive_friction=F)
    Jd, t_star = a.plant.params.Jd, F / rate
    assert np.all(r.x[r.t <= t_star] == 0.0)
    th = np.where(r.t > t_star, rate * (r.t - t_star) ** 3 / (6 * Jd), 0.0)
    assert np.max(np.abs(r.x[:, 2] - th)) <= 1e-9 * np.max(th)
    assert r.extra["friction_events"] == 1


def test_spring_mass_loses_2F_over_k_per_half_cycle_and_sticks_where_the_spring_cannot_break_away():
    """The load on the spring, the drive held by its friction, no damping: the classic closed form.

    Each half cycle from a turning point A_n is a cosine of frequency sqrt(k/Jl)
    about the shifted centre c_n = sign(A_n) F/k, so A_(n+1) = 2 c_n - A_n; the load
    sticks at the first turning point with |k A_n| <= F and stays there.
    """
    F, A0 = 0.3, 0.25
    a, r = _run(lambda t: 0.0, [f"sim.x0=[{A0}, 0, 0, 0]", "sim.t_final=5", "sim.t_steady=2.5",
                                "sim.rtol=1e-11", "sim.atol=1e-13"],
                params={"c11": 0.0, "c12": 0.0}, load_friction=F, drive_friction=10.0)
    p = a.plant.params
    assert p.k * A0 / p.gr < 10.0  # the drive never breaks away
    w = np.sqrt(p.k / p.Jl)
    expected = np.empty_like(r.t)
    A, t_n, stops = A0, 0.0, 0
    while True:
        if abs(p.k * A) <= F:  # stuck for good
            expected[r.t >= t_n] = A
            break
        c = np.sign(A) * F / p.k
        half = (r.t >= t_n) & (r.t < t_n + np.pi / w)
        expected[half] = c + (A - c) * np.cos(w * (r.t[half] - t_n))
        A, t_n, stops = 2 * c - A, t_n + np.pi / w, stops + 1
    assert stops >= 3 and t_n < 5.0
    print(f"{stops} half cycles, stuck at {A:.6g} rad from t = {t_n:.6g} s, "
          f"max error {np.max(np.abs(r.x[:, 0] - expected)):.3g} rad")
    assert np.max(np.abs(r.x[:, 0] - expected)) <= 1e-10 * A0  # measured 5.3e-13 rad at rtol 1e-11
    assert np.all(r.x[:, 2:] == 0.0)  # the drive stayed stuck, exactly
    assert np.all(r.x[r.t > t_n * (1 + 1e-12), 1] == 0.0)
    assert r.extra["friction_events"] == stops  # every turning point: a reversal, and the last a stop


def test_a_nan_torque_on_a_stuck_shaft_is_a_divergence_not_hidden_by_the_stick():
    """The stuck drive's acceleration is held at 0, but a NaN torque still ends the run there."""
    a, r = _run(lambda t: float("nan") if t > 0.5 else 0.0, ["sim.x0=[0, 0, 0, 0]", "sim.t_final=1",
                                                             "sim.t_steady=0.5"], drive_friction=0.1, load_friction=0.1)
    assert r.diverged and "non-finite" in r.reason
    assert r.t.size == 501 and r.t[-1] == 0.5 and 0.5 < r.diverged_at <= 0.501
    assert np.all(r.x == 0.0)


# ------------------------------------------------------------------ energy


def test_friction_work_equals_the_energy_lost_without_control():
    """Spring coupled, no damping, u = 0: ½ Jl θ2'² + ½ Jd θ1'² + ½ k z² falls by exactly the friction work.

    The friction work is ``F`` times the distance slid, ``∫ (F2 |θ2'| + F1 |θ1'|) dt``,
    taken here as ``F`` times each angle's total variation on the record (exact
    between turning points). The motion ends stuck, with the spring torque
    within both friction bands.
    """
    F1, F2 = 0.02, 0.1
    a, r = _run(lambda t: 0.0, ["sim.x0=[0, 0, 0.4, 0]", "sim.t_final=6", "sim.t_steady=3", "sim.record_dt=1e-4",
                                "sim.rtol=1e-11", "sim.atol=1e-13"],
                params={"c11": 0.0, "c12": 0.0}, drive_friction=F1, load_friction=F2)
    p = a.plant.params
    assert not r.diverged
    x = r.x
    z = x[:, 2] / p.gr - x[:, 0]
    energy = 0.5 * p.Jl * x[:, 1] ** 2 + 0.5 * p.Jd * x[:, 3] ** 2 + 0.5 * p.k * z**2
    work = np.concatenate([[0.0], np.cumsum(F2 * np.abs(np.diff(x[:, 0])) + F1 * np.abs(np.diff(x[:, 2])))])
    lost = energy[0] - energy
    print(f"E0 = {energy[0]:.6g} J, lost {lost[-1]:.9g} J, friction work {work[-1]:.9g} J, "
          f"max |lost - work| = {np.max(np.abs(lost - work)):.3g} J, events {r.extra['friction_events']}")
    assert lost[-1] > 0.9 * energy[0]  # most of the energy goes
    # The record's total variation misses at most a dt²/4 of slide per sign change of a
    # velocity inside a record interval (a: the largest acceleration, spring plus friction).
    dt = r.t[1] - r.t[0]
    tau = p.k * np.max(np.abs(z))
    bound = 0.0
    for F, J, v, arm in ((F2, p.Jl, x[:, 1], 1.0), (F1, p.Jd, x[:, 3], 1.0 / p.gr)):
        turns = np.count_nonzero(v[1:] * v[:-1] < 0.0)
        bound += F * turns * (tau * arm + F) / J * dt**2 / 4
    print(f"turning-point bound {bound:.3g} J")
    assert 0.0 < bound < 1e-5 * energy[0]
    assert np.max(np.abs(lost - work)) <= bound + 1e-10 * energy[0]
    # the rate form agrees (trapezoid over the kinks: a looser bound)
    rate = friction_work_rate(a.plant, x)
    trap = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(r.t))])
    assert np.max(np.abs(lost - trap)) <= 1e-4 * energy[0]
    # it ends stuck: both shafts exactly at rest, the spring within both friction bands
    end = x[-1]
    assert end[1] == 0.0 and end[3] == 0.0
    zf = end[2] / p.gr - end[0]
    assert abs(p.k * zf) <= F2 and abs(p.k * zf / p.gr) <= F1
    assert r.extra["friction_events"] >= 4  # stick-slip: several stops and releases


# ------------------------------------------------------------------ the closed loop


def test_vanishing_friction_converges_to_the_frictionless_run():
    """1e-9 N m of friction on both shafts: stick-slip events happen, the loop barely moves.

    Run 1's loop turns its 1 N m disturbance into about 0.1 rad of error, so 1e-9 N m
    may move x1 by about 1e-10 rad; the bound 1e-7 rad leaves room for the solver's
    restarts at the events (rtol 1e-8). Measured 9.5e-10 rad.
    """
    over = ["sim.t_final=2", "sim.t_steady=1"]
    r0 = simulate_analytic(assemble(load_scenario(RUN1, over)))
    r1 = simulate_analytic(assemble(load_scenario(RUN1, [*over, "plant.drive_friction=1e-9",
                                                          "plant.load_friction=1e-9"])))
    d = np.max(np.abs(r1.x[:, 0] - r0.x[:, 0]))
    print(f"friction 1e-9 N m: max |dx1| = {d:.3g} rad, events {r1.extra['friction_events']}")
    assert r1.extra["friction_events"] > 0
    assert d <= 1e-7


def test_friction_runs_through_the_pipeline_on_the_analytic_engine():
    sc = load_scenario(RUN1, ["sim.t_final=0.5", "sim.t_steady=0.25", "plant.drive_friction=0.02",
                              "plant.load_friction=0.05"])
    res = pipeline.run(sc)
    assert res.status == "ok" and res.exit_code == 0 and res.record.engine == "analytic"
    assert res.record.extra["friction_events"] > 0


# ------------------------------------------------------------------ parity with MuJoCo's frictionloss
#
# MuJoCo's frictionloss is a soft constraint (impedance 0.9999, time constant 2 h, the
# engine's stiction settings): a stuck shaft creeps and a released one lags by about
# that time constant, so the engines differ by O(h) where a shaft sticks or breaks away.
# The bounds below are the measured differences (docs/engines.md) with a margin of
# about 5 for other machines' rounding and MuJoCo versions.

FRICTION = ["plant.drive_friction=0.02", "plant.load_friction=0.05"]


def _pair(t_final, controller=(), mujoco=()):
    """Run 1 with drive and load friction on both engines (analytic at rtol 1e-11)."""
    over = [f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}", *FRICTION, *controller]
    ra = simulate(assemble(load_scenario(RUN1, [*over, "sim.rtol=1e-11", "sim.atol=1e-13"])))
    rm = simulate(assemble(load_scenario(RUN1, [*over, 'sim.engine="mujoco"', *mujoco])))
    assert not ra.diverged and not rm.diverged and ra.t.size == rm.t.size
    ss = ra.t >= t_final / 2
    rms = [float(np.sqrt(np.mean(r.e[ss] ** 2))) for r in (ra, rm)]
    d = np.abs(ra.x[:, 0] - rm.x[:, 0])
    return ra, abs(rms[1] - rms[0]) / rms[0], float(np.max(d)), float(np.max(d[ss]))


LQR = ['controller={kind="lqr"}']


def test_parity_with_mujoco_frictionloss_lqr_run1():
    """LQR (not stiff: frictionless the engines agree to 2e-14 rad), so the gap is friction's.

    Measured at MuJoCo's default (RK4, h = 2e-5 s): steady rms 2.5e-6 relative,
    max |dx1| 2.0e-7 rad, the drive sticking at every reversal (7 events in 2 s).
    """
    ra, rel, dx1, _ = _pair(2.0, LQR)
    print(f"lqr, run 1 + friction, 2 s: rms rel {rel:.3g}, max |dx1| {dx1:.3g} rad, events "
          f"{ra.extra['friction_events']}")
    assert ra.extra["friction_events"] >= 4
    assert 0.0 < dx1 <= 1e-6 and rel <= 1.5e-5


@pytest.mark.slow
def test_mujoco_frictionloss_converges_to_the_analytic_stick_slip_as_its_time_constant_shrinks():
    """The gap is MuJoCo's constraint time constant 2 h: it shrinks about linearly with h.

    Measured, LQR, 2 s: max |dx1| 2.0e-7, 1.3e-7, 6.3e-8 rad at h = 2e-5, 1e-5, 5e-6 s.
    """
    gaps = [_pair(2.0, LQR, [f"sim.timestep={h}"])[2] for h in (2e-5, 5e-6)]
    print(f"lqr, run 1 + friction: max |dx1| {gaps[0]:.3g} (h = 2e-5), {gaps[1]:.3g} rad (h = 5e-6)")
    assert gaps[1] < 0.6 * gaps[0]


@pytest.mark.slow
def test_parity_with_mujoco_frictionloss_on_paper_run1_20s():
    """SPA, paper run 1 with drive 0.02 and load 0.05 N m friction, 20 s, MuJoCo RK4 at h = 2e-5 s.

    Measured: steady rms 0.04062190 (analytic) against 0.04062210 rad (4.9e-6
    relative); max |dx1| 1.4e-6 rad over the steady half; 3.7e-5 rad over the
    whole run, at t = 1.0 s in the SPA transient, where the frictionless run
    differs by 1.2e-4 rad at this step (RK4 on the stiff loop, not friction).
    """
    ra, rel, dx1, dx1_ss = _pair(20.0)
    print(f"spa, run 1 + friction, 20 s: rms rel {rel:.3g}, max |dx1| {dx1:.3g} rad, steady {dx1_ss:.3g} rad")
    assert ra.extra["friction_events"] >= 10
    assert rel <= 2.5e-5 and dx1_ss <= 7e-6 and dx1 <= 2e-4
