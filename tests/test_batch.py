"""Batched MuJoCo runs on threads (spa_mj.engines.mujoco.batch) and ``sweep --executor threads``.

Each point of a batch is the same computation as the point run alone
(bit-identical t, x, u, z, the stage peak, what ran and MuJoCo's log), for
points with different plants, gains, integrators and modes stepping at once
on two threads; points that cannot share the native hooks (Python callbacks,
analytic) run alone inside the batch; the batch holds MuJoCo's callbacks
against any unrelated run and restores them however it ends. Runs are
0.1-0.2 s of simulated time.
"""

from __future__ import annotations

import dataclasses
import json
import threading
from pathlib import Path

import mujoco
import numpy as np
import pytest

from spa_mj import cli
from spa_mj.run.assemble import assemble
from spa_mj.engines import EngineError, simulate
from spa_mj.engines.mujoco import CallbacksBusyError, installed_hooks, running
from spa_mj.engines.mujoco import simulate as E_simulate
from spa_mj.engines.mujoco.batch import group_key, iter_batch, run_batch
from spa_mj.model.plant import Plant
from spa_mj.scenario import load_scenario

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")


def sc(*overrides, t_final=0.2, engine="mujoco"):
    return load_scenario(RUN1, [f'sim.engine="{engine}"', f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}",
                                *overrides])


#: Different plants, gains, integrators, modes and disturbances; SPA points share one pair of hooks.
POINTS = [
    ("plant.k=9.0", "controller.gamma=20.0"),
    ("plant.k=11.5", "plant.Jl=0.3", "controller.eta=5.0"),
    ("plant.backlash=0.002", 'sim.integrator="RK4"', "controller.gamma=5.0"),
    ("plant.c12=0.08", 'sim.integrator="implicitfast"', "sim.x0=[0.2, 0.0, 0.1, 0.0]"),
    ('controller={kind="pid"}', "plant.drive_friction=0.01", 'disturbance={kind="step", amplitude=0.5, t_start=0.05}'),
    ('controller={kind="lqr"}', 'sim.control_mode="sampled"', "sim.control_period=1e-4"),
]


def _same(a, b):
    for f in ("t", "x", "u", "z"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    assert a.peak_abs_u == b.peak_abs_u and a.diverged == b.diverged and a.reason == b.reason
    assert a.steps == b.steps
    for k in ("callbacks", "callbacks_fallback", "mujoco_log", "mujoco_warnings", "model_xml"):
        assert a.extra.get(k) == b.extra.get(k), k


@pytest.mark.slow  # 8 points run twice (18 s at load 6.5); the fast tier keeps the shorter batch tests below
@pytest.mark.parametrize("driver", ["threads", "batch"])
def test_batched_points_bit_identical_to_runs_alone(driver):
    scs = [sc(*p) for p in POINTS] + [sc('sim.callbacks="python"', "plant.k=10.0"), sc(engine="analytic")]
    alone = [simulate(assemble(s)) for s in scs]
    keys = [group_key(assemble(s)) for s in scs]
    assert keys[0] == keys[1] == keys[2] == keys[3] and len(set(keys[:6])) == 3  # spa, pid + step, lqr sampled
    assert keys[6] is None and keys[7] is None  # run alone within the batch
    batch = run_batch([assemble(s) for s in scs], workers=2, driver=driver)
    for a, b in zip(alone, batch, strict=True):
        _same(a, b)
    assert [r.extra.get("callbacks") for r in batch] == ["native"] * 6 + ["python", None]
    assert not any(np.array_equal(batch[0].x, r.x) for r in batch[1:4])  # the points differ
    assert installed_hooks() == [] and not running()


@pytest.mark.parametrize("driver", ["threads", "batch"])
def test_warnings_routed_to_their_own_point(driver):
    """A point on which MuJoCo warns (|qvel| > 1e10 at the first step) among healthy ones on
    two threads: the warning, its divergence and its log belong to that point alone."""
    good = [assemble(sc(*p, t_final=0.1)) for p in POINTS[:3]]
    bad = assemble(sc("sim.divergence_bound=1e300", t_final=0.1))
    bad = dataclasses.replace(bad, x0=np.array([0.0, 0.0, 0.0, 1e11]))
    alone = simulate(bad)
    assert alone.diverged and "mjWARN_BADQVEL" in alone.reason and "QVEL" in alone.extra["mujoco_log"]
    out = run_batch([good[0], bad, good[1], good[2]], workers=2, driver=driver)
    _same(out[1], alone)
    for r in (out[0], out[2], out[3]):
        assert not r.diverged and r.extra["mujoco_log"] == "" and r.extra["mujoco_warnings"] == {}


def test_a_failing_point_does_not_stop_the_others():
    ok = assemble(sc(t_final=0.05))
    a = assemble(sc("plant.k=10.0", t_final=0.05))
    broken = dataclasses.replace(a, plant=Plant(dataclasses.replace(a.plant.params, Jd=1e-16)))  # MuJoCo refuses it
    seen = {i: (rec, exc) for i, rec, exc in iter_batch([ok, broken, ok], workers=2)}
    assert sorted(seen) == [0, 1, 2]
    assert isinstance(seen[1][1], EngineError) and "mjMINVAL" in str(seen[1][1])
    _same(seen[0][0], seen[2][0])
    with pytest.raises(EngineError, match="mjMINVAL"):
        run_batch([ok, broken], workers=2)
    assert installed_hooks() == [] and not running()


def test_batch_holds_the_callbacks_and_restores_them_when_closed():
    """While a batch is active an unrelated run is refused; closing the batch early stops its
    threads and restores every hook (a foreign one installed before, too)."""
    foreign = lambda m, d: None  # noqa: E731
    mujoco.set_mjcb_control(foreign)
    try:
        gen = iter_batch([assemble(sc(*POINTS[0], t_final=1.0)) for _ in range(4)], workers=2)
        i, rec, exc = next(gen)
        assert exc is None and rec.extra["callbacks"] == "native" and running()
        with pytest.raises(CallbacksBusyError, match="already running"):
            simulate(assemble(sc(t_final=0.01)))
        with pytest.raises(CallbacksBusyError):
            run_batch([assemble(sc(t_final=0.01))], workers=1)
        gen.close()
        assert not running() and mujoco.get_mjcb_control() is foreign
        assert mujoco.get_mjcb_act_dyn() is None and mujoco.get_mjcb_act_bias() is None
        assert not [t for t in threading.enumerate() if t.name.startswith("spa-mj-batch")]
    finally:
        mujoco.set_mjcb_control(None)
    assert installed_hooks() == []


def test_hold_refuses_other_runs_and_nested_installs():
    from spa_mj.engines.mujoco.callbacks import callbacks, hold_callbacks

    with hold_callbacks() as hold:
        with pytest.raises(CallbacksBusyError):
            simulate(assemble(sc(t_final=0.01)))
        with pytest.raises(CallbacksBusyError):
            with hold_callbacks():
                pass
        with callbacks(lambda: (None, {}), hold=hold):
            with pytest.raises(CallbacksBusyError):  # one install at a time under a hold
                with callbacks(lambda: (None, {}), hold=hold):
                    pass
        rec = E_simulate(assemble(sc(t_final=0.01)), hold=hold)  # a run under the batch's hold
        assert rec.extra["callbacks"] == "native" and not rec.diverged
    assert not running()
    with pytest.raises(CallbacksBusyError):  # a hold that has ended
        with callbacks(lambda: (None, {}), hold=hold):
            pass
    assert not running() and installed_hooks() == []


def test_workers_checked():
    with pytest.raises(ValueError, match="workers"):
        run_batch([], workers=0)
    assert run_batch([], workers=2) == []
    with pytest.raises(ValueError, match="driver"):
        run_batch([], workers=2, driver="rollout")


SWEEP = """
base = "{base}"
[set]
"sim.t_final" = 0.1
"sim.t_steady" = 0.05
[grid]
"sim.engine" = ["mujoco", "analytic"]
"plant.k" = [9.0, 11.0]
"controller.gamma" = [10.0, 20.0]
"""


@pytest.mark.slow
def test_sweep_threads_executor_matches_process_executor(tmp_path):
    f = tmp_path / "study.toml"
    f.write_text(SWEEP.format(base=RUN1), encoding="utf-8")
    rows = {}
    for ex in ("threads", "batch", "process"):
        out = tmp_path / ex
        assert cli.main(["sweep", str(f), "--executor", ex, "--workers", "2", "--out", str(out)]) == 0
        rows[ex] = json.loads((out / "summary.json").read_text(encoding="utf-8"))["points"]
    assert len(rows["threads"]) == len(rows["batch"]) == len(rows["process"]) == 8
    for a, c, b in zip(rows["threads"], rows["batch"], rows["process"], strict=True):
        assert a["status"] == c["status"] == b["status"] == "ok"
        same = [{k: v for k, v in r.items() if k != "wall_time_s"} for r in (a, c, b)]
        assert same[0] == same[1] == same[2]
    for r in rows["threads"]:
        doc = json.loads((tmp_path / "threads" / r["folder"] / "metrics.json").read_text(encoding="utf-8"))
        assert doc.get("callbacks") == ("native" if doc["engine"] == "mujoco" else None)


REFINING = """
[set]
"sim.engine" = "mujoco"
"controller.kind" = "ideal"
"disturbance.kind" = "none"
"sim.t_final" = 0.2
"sim.t_steady" = 0.1
[grid]
"controller.eps" = [5e-6, 4e-6, 1e-3]
"""


@pytest.mark.parametrize("ex", ["threads", "batch"])
def test_threads_refine_their_points_in_processes_with_the_same_bits(tmp_path, monkeypatch, ex):
    """The ideal law's loop gain is 1/ε (tests/test_verdicts.py), its sentinel (h/ε)/2.785: quiet (<= 0.37) from
    h = 5e-6 s for ε = 5e-6 s (2 halvings) and from 2.5e-6 s for 4e-6 s (3), at once for 1e-3 s. With two
    workers the two refinements are handed to two processes, one call for both; the rows equal the process
    executor's (all but wall time), and the quiet point is written by the batch itself."""
    from spa_mj.studies import executors

    f = tmp_path / "study.toml"
    f.write_text(REFINING, encoding="utf-8")
    handed = []
    real = executors._processes

    def spy(jobs, workers):
        handed.append((len(jobs), workers))
        yield from real(jobs, workers)

    monkeypatch.setattr(executors, "_processes", spy)
    rows = {}
    for e in (ex, "process"):
        out = tmp_path / e
        assert cli.main(["sweep", str(f), "--executor", e, "--workers", "2", "--out", str(out)]) == 0
        rows[e] = json.loads((out / "summary.json").read_text(encoding="utf-8"))["points"]
    # the threads' two refinements, then the process executor's three points (and no analytic points to hand on)
    assert [h for h in handed if h[0]] == [(2, 2), (3, 2)]
    for a, b in zip(rows[ex], rows["process"], strict=True):
        assert {k: v for k, v in a.items() if k != "wall_time_s"} == {k: v for k, v in b.items() if k != "wall_time_s"}
    steps = {r["controller.eps"]: json.loads((tmp_path / ex / r["folder"] / "metrics.json").read_text())["numerics"]
             for r in rows[ex]}
    assert [steps[e]["refinements"] for e in (5e-6, 4e-6, 1e-3)] == [2, 3, 0]
    assert all(steps[e]["resolved"] for e in steps)


@pytest.mark.slow
def test_points_step_on_mujoco_batch(monkeypatch):
    """The wave's points are stepped by mujoco.batch.Batch on the asked threads: every mj_step
    of every point goes through Batch.step; models of different MjData sizes in one hook group
    (full_rbf with 3 and 5 centres: other userdata and act sizes) step in separate batches."""
    from mujoco.batch import Batch

    calls = []
    step = Batch.step

    def counted(self, ids=None, nstep=1, **kw):
        calls.append((self.nthread, self.nsim, len(ids), nstep))
        return step(self, ids, nstep, **kw)

    monkeypatch.setattr(Batch, "step", counted)
    rbf = [sc('controller={kind="full_rbf"}', f"controller.rbf.centers={c}", t_final=0.05)
           for c in ("[-1.0, 0.0, 1.0]", "[-1.0, -0.5, 0.0, 0.5, 1.0]", "[-1.0, 0.0, 1.0]")]
    scs = [sc(*POINTS[0], t_final=0.05), sc(*POINTS[1], t_final=0.05)] + rbf
    alone = [simulate(assemble(s)) for s in scs]
    calls.clear()
    batch = run_batch([assemble(s) for s in scs], workers=2, driver="batch")
    for a, b in zip(alone, batch, strict=True):
        _same(a, b)
    assert sum(n * nstep for _, _, n, nstep in calls) == sum(r.steps for r in batch)
    assert {nsim for _, nsim, _, _ in calls} == {2, 1}  # the two SPA points; the 5-centre network alone
    assert {nthread for nthread, _, _, _ in calls} == {2, 1}  # a batch of one needs no second thread


def test_a_batch_that_stops_stepping_fails_its_points_cleanly(monkeypatch):
    """Batch.step raising (a MuJoCo failure outside any one simulation) fails every point of the
    wave with one EngineError each; no thread is left waiting and the hooks are restored."""
    from mujoco.batch import Batch

    n = [0]
    step = Batch.step

    def failing(self, ids=None, nstep=1, **kw):
        n[0] += 1
        if n[0] > 3:
            raise RuntimeError("simulated failure")
        return step(self, ids, nstep, **kw)

    monkeypatch.setattr(Batch, "step", failing)
    out = list(iter_batch([assemble(sc(*POINTS[0], t_final=0.05)) for _ in range(3)], workers=2, driver="batch"))
    assert sorted(i for i, _, _ in out) == [0, 1, 2]
    for _, rec, exc in out:
        assert rec is None and isinstance(exc, EngineError) and "simulated failure" in str(exc)
    assert installed_hooks() == [] and not running()
    assert not [t for t in threading.enumerate() if t.name.startswith("spa-mj-batch")]
