"""The MuJoCo engine's native callbacks: the same run as the Python callbacks, faster.

Through :func:`spa_mj.engines.simulate`: every controller x {Euler,
implicitfast, RK4} x {continuous, sampled} over 1 s agrees with the Python
callback path to 1e-12 rad (the kernels are the same floating-point
operations; measured 0 here), including the stage peak |u|, and so does
every kind behind the observer (``controller.estimator = "observer"``); what ran is
recorded (``callbacks``, ``callbacks_fallback``) and reaches metrics.json; a
controller without a kernel, or mjData offsets that do not verify, fall back
to the Python path with the reason; a non-finite compiled evaluation is a
divergence; ``peak_abs_u`` sees run 1's transient spike that the 1 ms grid
misses. The RK4 pairs cost ~5 s each on the Python side: marked slow.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from spa_mj.run.assemble import assemble
from spa_mj.controllers import CONTROLLERS, ControllerConfig
from spa_mj.engines import simulate
from spa_mj.run.metrics import compute_metrics
from spa_mj.run.results import metrics_document, write_results
from spa_mj.scenario import load_scenario
from spa_mj.infra.schema import Real, key, kind_key
from spa_mj.model.surface import ErrorSurface
from tests.test_registry import ToyPD as _RegistryToyPD

#: The paper's run 1, engaged preset (a file of the repository, found from this file).
RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")

KINDS = {
    "spa": 'controller.kind="spa"',
    "full_rbf": 'controller.kind="full_rbf"',
    "ideal": 'controller={kind="ideal", eps=0.1}',
    "lqr": 'controller={kind="lqr"}',
    "pid": 'controller={kind="pid"}',
}


def scenario(*overrides, t_final=1.0, callbacks="native"):
    """Run 1 on MuJoCo at h = 1e-5 s (the step counts below are derived from it)."""
    return load_scenario(RUN1, [f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}", 'sim.engine="mujoco"',
                                "sim.timestep=1e-5", f'sim.callbacks="{callbacks}"', *overrides])


def run(*overrides, **kw):
    return simulate(assemble(scenario(*overrides, **kw)))


# ------------------------------------------------------------ native == python


#: One case in the fast tier (tests/test_native.py checks every kind on shorter runs there).
FAST_1S = ("spa", "Euler", "sampled")


@pytest.mark.parametrize("kind, integrator, mode", [
    pytest.param(k, i, m, marks=() if (k, i, m) == FAST_1S else pytest.mark.slow)
    for k in KINDS for i in ("Euler", "implicitfast", "RK4") for m in ("continuous", "sampled")])
def test_native_matches_python_over_1s(kind, integrator, mode):
    """max |Δx| <= 1e-12 rad over 1 s (sampled: hold period 1e-4 s = 10 steps); the same
    tape of z and u, and the same stage peak |u| (the same evaluations on both paths)."""
    ov = [KINDS[kind], f'sim.integrator="{integrator}"', f'sim.control_mode="{mode}"', "sim.control_period=1e-4"]
    rn = run(*ov, callbacks="native")
    rp = run(*ov, callbacks="python")
    assert rn.extra["callbacks"] == "native" and rp.extra["callbacks"] == "python"
    assert "callbacks_fallback" not in rn.extra and "callbacks_fallback" not in rp.extra
    assert not rn.diverged and not rp.diverged and rn.t.shape == rp.t.shape == (1001,)
    assert np.max(np.abs(rn.x - rn.x[0])) > 1e-3  # the loop moved
    dx = float(np.max(np.abs(rn.x - rp.x)))
    print(f"{kind} {integrator} {mode}: max|dx| native - python = {dx:.3g}, "
          f"peak |u| {rn.peak_abs_u:.6g} / {rp.peak_abs_u:.6g}, wall {rn.wall_time_s:.3f} / {rp.wall_time_s:.3f} s")
    assert dx <= 1e-12
    assert np.max(np.abs(rn.z - rp.z), initial=0.0) <= 1e-12 * max(1.0, float(np.max(np.abs(rp.z), initial=0.0)))
    assert np.max(np.abs(rn.u - rp.u)) <= 1e-12 * max(1.0, float(np.max(np.abs(rp.u))))
    assert rn.peak_abs_u == pytest.approx(rp.peak_abs_u, rel=1e-12)
    assert rn.peak_abs_u >= float(np.max(np.abs(rn.u)))
    assert rn.steps == rp.steps == 100_000


@pytest.mark.parametrize("mode, gain", [("continuous", "lqe"), ("sampled", "place"),
                                        pytest.param("continuous", "place", marks=pytest.mark.slow),
                                        pytest.param("sampled", "lqe", marks=pytest.mark.slow)])
@pytest.mark.parametrize("kind", list(KINDS))
def test_observer_native_matches_python(kind, mode, gain):
    """Every kind behind the observer (Kalman gain or placed poles, continuous or sampled with
    the exact discrete observer), Euler over 0.2 s at h = 1e-5 s: native == python to 1e-12 rad
    (measured 0 here), the same tapes of z = [z_inner, x̂] and u, the same stage peak |u|."""
    ov = [KINDS[kind], "controller.estimator=observer", f"controller.observer_gain={gain}",
          'sim.integrator="Euler"', f'sim.control_mode="{mode}"', "sim.control_period=1e-4"]
    rn = run(*ov, t_final=0.2, callbacks="native")
    rp = run(*ov, t_final=0.2, callbacks="python")
    assert rn.extra["callbacks"] == "native" and "callbacks_fallback" not in rn.extra
    assert rp.extra["callbacks"] == "python"
    assert not rn.diverged and not rp.diverged and rn.t.shape == rp.t.shape == (201,)
    assert rn.z.shape[1] >= 4 and np.max(np.abs(rn.x - rn.x[0])) > 1e-4  # the loop moved
    dx = float(np.max(np.abs(rn.x - rp.x)))
    print(f"observer {gain} {kind} {mode}: max|dx| native - python = {dx:.3g}, "
          f"wall {rn.wall_time_s:.3f} / {rp.wall_time_s:.3f} s")
    assert dx <= 1e-12
    assert np.max(np.abs(rn.z - rp.z)) <= 1e-12 * max(1.0, float(np.max(np.abs(rp.z))))
    assert np.max(np.abs(rn.u - rp.u)) <= 1e-12 * max(1.0, float(np.max(np.abs(rp.u))))
    assert rn.peak_abs_u == pytest.approx(rp.peak_abs_u, rel=1e-12)
    assert rn.steps == rp.steps == 20_000


# ---------------------------------------------------------- what ran, recorded


@pytest.mark.parametrize("estimator", ["state", "observer"])
def test_metrics_json_records_callbacks(tmp_path, estimator):
    for cb in ("native", "python"):
        sc = scenario(f"controller.estimator={estimator}", t_final=0.01, callbacks=cb)
        rec = simulate(assemble(sc))
        folder = tmp_path / cb
        write_results(rec, sc, folder, plots=False)
        doc = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        assert doc["callbacks"] == cb and "callbacks_fallback" not in doc
        assert doc["setup_time_s"] > 0.0 and doc["wall_time_s"] > 0.0 and doc["peak_abs_u"] >= doc["max_abs_u"]


class ToyPD(_RegistryToyPD):
    """The registry test's PD law under a kind of its own: a user's controller with no compiled kernel."""

    name = "toy_pd_native_test"


@dataclass(frozen=True)
class ToyPDConfig(ControllerConfig):
    kind: str = kind_key("toy_pd_native_test", "a PD on e0 (test)")
    kp: float = key(2.0, Real(0.0, 1e3), unit="N m/rad", doc="proportional gain")
    kd: float = key(0.3, Real(0.0, 1e3), unit="N m s/rad", doc="derivative gain")


@pytest.fixture
def toy_controller():
    def factory(sc, reference):
        return ToyPD(ErrorSurface(sc.nominal, sc.controller.c, reference), sc.controller.kp, sc.controller.kd)

    CONTROLLERS.register("toy_pd_native_test", ToyPDConfig, factory)
    try:
        yield 'controller={kind="toy_pd_native_test"}'
    finally:
        CONTROLLERS.unregister("toy_pd_native_test")


def test_fallback_for_a_python_only_controller(toy_controller):
    sc = scenario(toy_controller, t_final=0.05)
    rec = simulate(assemble(sc))
    assert rec.extra["callbacks"] == "python"
    assert "ToyPD" in rec.extra["callbacks_fallback"] and "no native kernel" in rec.extra["callbacks_fallback"]
    doc = metrics_document(rec, sc)
    assert doc["callbacks"] == "python" and doc["callbacks_fallback"] == rec.extra["callbacks_fallback"]
    ref = run(toy_controller, t_final=0.05, callbacks="python")
    assert "callbacks_fallback" not in ref.extra
    assert np.array_equal(rec.x, ref.x) and np.array_equal(rec.u, ref.u)
    assert rec.peak_abs_u == ref.peak_abs_u > 0.0


def test_fallback_when_the_offsets_do_not_verify(monkeypatch):
    """A layout that fails verification: nothing native is installed (no address read), the
    run is the Python one, and the reason is recorded."""
    from spa_mj.native import callbacks as native_callbacks
    from spa_mj.native import memory

    def refuse(m, d):
        raise memory.NativeError("mjData offset check failed: d->qpos read at byte 0 is 0x0 (test)")

    monkeypatch.setattr(native_callbacks.M, "offsets", refuse)
    rec = run(t_final=0.02)
    assert rec.extra["callbacks"] == "python" and "offset check failed" in rec.extra["callbacks_fallback"]
    ref = run(t_final=0.02, callbacks="python")
    assert np.array_equal(rec.x, ref.x) and np.array_equal(rec.z, ref.z)


def test_instrumented_controller_runs_on_python():
    """A controller whose evaluate is replaced on the object is not its class's arithmetic."""
    a = assemble(scenario(t_final=0.01))
    calls = []
    evaluate = a.controller.evaluate
    a.controller.evaluate = lambda t, x, z: (calls.append(t), evaluate(t, x, z))[1]
    rec = simulate(a)
    assert rec.extra["callbacks"] == "python" and "replaced" in rec.extra["callbacks_fallback"]
    assert len(calls) >= rec.steps


def test_nonfinite_compiled_evaluation_is_a_divergence(monkeypatch):
    """PID with a zero filter constant in the compiled block: z' = (e0 - ζ)/0 is inf at the
    first stage. A compiled callback cannot raise; the count it keeps ends the run as a
    floating-point failure at that stage time, with the tape before it."""
    from spa_mj.native import callbacks as native_callbacks
    from spa_mj.native import layout

    pack = native_callbacks.pack

    def zero_tau(controller, disturbance):
        p = pack(controller, disturbance)
        p[int(p[layout.H_CTRL]) + 5] = 0.0  # the PID block's entry 5 is tau_d
        return p

    monkeypatch.setattr(native_callbacks, "pack", zero_tau)
    rec = run(KINDS["pid"], t_final=0.05)
    assert rec.extra["callbacks"] == "native"
    assert rec.diverged and rec.diverged_at == 0.0 and "floating-point failure" in rec.reason
    assert "non-finite u or z'" in rec.reason
    assert rec.t.size <= 1 and np.all(np.isfinite(rec.x))


# --------------------------------------------------------------- peak |u|


@pytest.mark.parametrize("integrator", ["Euler", "RK4"])
def test_peak_abs_u_sees_the_transient_spike(integrator):
    """Run 1 (engaged preset, d = sin t), first second: the SPA torque's transient spike
    (~325 N m on a fine analytic grid, tens of µs wide) falls between the 1 ms grid
    points; the grid's max |u| stays below 10 N m (measured: Euler 6.79, RK4 1.86),
    the stage peak above 100 N m (measured: Euler 311, RK4 292)."""
    sc = scenario(f'sim.integrator="{integrator}"')
    rec = simulate(assemble(sc))
    grid_max = compute_metrics(rec, sc.sim.t_steady)["max_abs_u"]
    print(f"run 1, 1 s, {integrator}: peak_abs_u = {rec.peak_abs_u:.4g} N m, max_abs_u (1 ms grid) = {grid_max:.4g} N m")
    assert not rec.diverged and rec.extra["callbacks"] == "native"
    assert rec.peak_abs_u > 100.0 and grid_max < 10.0


def test_setup_and_loop_times_are_disjoint():
    """``setup_time_s`` (numba import and JIT the first time, model build and compile) and
    ``wall_time_s`` (the stepping loop) are separate intervals of the call."""
    a = assemble(scenario(t_final=0.01))
    t0 = time.perf_counter()
    rec = simulate(a)
    total = time.perf_counter() - t0
    assert rec.steps == 1000 and rec.setup_time_s > 0.0 and rec.wall_time_s > 0.0
    assert rec.setup_time_s + rec.wall_time_s <= total
