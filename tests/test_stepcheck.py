"""The step check (sim.step_check): a rerun at a refined step tells a converged run from one that is not.

The MuJoCo cases are SPA under the engaged preset with the Euler integrator:
measured on 2 s runs, its steady rms error is 0.0777 rad at h = 1e-5 s and at
5e-6 s (0.08 % apart, and 0.14 % from the analytic engine's 0.0777 rad),
but 0.49 rad at h = 5e-5 s and 0.098 rad at 2.5e-5 s: the s-dynamics pole near
-f4 K (docs/equations.md §9) puts h = 5e-5 s close to Euler's stability limit.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.run.pipeline import validate
from spa_mj.run import stepcheck
from spa_mj.run.assemble import assemble
from spa_mj.engines import simulate, unsupported
from spa_mj.run.metrics import compute_metrics
from spa_mj.scenario import ScenarioError

from .conftest import scenario

RUN1 = ("controller.rbf.input_scale=auto", "sim.t_final=2", "sim.t_steady=1")
EULER = (*RUN1, "sim.engine=mujoco", "sim.integrator=Euler")


def _check(*overrides):
    a = assemble(scenario(*overrides, "sim.step_check=true"))
    record, extra = stepcheck.run(a)
    return a, record, extra["step_check"]


@pytest.mark.slow
def test_converged_analytic_run():
    """Run 1 at rtol 1e-8 against rtol 1e-10: the steady metrics agree to far below 1 %
    (the refined run changes them by the order of the tolerances)."""
    a, record, doc = _check(*RUN1)
    assert doc["converged"] is True and "reason" not in doc
    assert set(doc["rel_change"]) == {"rms_error_ss", "max_error_ss", "final_adaptive"}
    assert all(0 <= v < 1e-6 for v in doc["rel_change"].values()), doc["rel_change"]
    assert doc["refined"] == {"rtol": {"from": 1e-8, "to": 1e-10}, "atol": {"from": 1e-10, "to": 1e-12}}
    assert doc["refined_wall_time_s"] > 0
    # the record returned is the run as asked, not the refined one
    plain = simulate(dataclasses.replace(a, sim=dataclasses.replace(a.sim, step_check=False)))
    np.testing.assert_array_equal(record.x, plain.x)


@pytest.mark.slow
def test_no_step_check_runs_once_and_adds_nothing():
    a = assemble(scenario(*RUN1))
    record, extra = stepcheck.run(a)
    assert extra == {}
    np.testing.assert_array_equal(record.x, simulate(a).x)


def test_rel_change_is_the_relative_change_of_the_metrics():
    """``rel_change`` recomputed from the two runs' own metrics."""
    a, record, doc = _check(*EULER, "sim.timestep=5e-5")
    fine = simulate(dataclasses.replace(a, sim=dataclasses.replace(a.sim, timestep=2.5e-5)))
    m0, m1 = compute_metrics(record, 1.0), compute_metrics(fine, 1.0)
    for name in ("rms_error_ss", "max_error_ss", "final_adaptive"):
        want = abs(m0[name] - m1[name]) / max(abs(m0[name]), abs(m1[name]))
        assert doc["rel_change"][name] == pytest.approx(want, rel=1e-12)


def test_unconverged_mujoco_run_is_flagged():
    """Euler at h = 5e-5 s: the check says not converged, and the analytic engine agrees
    that the answer is wrong (independently of the check)."""
    _, record, doc = _check(*EULER, "sim.timestep=5e-5")
    assert not record.diverged
    assert doc["converged"] is False
    assert doc["refined"] == {"timestep": {"from": 5e-5, "to": 2.5e-5}}
    assert doc["rel_change"]["rms_error_ss"] > 0.1
    assert "rms_error_ss" in doc["reason"]
    analytic = compute_metrics(simulate(assemble(scenario(*RUN1))), 1.0)["rms_error_ss"]
    mujoco = compute_metrics(record, 1.0)["rms_error_ss"]
    assert abs(mujoco - analytic) / analytic > 0.1


@pytest.mark.slow
def test_converged_mujoco_run_passes():
    """Euler at h = 1e-5 s (about 2 s of stepping with native callbacks)."""
    _, _, doc = _check(*EULER, "sim.timestep=1e-5")
    assert doc["converged"] is True, doc
    assert doc["rel_change"]["rms_error_ss"] < 0.01


def test_diverged_run_is_not_converged_with_the_reason():
    """Positive feedback diverges at every step size: both runs' divergence is named."""
    _, record, doc = _check("controller.kind=pid", "controller.kp=-50", "controller.kd=0", "controller.ki=0",
                            "sim.divergence_bound=100", "disturbance.kind=none", "sim.t_final=5",
                            "sim.t_steady=1")
    assert record.diverged
    assert doc["converged"] is False
    assert "the run diverged at t =" in doc["reason"] and "the refined run diverged at t =" in doc["reason"]
    assert doc["rel_change"] == {"rms_error_ss": None, "max_error_ss": None}


def test_refine_halves_the_step_and_divides_the_tolerances():
    sc = scenario("sim.engine=mujoco", "sim.control_mode=sampled", "sim.timestep=2e-5", "sim.control_period=2e-4")
    fine, what = stepcheck.refine(sc.sim)
    assert fine.timestep == 1e-5 and what == {"timestep": {"from": 2e-5, "to": 1e-5}}
    assert unsupported(sc.plant.model, fine) is None  # still divides record_dt, t_final and control_period
    fine, what = stepcheck.refine(scenario("sim.rtol=1e-13", "sim.atol=1e-9").sim)
    assert fine.rtol == stepcheck.RTOL_FLOOR and what["rtol_clamped"] is True
    assert fine.atol == pytest.approx(1e-11, rel=1e-15)


def test_a_refined_run_beyond_the_step_limit_is_refused_before_anything_runs(tmp_path, capsys):
    """1.5e9 MuJoCo steps are allowed; their 3e9 at h/2 are not: exit 2, one line, nothing written."""
    args = ["--set", "sim.engine=mujoco", "--set", "sim.timestep=1e-5", "--set", "sim.t_final=15000",
            "--set", "sim.record_dt=0.01", "--set", "sim.t_steady=1"]
    sc = scenario(*(a for a in args if a != "--set"))
    assert unsupported(sc.plant.model, sc.sim) is None
    out = tmp_path / "r"
    rc = cli.main(["simulate", *args, "--set", "sim.step_check=true", "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "sim.step_check" in err[0] and "MuJoCo steps" in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []
    with pytest.raises(ScenarioError, match="sim.step_check"):  # the run pipeline's gate, before any run
        validate(sc.replace(sim=dataclasses.replace(sc.sim, step_check=True)))


def _cli(tmp_path, capsys, *overrides):
    out = tmp_path / "r"
    argv = ["simulate", "--out", str(out), "--no-plots"]
    for o in overrides:
        argv += ["--set", o]
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.err.strip().splitlines(), json.loads((out / "metrics.json").read_text(encoding="utf-8"))


def test_cli_warns_in_one_line_and_writes_step_check(tmp_path, capsys):
    """Not converged: one warning line on stderr, exit status 0 (the run succeeded)."""
    rc, err, doc = _cli(tmp_path, capsys, *EULER, "sim.timestep=5e-5", "sim.step_check=true")
    assert rc == 0
    assert len(err) == 1 and err[0].startswith("spa-mj: warning: step check not converged at timestep / 2")
    sc = doc["step_check"]
    assert set(sc) == {"rel_change", "converged", "refined", "refined_wall_time_s", "reason"}
    assert sc["converged"] is False and sc["rel_change"]["rms_error_ss"] > 0.1


@pytest.mark.slow
def test_cli_is_quiet_when_converged_and_without_the_check(tmp_path, capsys):
    import math
    import time

    t0 = time.perf_counter()
    rc, err, doc = _cli(tmp_path, capsys, *RUN1, "sim.step_check=true")
    elapsed = time.perf_counter() - t0
    assert rc == 0 and err == []
    assert doc["step_check"]["converged"] is True
    assert set(doc["step_check"]["rel_change"]) == {"rms_error_ss", "max_error_ss", "final_adaptive"}
    assert doc["peak_abs_u"] > 100 > 10 > doc["max_abs_u"]  # run 1's spike, hidden by the grid
    # the setup, the run's loop and the refined run's loop are disjoint parts of the command:
    # each finite and >= 0, together within its time (no ratio of timings, which load can flip)
    times = (doc["setup_time_s"], doc["wall_time_s"], doc["step_check"]["refined_wall_time_s"])
    assert all(math.isfinite(v) and v >= 0.0 for v in times) and doc["wall_time_s"] > 0.0
    assert sum(times) <= elapsed
    rc, err, doc = _cli(tmp_path, capsys, *RUN1)
    assert rc == 0 and err == [] and "step_check" not in doc


def test_warning_line():
    assert stepcheck.warning_line({}) is None
    assert stepcheck.warning_line({"step_check": {"converged": True}}) is None
    line = stepcheck.warning_line({"step_check": {"converged": False, "reason": "changed by x 5%",
                                                  "refined": {"rtol": {}, "atol": {}}}})
    assert line == "warning: step check not converged at rtol / 100 and atol / 100: changed by x 5%"
