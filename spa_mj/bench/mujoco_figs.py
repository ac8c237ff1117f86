"""The MuJoCo figures of ``spa-mj bench``: cost per step, the paper run, threads.

Every MuJoCo block runs inside the engine's
:func:`~spa_mj.engines.mujoco.callbacks` context (MuJoCo's hooks are
process-global: the context clears them all, installs the block's own and
restores them), and times only the ``mj_step`` call inside it. A *bare*
block steps the same compiled model with no hook installed: its user
actuators then produce no force, which costs what the drive alone costs.

Controllers run with the engaged input preset (``controller.rbf.input_scale =
"auto"``, docs/equations.md §5) so that the network's Gaussians are in their
working range, not underflowing.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from spa_mj.run.assemble import assemble
from spa_mj.scenario import load_scenario
from spa_mj.bench.core import Goal, Pair, Plan, Side

__all__ = ["step_plans", "paper_run_plan", "verdict_plan", "threads_plans", "STEP_GOALS", "RUN_GOAL", "VERDICT_GOAL",
           "THREADS_GOAL"]

#: Native closed-loop step / bare step, per controller kind.
STEP_GOALS = {"spa": Goal("<=", 1.3), "full_rbf": Goal("<=", 1.5)}
#: Paper run 1 (record loop included) / bare stepping of as many steps.
RUN_GOAL = Goal("<=", 1.5)
#: A run through the pipeline (the run, its metrics and its verdict: status, sentinel) / the run and its
#: metrics alone, on a run that does not trip.
VERDICT_GOAL = Goal("<=", 1.05)
#: Throughput of the batch runner on 2 threads / on 1 thread (a quiet machine).
THREADS_GOAL = Goal(">=", 1.8)

_ENGAGED = "controller.rbf.input_scale=auto"


def _mj():
    from spa_mj.engines import mujoco as mj

    return mj


def _assembly(*overrides: str):
    return assemble(load_scenario(None, ["sim.engine=mujoco", *overrides]))


class _Rig:
    """One compiled model of an assembly, as the engine builds it (continuous mode), and its MjData.

    ``data(native=...)`` returns a fresh MjData at ``x0`` with the
    controller's initial state in ``act`` and, when ``native``, the compiled
    callbacks installed on it (parameters in its ``userdata``).
    """

    def __init__(self, a):
        from spa_mj import native

        mj = _mj()
        self.a = a
        self.native = native
        c, dist = a.controller, a.disturbance
        self.params = native.pack(c, dist)
        spec = mj.build_spec(a.plant, a.sim, int(c.n_z), dist.on)
        spec.nuserdata = self.params.size
        self.m = spec.compile()
        self.log: list[str] = []

    def data(self, native: bool = False):
        mj = _mj()
        m, c = self.m, self.a.controller
        d = mujoco.MjData(m)
        mj.set_state(m, d, self.a.x0)
        n_z = int(c.n_z)
        if n_z:
            adr = int(m.actuator_actadr[m.actuator("motor").id])
            d.act[adr : adr + n_z] = c.initial_state()
        run = self.native.install(m, d, c, self.a.disturbance, params=self.params) if native else None
        return d, run

    def stepper(self, d, hooks: dict, nstep: int):
        """A block: ``mj_step(nstep)`` on ``d`` with ``hooks`` installed; returns its seconds."""
        m, callbacks, log = self.m, _mj().callbacks, self.log

        def fn() -> float:
            with callbacks(lambda: (None, hooks), log):
                t0 = time.perf_counter()
                mujoco.mj_step(m, d, nstep=nstep)
                return time.perf_counter() - t0

        return fn

    def problems(self, d, run=None) -> list[str]:
        """Notes on anything that makes a block's cost meaningless (a non-finite state, warnings)."""
        out = []
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)) and np.all(np.isfinite(d.act))):
            out.append("the state became non-finite")
        if run is not None and run.nonfinite[0]:
            out.append(f"{run.nonfinite[0]} non-finite controller evaluations")
        from spa_mj.engines.mujoco.loops import warning_counts

        warned = warning_counts(d)
        if warned:
            out.append("MuJoCo warnings " + ", ".join(f"{k} x{v}" for k, v in warned.items()))
        return out


def step_plans(nstep: dict[str, int]) -> list[Plan]:
    """Closed-loop step with native and with Python callbacks / bare ``mj_step`` of the same model.

    SPA and full_rbf under Euler and RK4; ``nstep`` gives the steps per
    block by integrator. One model and three MjData (bare, native, Python)
    serve both figures of a (controller, integrator) pair.
    """
    plans = []
    for kind in ("spa", "full_rbf"):
        for integ in ("Euler", "RK4"):
            rig: dict = {}

            def sides(kind=kind, integ=integ, n=int(nstep[integ]), rig=rig):
                if not rig:
                    from spa_mj.engines.mujoco.pycallbacks import PythonCallbacks

                    r = _Rig(_assembly(f"controller.kind={kind}", f"sim.integrator={integ}", _ENGAGED))
                    bare, _ = r.data()
                    dn, run = r.data(native=True)
                    dp, _ = r.data()
                    py = PythonCallbacks(r.m, dp, r.a, False)
                    rig["h"] = float(r.m.opt.timestep)
                    rig["bare"] = (Side("bare mj_step", r.stepper(bare, {}, n), n, "step"), lambda: r.problems(bare))
                    rig["native"] = (Side("native callbacks", r.stepper(dn, run.hooks, n), n, "step"),
                                     lambda: r.problems(dn, run))
                    rig["python"] = (Side("Python callbacks", r.stepper(dp, py.hooks(), n), n, "step"),
                                     lambda: r.problems(dp))
                return rig

            def build(which, sides=sides, n=int(nstep[integ])):
                s = sides()
                what = f"h = {s['h']:g} s, {n} steps per block, engaged preset"
                return Pair(s[which][0], s["bare"][0], [lambda: [what], s[which][1], s["bare"][1]])

            title = f"closed-loop step, {kind}, {integ}"
            plans.append(Plan(f"step_native_{kind}_{integ}", "step", f"{title}: native / bare",
                              lambda b=build: b("native"), STEP_GOALS[kind]))
            plans.append(Plan(f"step_python_{kind}_{integ}", "step", f"{title}: Python / bare",
                              lambda b=build: b("python"), None))
    return plans


def paper_run_plan(t_final: float) -> Plan:
    """Paper run 1 (the defaults) on MuJoCo with native callbacks, the engine's record loop
    included (``record.wall_time_s``), against bare ``mj_step`` of as many steps on the same model.

    ``t_final`` (s) shortens the run (the paper's is 20 s).
    """

    def build() -> Pair:
        from spa_mj.engines import simulate

        mj = _mj()
        sc = load_scenario(None, ["sim.engine=mujoco", "sim.callbacks=native",
                                  f"sim.t_final={t_final:g}", f"sim.t_steady={t_final / 2:g}"])
        sim = sc.sim
        steps = int(round(sim.t_final / sim.timestep))
        seen: dict[str, str] = {}
        status: list[str] = []

        def run() -> float:
            rec = simulate(assemble(sc))
            cb = str(rec.extra.get("callbacks", "not reported by the engine"))
            why = rec.extra.get("callbacks_fallback")
            seen[cb] = f"{cb} ({why})" if why else cb
            if rec.diverged or rec.steps != steps:
                status.append(f"the run stopped after {rec.steps} of {steps} steps: {rec.reason}")
            return rec.wall_time_s

        a = assemble(sc)
        m = mj.compile_model(a.plant, a.sim, int(a.controller.n_z), a.disturbance.on)
        log: list[str] = []

        def bare() -> float:
            d = mujoco.MjData(m)
            mj.set_state(m, d, a.x0)
            with mj.callbacks(lambda: (None, {}), log):
                t0 = time.perf_counter()
                mujoco.mj_step(m, d, nstep=steps)
                return time.perf_counter() - t0

        def checks() -> list[str]:
            what = f"{sim.integrator}, h = {sim.timestep:g} s, {steps} steps; callbacks that ran: "
            return [what + ", ".join(seen.values())] + sorted(set(status))

        return Pair(Side("simulate, native", run, steps, "step"), Side("bare mj_step", bare, steps, "step"), [checks])

    # no warm-up: a 20 s run is long, and wall_time_s leaves out the setup (JIT included)
    return Plan("paper_run1_mujoco", "run", f"paper run 1 on MuJoCo, {t_final:g} s: run / bare", build, RUN_GOAL,
                warmup=0)


def verdict_plan(t_final: float) -> Plan:
    """What the verdict costs on a run that does not trip: paper run 1 (engaged preset) on MuJoCo.

    A: :func:`spa_mj.run.pipeline.evaluate` (the run, its metrics, the status,
    the sentinel; no refinement happens on this run). B: the same run and its
    metrics (:func:`spa_mj.run.results.metrics_document`), what a run cost
    before the verdict existed. Both time the whole call in this process
    (the kernels compiled once, before the rounds).
    """

    def build() -> Pair:
        from spa_mj.engines import simulate
        from spa_mj.run.pipeline import evaluate
        from spa_mj.run.results import metrics_document

        sc = load_scenario(None, ["sim.engine=mujoco", "sim.callbacks=native", _ENGAGED,
                                  f"sim.t_final={t_final:g}", f"sim.t_steady={t_final / 2:g}"])
        seen: list[str] = []

        def verdict() -> float:
            t0 = time.perf_counter()
            _rec, doc = evaluate(assemble(sc))
            dt = time.perf_counter() - t0
            seen.append(f"{doc['status']}, sentinel {doc['numerics']['sentinel']:.3g}, "
                        f"{doc['numerics']['refinements']} refinements")
            return dt

        def plain() -> float:
            t0 = time.perf_counter()
            a = assemble(sc)
            metrics_document(simulate(a), sc)
            return time.perf_counter() - t0

        def checks() -> list[str]:
            notes = [f"{sc.sim.integrator}, h = {sc.sim.timestep:g} s; verdicts: " + "; ".join(sorted(set(seen)))]
            if any("0 refinements" not in v for v in seen):
                notes.append("a run was refined: this figure is for runs that do not trip")
            return notes

        return Pair(Side("pipeline (run + verdict)", verdict, 1, "run"), Side("run + metrics", plain, 1, "run"),
                    [checks])

    return Plan("verdict_overhead", "run", f"paper run 1 (engaged) on MuJoCo, {t_final:g} s: with verdict / without",
                build, VERDICT_GOAL)


def threads_plans(nstep: int, t_final: float) -> list[Plan]:
    """Throughput on 2 threads against 1 on the same work (SPA, the default integrator).

    * ``threads_2_over_1`` (goal >= 1.8 on a quiet machine): the engine's
      batch runner, :func:`spa_mj.engines.mujoco.batch.run_batch`, on 4 whole
      runs of ``t_final`` s (γ = 5, 10, 20, 40) with ``workers = 1`` and
      ``workers = 2``: compilation, the record loop and its checks included.
    * ``batch_2_over_1`` (no goal): the same with ``driver = "batch"``
      (the points stepped together by ``mujoco.batch.Batch``).
    * ``threads_plain_2_over_1`` (no goal): the scaling of ``mj_step`` itself.
      Two MjData of one model, each with the native callbacks installed
      (parameters in its own ``userdata``), step ``nstep`` steps each in one
      call, one after the other on one thread or at once on two
      (``mj_step`` releases the GIL).

    Each figure is time on 1 thread / time on 2 threads = throughput on 2 / on 1.
    """
    return [
        Plan("threads_2_over_1", "threads", "run_batch, Python threads: 2 threads / 1",
             lambda: _batch_pair(t_final, "threads"), THREADS_GOAL),
        Plan("batch_2_over_1", "threads", "run_batch, mujoco.batch: 2 threads / 1",
             lambda: _batch_pair(t_final, "batch"), None),
        Plan("threads_plain_2_over_1", "threads", "bare threads, mj_step(nstep): 2 threads / 1",
             lambda: _threads_pair(nstep), None),
    ]


def _batch_pair(t_final: float, driver: str) -> Pair:
    from spa_mj.engines.mujoco.batch import run_batch

    over = (f"sim.t_final={t_final:g}", f"sim.t_steady={t_final / 2:g}", "sim.callbacks=native", _ENGAGED)
    points = [_assembly(*over, f"controller.gamma={g:g}") for g in (5.0, 10.0, 20.0, 40.0)]
    stopped: list[str] = []

    def side(workers: int) -> Side:
        def fn() -> None:
            for rec in run_batch(points, workers, driver):
                if rec.diverged:
                    stopped.append(f"a point diverged: {rec.reason}")
        return Side(f"run_batch ({driver}), {workers} thread{'s' * (workers > 1)}", fn, len(points), "run")

    note = f"{len(points)} runs of {t_final:g} s, SPA, {points[0].sim.integrator}, native callbacks"
    return Pair(side(1), side(2), [lambda: [note] + sorted(set(stopped))])


def _threads_pair(nstep: int) -> Pair:
    rig = _Rig(_assembly(_ENGAGED))
    datas = [rig.data(native=True) for _ in range(2)]
    hooks = datas[0][1].hooks
    m, callbacks, log = rig.m, _mj().callbacks, rig.log
    pool = ThreadPoolExecutor(max_workers=2)

    def one(d) -> None:
        mujoco.mj_step(m, d, nstep=nstep)

    def serial() -> float:
        with callbacks(lambda: (None, hooks), log):
            t0 = time.perf_counter()
            for d, _ in datas:
                one(d)
            return time.perf_counter() - t0

    def threaded() -> float:
        with callbacks(lambda: (None, hooks), log):
            t0 = time.perf_counter()
            list(pool.map(one, [d for d, _ in datas]))
            return time.perf_counter() - t0

    def checks() -> list[str]:
        notes = [f"2 MjData x {nstep} steps, SPA, {rig.a.sim.integrator}, native callbacks"]
        return notes + [p for d, r in datas for p in rig.problems(d, r)]

    work = 2 * nstep
    return Pair(Side("1 thread", serial, work, "step"), Side("2 threads", threaded, work, "step"), [checks],
                close=lambda: pool.shutdown(wait=True))
