"""``spa-mj bench``: performance ratios measured side by side in one run.

The machines are shared and noisy, so every number is reported as a ratio to
a reference measured in the same process moments apart, each the best of
``repeat`` timings (the minimum is the least noisy estimate of the cost).

1. Controller evaluation ``(u, z') = evaluate(t, x, z)``, per kind, against SPA:
   the paper's claim is that one adaptive parameter shortens the computation.
2. Analytic engine: wall time of the same closed loop, full-weight network
   against SPA.
3. MuJoCo engine: cost per ``mj_step`` with the controller in the actuator
   callbacks against a bare ``mj_step`` of the same model (Euler and RK4).
"""

from __future__ import annotations

import time

import numpy as np

from .assemble import assemble
from .controllers import CONTROLLERS, NetworkConfig
from .scenario import load_scenario

__all__ = ["bench_controllers", "bench_analytic", "bench_mujoco", "main"]


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_controllers(n: int = 20000, repeat: int = 5) -> dict[str, float]:
    """µs per ``evaluate`` call for each controller kind (engaged preset)."""
    rng = np.random.default_rng(0)
    xs = rng.normal(size=(64, 4)) * [0.5, 1, 2, 4]
    out = {}
    for kind in CONTROLLERS.kinds():
        net = issubclass(CONTROLLERS.get(kind).config, NetworkConfig)
        ctrl = assemble(load_scenario(None, [f"controller.kind={kind}"] + ["controller.rbf.input_scale=auto"] * net)).controller
        z = ctrl.initial_state() + 0.1

        def loop():
            for i in range(n):
                ctrl.evaluate(1e-3 * i, xs[i & 63], z)

        out[kind] = _best(loop, repeat) / n * 1e6
    return out


def bench_analytic(t_final: float = 5.0, repeat: int = 3) -> dict[str, float]:
    """Wall seconds of the analytic engine, SPA and full_rbf, engaged preset."""
    from .engines.analytic import simulate

    out = {}
    for kind in ("spa", "full_rbf"):
        sc = load_scenario(None, [f"controller.kind={kind}", "controller.rbf.input_scale=auto",
                                  f"sim.t_final={t_final}", f"sim.t_steady={t_final / 2}"])
        out[kind] = _best(lambda: simulate(assemble(sc)), repeat)
    return out


def bench_mujoco(t_final: float = 0.1, repeat: int = 3) -> dict[str, float]:
    """µs per ``mj_step``: bare model, and SPA in the callbacks, under Euler and RK4."""
    import mujoco

    from .engines import mujoco as mj

    out = {}
    for integ in ("Euler", "RK4"):
        sc = load_scenario(None, ["controller.rbf.input_scale=auto", "sim.engine=mujoco",
                                  f"sim.integrator={integ}", f"sim.t_final={t_final}", "sim.t_steady=0"])
        a = assemble(sc)
        m = mj.compile_model(a.plant, a.sim)
        d = mujoco.MjData(m)
        nstep = int(round(t_final / m.opt.timestep))
        out[f"bare_{integ}"] = _best(lambda: mujoco.mj_step(m, d, nstep), repeat) / nstep * 1e6
        times = []
        for _ in range(repeat):
            rec = mj.simulate(assemble(sc))
            times.append(rec.wall_time_s / rec.steps)
        out[f"spa_{integ}"] = min(times) * 1e6
    return out


def main(quick: bool = False) -> int:
    """Print the three tables of ratios."""
    scale = 0.25 if quick else 1.0
    c = bench_controllers(n=int(20000 * scale))
    print("controller evaluate(t, x, z)         µs/call   ratio to spa")
    for k, v in c.items():
        print(f"  {k:10s}                         {v:8.2f}   {v / c['spa']:8.2f}")
    a = bench_analytic(t_final=5.0 * scale)
    print(f"analytic engine, {5.0 * scale:g} s run            wall s    ratio to spa")
    for k, v in a.items():
        print(f"  {k:10s}                         {v:8.3f}   {v / a['spa']:8.2f}")
    m = bench_mujoco(t_final=0.1 * scale)
    print("mujoco engine, per mj_step            µs/step   ratio to bare")
    for integ in ("Euler", "RK4"):
        bare, spa = m[f"bare_{integ}"], m[f"spa_{integ}"]
        print(f"  bare {integ:6s}                        {bare:8.2f}   {1.0:8.2f}")
        print(f"  spa  {integ:6s} (Python callbacks)    {spa:8.2f}   {spa / bare:8.2f}")
    return 0
