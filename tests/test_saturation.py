"""The motor's torque limit (``plant.torque_limit``) on both engines and both callback paths.

Physics checked: MuJoCo applies at most the limit whatever the callback
commands (the actuator force read back from ``mjData``); the analytic and the
MuJoCo engine agree on saturated runs within the bound they keep unsaturated
(RK4 at h = 1e-5 s: 1e-5 rad on the load angle, tests/test_mujoco_engine.py);
the limit changes the trajectory (the clip acts); native and Python callbacks
stay bit-identical with the limit; the metrics are what their definitions say,
recomputed here from the tape.
"""

from __future__ import annotations

import dataclasses
import math
import types
from pathlib import Path

import mujoco
import numpy as np
import pytest

from spa_mj.run.assemble import assemble
from spa_mj.engines import analytic as A
from spa_mj.engines import simulate
from spa_mj.engines.mujoco import compile_model
from spa_mj.engines.mujoco import simulate as mj_simulate
from spa_mj.run.metrics import compute_metrics
from spa_mj.model.plant import Plant
from spa_mj.scenario import ScenarioError, load_scenario

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")

KINDS = {"spa": 'controller.kind="spa"', "lqr": 'controller={kind="lqr"}', "pid": 'controller={kind="pid"}'}


def scenario(kind="spa", limit=0.0, *more, t_final=1.0):
    return load_scenario(RUN1, [KINDS[kind], f"plant.torque_limit={limit}", f"sim.t_final={t_final}",
                                f"sim.t_steady={t_final / 2}", *more])


def on_mujoco(sc, integrator="RK4", h=1e-5, **sim):
    return sc.replace(sim=dataclasses.replace(sc.sim, engine="mujoco", integrator=integrator, timestep=h, **sim))


# ----------------------------------------------------------------- the model


def test_saturate_is_a_clip_that_keeps_nan():
    p = Plant(torque_limit=2.0)
    assert [p.saturate(u) for u in (-5.0, -2.0, 0.3, 2.0, 7.0)] == [-2.0, -2.0, 0.3, 2.0, 2.0]
    assert math.isnan(p.saturate(math.nan))
    assert Plant().saturate(1e9) == 1e9 and not Plant().has_torque_limit


def test_mujoco_applies_at_most_the_limit():
    """A bias callback commanding 100 N m: MuJoCo's actuator force is the limit, and the drive
    accelerates at limit / Jd; without a limit the model has no force range (the XML is unchanged)."""
    sim = types.SimpleNamespace(timestep=1e-5, integrator="Euler")
    m = compile_model(Plant(torque_limit=2.0), sim, 0)
    assert bool(m.actuator_forcelimited[0]) and list(m.actuator_forcerange[0]) == [-2.0, 2.0]
    assert not compile_model(Plant(), sim, 0).actuator_forcelimited[0]
    d = mujoco.MjData(m)
    motor = m.actuator("motor").id
    previous = mujoco.get_mjcb_act_bias()
    try:
        mujoco.set_mjcb_act_bias(lambda m_, d_, i: 100.0 if i == motor else 0.0)
        mujoco.mj_forward(m, d)
    finally:
        mujoco.set_mjcb_act_bias(previous)
    assert d.actuator_force[motor] == 2.0
    jd = m.joint("drive").dofadr[0]
    assert d.qacc[jd] == pytest.approx(2.0 / Plant().params.Jd, rel=1e-12)


def test_torque_limit_key_is_validated():
    with pytest.raises(ScenarioError, match="plant.torque_limit must be >= 0"):
        load_scenario(None, ["plant.torque_limit=-1"])
    with pytest.raises(ScenarioError, match="plant.torque_limit must be a number"):
        load_scenario(None, ['plant.torque_limit="big"'])


# ------------------------------------------------------------ engine parity


@pytest.mark.parametrize("kind, limit", [pytest.param("spa", 5.0, marks=pytest.mark.slow), ("lqr", 2.0)])
def test_engines_agree_saturated_as_unsaturated(kind, limit):
    """1 s of run 1: the saturated runs agree within the RK4 parity bound (1e-5 rad on x1), the
    motor is at its limit for part of the run, and the limit changes the trajectory by far more
    than the engines differ."""
    sat = scenario(kind, limit)
    ra = A.simulate(assemble(sat))
    rm = mj_simulate(assemble(on_mujoco(sat)))
    free = A.simulate(assemble(scenario(kind, 0.0)))
    assert not (ra.diverged or rm.diverged)
    err = float(np.max(np.abs(rm.x[:, 0] - ra.x[:, 0])))
    effect = float(np.max(np.abs(free.x[:, 0] - ra.x[:, 0])))
    assert err < 1e-5
    assert effect > 100 * err
    for r in (ra, rm):
        assert np.max(np.abs(r.u)) <= limit  # the applied torque
        assert np.max(np.abs(r.u_cmd)) > limit  # the controller asked for more
        assert np.array_equal(r.u, np.clip(r.u_cmd, -limit, limit))
        assert r.peak_abs_u == limit and r.peak_abs_u_cmd > limit


def test_unlimited_record_has_applied_equal_commanded():
    r = A.simulate(assemble(scenario("lqr", 0.0, t_final=0.2)))
    assert np.array_equal(r.u, r.u_cmd) and r.torque_limit == 0.0 and r.peak_abs_u == r.peak_abs_u_cmd
    assert compute_metrics(r, 0.1)["saturated_fraction"] == 0.0


# ------------------------------------------------------- native == python


@pytest.mark.parametrize("mode", ["continuous", "sampled"])
def test_native_and_python_callbacks_bit_identical_with_the_limit(mode):
    sc = on_mujoco(scenario("spa", 5.0, t_final=0.3), "Euler", 1e-5, control_mode=mode, control_period=1e-4)
    rn = simulate(assemble(sc))
    rp = simulate(assemble(sc.replace(sim=dataclasses.replace(sc.sim, callbacks="python"))))
    assert rn.extra["callbacks"] == "native" and rp.extra["callbacks"] == "python"
    assert np.array_equal(rn.x, rp.x) and np.array_equal(rn.z, rp.z) and np.array_equal(rn.u_cmd, rp.u_cmd)
    assert rn.peak_abs_u_cmd == rp.peak_abs_u_cmd > 5.0 and rn.peak_abs_u == 5.0


# ----------------------------------------------------------------- metrics


def test_saturation_metrics_from_their_definitions():
    sc = scenario("lqr", 2.0)
    r = A.simulate(assemble(sc))
    m = compute_metrics(r, sc.sim.t_steady)
    at_limit = np.abs(r.u_cmd) >= 2.0
    assert 0.0 < m["saturated_fraction"] < 1.0
    assert m["saturated_fraction"] == np.count_nonzero(at_limit) / r.t.size
    assert m["max_abs_u"] == float(np.max(np.abs(r.u))) <= 2.0
    assert m["max_abs_u_cmd"] == float(np.max(np.abs(r.u_cmd))) > 2.0
    dt = np.diff(r.t)
    assert m["control_energy"] == pytest.approx(float(np.sum(0.5 * (r.u[1:] ** 2 + r.u[:-1] ** 2) * dt)), rel=1e-12)


def test_results_folder_keeps_applied_and_commanded(tmp_path):
    from spa_mj.run.results import write_results

    sc = on_mujoco(scenario("lqr", 2.0, "sensor.encoder_counts=1024", t_final=0.2), "Euler", 1e-5)
    r = simulate(assemble(sc))
    doc = write_results(r, sc, tmp_path, plots=True)
    with np.load(tmp_path / "trajectory.npz") as z:
        assert np.array_equal(z["u"], r.u) and np.array_equal(z["u_cmd"], r.u_cmd)
        assert np.array_equal(z["x_measured"], r.x_measured) and not np.array_equal(z["x_measured"], z["x"])
    assert doc["torque_limit"] == 2.0 and doc["max_abs_u"] <= 2.0 < doc["max_abs_u_cmd"]
    assert doc["peak_abs_u"] == 2.0 and doc["peak_abs_u_cmd"] >= doc["max_abs_u_cmd"]
    assert (tmp_path / "control.png").stat().st_size > 0
