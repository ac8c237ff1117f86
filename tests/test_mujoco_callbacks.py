"""The MuJoCo engine's callback machinery: process-global hooks, the warning log, the callback set.

MuJoCo's callbacks and its warning handler are global to the process: a run
owns all of them and restores them on every exit; nothing lands in the
current directory; the callback set that computes the torque is pluggable.
Runs here are 0.01-0.05 s of simulated time.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from spa_mj.run.assemble import assemble
from spa_mj.engines import mujoco as E
from spa_mj.engines.mujoco.callbacks import HOOKS, installed_hooks
from spa_mj.engines.mujoco.pycallbacks import PythonCallbacks
from spa_mj.scenario import load_scenario

#: The paper's run 1 (a file of the repository, found from this file, not from the cwd).
RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")


def sc_of(*overrides, t_final=None):
    """Run 1 under Euler at h = 1e-5 s, the former MuJoCo default (the step counts below are derived from it)."""
    ov = ["sim.integrator=Euler", "sim.timestep=1e-5", *overrides]
    if t_final is not None:
        ov += [f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}"]
    return load_scenario(RUN1, ov)


# ----------------------------------------------------------- callback hygiene


class Boom(Exception):
    pass


def _hooks():
    return tuple(getattr(mujoco, f"get_mjcb_{n}")() for n in HOOKS)


def _short():
    return sc_of(t_final=0.05)


@pytest.mark.slow
def test_exception_in_callback_restores_and_next_run_equals_fresh_process(tmp_path):
    sentinel = lambda m, d: None  # noqa: E731  a previous (foreign) control callback
    mujoco.set_mjcb_control(sentinel)
    try:
        before = _hooks()
        a = assemble(_short())
        evaluate = a.controller.evaluate
        calls = {"n": 0}

        def bad(t, x, z):
            calls["n"] += 1
            if calls["n"] == 777:
                raise Boom("inside the callback")
            return evaluate(t, x, z)

        a.controller.evaluate = bad
        with pytest.raises(Boom):
            E.simulate(a)
        assert _hooks() == before and not E.running()
        with pytest.raises(KeyboardInterrupt):
            a2 = assemble(_short())
            a2.controller.evaluate = lambda t, x, z: (_ for _ in ()).throw(KeyboardInterrupt())
            E.simulate(a2)
        assert _hooks() == before and not E.running()
    finally:
        mujoco.set_mjcb_control(None)
    r = E.simulate(assemble(_short()))
    code = (
        "import json, sys, numpy as np\n"
        "from spa_mj.engines import mujoco as E\n"
        "from spa_mj.run.assemble import assemble\n"
        "from spa_mj.scenario import load_scenario\n"
        f"sc = load_scenario({RUN1!r}, ['sim.integrator=Euler', 'sim.timestep=1e-5', "
        "'sim.t_final=0.05', 'sim.t_steady=0.025'])\n"
        "r = E.simulate(assemble(sc))\n"
        f"np.savez({str(tmp_path / 'fresh.npz')!r}, x=r.x, z=r.z, u=r.u)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=str(tmp_path))
    f = np.load(tmp_path / "fresh.npz")
    assert np.array_equal(f["x"], r.x) and np.array_equal(f["z"], r.z) and np.array_equal(f["u"], r.u)


def test_reentrant_run_refused():
    a = assemble(_short())
    evaluate = a.controller.evaluate
    caught = []

    def nested(t, x, z):
        if not caught:
            try:
                E.simulate(assemble(_short()))
            except E.CallbacksBusyError as exc:
                caught.append(exc)
        return evaluate(t, x, z)

    a.controller.evaluate = nested
    r = E.simulate(a)
    assert not r.diverged
    assert caught and isinstance(caught[0], RuntimeError) and "already running" in str(caught[0])
    assert not E.running()


def test_hooks_are_every_hook_the_bindings_expose():
    exposed = {n[len("set_mjcb_"):] for n in dir(mujoco) if n.startswith("set_mjcb_")}
    assert set(HOOKS) == exposed and len(HOOKS) == len(exposed)
    assert {"control", "passive", "act_dyn", "act_gain", "act_bias", "sensor", "time", "contactfilter"} <= set(HOOKS)
    assert installed_hooks() == []


def test_foreign_hooks_are_silent_during_a_run_and_restored_after():
    """A foreign mjcb_time, sensor and contactfilter (and control, passive) installed before a
    run: none fires during it, all are back after it."""
    fired = {}

    def note(name, ret=None):
        def hook(*args):
            fired[name] = fired.get(name, 0) + 1
            return ret
        return hook

    foreign = {"time": note("time", 0.0), "sensor": note("sensor"), "contactfilter": note("contactfilter", 0),
               "control": note("control"), "passive": note("passive")}
    # control experiment: on the bare model the foreign time hook does fire at every step
    plant, sim = assemble(_short()).plant, load_scenario(None, []).sim
    m = E.compile_model(plant, sim)
    d = mujoco.MjData(m)
    mujoco.set_mjcb_time(foreign["time"])
    try:
        mujoco.mj_step(m, d, nstep=10)
    finally:
        mujoco.set_mjcb_time(None)
    assert fired.pop("time") >= 10
    for name, fn in foreign.items():
        getattr(mujoco, f"set_mjcb_{name}")(fn)
    try:
        assert sorted(installed_hooks()) == sorted(foreign)
        r = E.simulate(assemble(_short()))
        assert not r.diverged and r.steps == 5000
        assert fired == {}  # none fired during the run
        for name in HOOKS:
            assert getattr(mujoco, f"get_mjcb_{name}")() is foreign.get(name), name
    finally:
        for name in foreign:
            getattr(mujoco, f"set_mjcb_{name}")(None)
    assert installed_hooks() == []


def _bad_velocity_assembly():
    """A drive speed of 1e11 rad/s: MuJoCo warns (|qvel| > 1e10) on the first step;
    the divergence bound is set above it so that only MuJoCo's check fires."""
    a = assemble(_short())
    sim = dataclasses.replace(a.sim, engine="mujoco", divergence_bound=1e300)
    return dataclasses.replace(a, sim=sim, x0=np.array([0.0, 0.0, 0.0, 1e11]))


def test_mujoco_log_goes_into_the_record_not_the_cwd(tmp_path, monkeypatch):
    # control experiment: MuJoCo's default handler writes MUJOCO_LOG.TXT into the cwd
    control = tmp_path / "control"
    control.mkdir()
    monkeypatch.chdir(control)
    m = mujoco.MjModel.from_xml_string(E.model_text())
    d = mujoco.MjData(m)
    d.qvel[0] = 1e11
    mujoco.mj_step(m, d)
    assert (control / "MUJOCO_LOG.TXT").is_file()

    run = tmp_path / "run"
    run.mkdir()
    monkeypatch.chdir(run)
    before = (mujoco.get_mju_user_warning(), mujoco.MjLogConfig.get().logto_file)
    r = E.simulate(_bad_velocity_assembly())
    assert r.diverged and "MuJoCo warning" in r.reason and "mjWARN_BADQVEL" in r.reason
    assert r.diverged_at == r.t[-1] + 1e-3 and r.t.size == 1  # found at the first grid point after t = 0
    assert "QVEL" in r.extra["mujoco_log"] and r.extra["mujoco_log"].startswith("WARNING: ")
    assert os.listdir(run) == []  # nothing written into the cwd
    assert (mujoco.get_mju_user_warning(), mujoco.MjLogConfig.get().logto_file) == before


def test_captured_log_outside_a_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string(E.model_text())
    d = mujoco.MjData(m)
    d.qvel[0] = math.inf
    with E.captured_log() as log:
        mujoco.mj_step(m, d)
    assert log and "QVEL" in log[0]  # (and QACC after it)
    assert list(tmp_path.iterdir()) == [] and mujoco.get_mju_user_warning() is None


# ------------------------------------------------------- the torque MuJoCo applied


class _ForceSpy(PythonCallbacks):
    """The Python callback set plus a control hook that reads MuJoCo's ``actuator_force``.

    Under Euler a step has one stage; the control callback of step k+1 runs
    before that step's actuation, so ``d.actuator_force`` still holds the motor
    force MuJoCo applied during step k (computed at t_k).
    """

    def __init__(self, m, d, assembly, sampled):
        super().__init__(m, d, assembly, sampled)
        self.h = float(m.opt.timestep)
        self.applied = {}  # step index k -> motor force applied over [t_k, t_k + h), N m
        self.prev = None

    def spy(self, m, d):
        if self.prev is not None:
            self.applied[self.prev] = float(d.actuator_force[self.motor])
        self.prev = int(round(d.time / self.h))

    def hooks(self):
        return {**super().hooks(), "control": self.spy}


def test_record_contract_and_model_xml():
    sc = _short()
    a = assemble(sc.replace(sim=dataclasses.replace(sc.sim, engine="mujoco")))
    spies = []

    def factory(m, d, assembly, sampled):
        spies.append(_ForceSpy(m, d, assembly, sampled))
        return spies[-1]

    r = E.simulate(a, callback_set=factory)
    assert r.engine == "mujoco" and r.steps == 5000 and not r.diverged
    assert r.extra["mujoco_warnings"] == {} and r.extra["mujoco_log"] == ""
    m = mujoco.MjModel.from_xml_string(r.extra["model_xml"])
    assert m.body("drive").inertia[2] == sc.plant.Jd and m.tendon_stiffness[0] == sc.plant.k
    assert m.opt.timestep == 1e-5 and m.na == 1
    # the tape's torque is the force MuJoCo's actuator applied at each grid time
    applied = spies[0].applied
    steps = np.rint(r.t[:-1] / 1e-5).astype(int)  # the last grid time has no step after it
    force = np.array([applied[k] for k in steps])
    assert np.max(np.abs(r.u)) > 1e-3  # a torque that is not trivially zero
    np.testing.assert_array_equal(force, r.u[:-1])


def test_callback_set_is_pluggable_with_a_spec_step():
    """A callback-set factory may edit the MjSpec before compiling (what a native set needs
    for its parameters in userdata); the set it builds then drives the run."""
    seen = {}

    class Factory:
        def prepare_spec(self, spec, assembly, sampled):
            spec.nuserdata = 7

        def __call__(self, m, d, assembly, sampled):
            seen["nuserdata"] = int(m.nuserdata)
            return PythonCallbacks(m, d, assembly, sampled)

    a = assemble(sc_of(t_final=0.01))
    a = dataclasses.replace(a, sim=dataclasses.replace(a.sim, engine="mujoco"))
    r = E.simulate(a, callback_set=Factory())
    assert seen == {"nuserdata": 7} and 'nuserdata="7"' in r.extra["model_xml"]
    np.testing.assert_array_equal(r.x, E.simulate(a).x)
