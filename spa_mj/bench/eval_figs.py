"""The controller figures of ``spa-mj bench``: evaluation cost and the analytic engine.

* Evaluation cost ``(u, z') = evaluate(t, x, z)`` of the full-weight network
  against SPA as the number of RBF centres ``m`` grows (9, 81, 729 centres
  spread evenly over the paper's range [-0.2, 0.2]), both compiled (the
  numba kernels of :mod:`spa_mj.native.kernels`, called ``n`` times from a
  compiled loop, so no Python call is counted) and in Python
  (``controller.evaluate``), at points a closed loop visits
  (:func:`operating_points`). SPA needs only ``hᵀh`` (one exponential per
  node and a sum), the network ``Ŵᵀh`` and ``Ŵ' = -γ h s - η Ŵ`` (one
  exponential per node, a dot product and an update of ``m`` weights).
* The analytic engine: wall time (``record.wall_time_s``, the solver loop)
  of the same closed loop with the full-weight network against SPA.

Both use the engaged input preset (docs/equations.md §5).
"""

from __future__ import annotations

import numpy as np

from spa_mj.run.assemble import assemble
from spa_mj.scenario import load_scenario
from spa_mj.bench.core import Pair, Plan, Side

__all__ = ["CENTRES", "eval_plans", "analytic_plan", "operating_points"]

#: Numbers of RBF centres of the evaluation-cost figures.
CENTRES = (9, 81, 729)

_ENGAGED = "controller.rbf.input_scale=auto"


_POINTS: dict[float, tuple[np.ndarray, np.ndarray]] = {}


def operating_points(t_final: float, n: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points ``(t, x)`` of a closed loop: where the controllers are evaluated.

    The paper's run 1 with the engaged preset (SPA, the defaults otherwise)
    on the analytic engine for ``t_final`` s, sampled evenly in time (the
    transient and the steady state in proportion). The cost of an
    exponential depends on its argument (the C library takes a slower path
    near underflow), so the states must be those a run visits, not arbitrary
    ones. Computed once per process for each ``t_final``.

    Returns
    -------
    t : ndarray, shape (n,)
        Times, s.
    x : ndarray, shape (n, 4)
        States ``[θ2, θ2', θ1, θ1']`` (rad, rad/s).
    """
    key = float(t_final)
    if key not in _POINTS:
        from spa_mj.engines.analytic import simulate

        sc = load_scenario(None, [_ENGAGED, f"sim.t_final={t_final:g}", f"sim.t_steady={t_final / 2:g}"])
        rec = simulate(assemble(sc))
        if rec.diverged:
            raise RuntimeError(f"the run giving the operating points diverged: {rec.reason}")
        idx = np.linspace(0, rec.t.size - 1, n).round().astype(int)
        _POINTS[key] = (np.ascontiguousarray(rec.t[idx]), np.ascontiguousarray(rec.x[idx]))
    return _POINTS[key]


def _controller(kind: str, m: int):
    centres = np.linspace(-0.2, 0.2, m).tolist() if m != 9 else None
    over = [f"controller.kind={kind}", _ENGAGED]
    if centres is not None:
        over.append("controller.rbf.centers=[" + ", ".join(repr(c) for c in centres) + "]")
    a = assemble(load_scenario(None, over))
    if a.controller.layer.m != m:
        raise RuntimeError(f"asked for {m} centres, the controller has {a.controller.layer.m}")
    return a


_LOOP = None


def _compiled_loop():
    """A numba loop calling a kernel ``n`` times over the points (compiled once per kernel)."""
    global _LOOP
    if _LOOP is None:
        from numba import njit

        @njit(nogil=True, cache=False, error_model="numpy")
        def loop(kernel, p, ts, xs, z, zdot, n):
            acc = 0.0
            k = xs.shape[0]
            for i in range(n):
                j = i % k
                acc += kernel(p, ts[j], xs[j, 0], xs[j, 1], xs[j, 2], xs[j, 3], z, zdot)
            return acc

        _LOOP = loop
    return _LOOP


def _compiled_side(kind: str, m: int, n: int, points) -> Side:
    from spa_mj import native
    from spa_mj.native import layout as L

    a = _controller(kind, m)
    c = a.controller
    spec = native.native_for(c)
    if spec is None:
        raise RuntimeError(native.why_not(c, a.disturbance))
    p = native.pack(c, a.disturbance)
    c0 = int(p[L.H_CTRL])
    block = p[c0 : c0 + int(p[L.H_NCTRL])].copy()
    z = np.asarray(c.initial_state(), dtype=float) + 0.1
    zdot = np.zeros_like(z)
    ts, xs = points
    loop = _compiled_loop()
    loop(spec.kernel, block, ts, xs, z, zdot, 1)  # compile for this kernel
    sink = []

    def fn() -> None:
        sink.append(loop(spec.kernel, block, ts, xs, z, zdot, n))

    return Side(f"{kind}, compiled", fn, n, "eval")


def _python_side(kind: str, m: int, n: int, points) -> Side:
    c = _controller(kind, m).controller
    z = np.asarray(c.initial_state(), dtype=float) + 0.1
    evaluate = c.evaluate
    ts, xs = points
    rows = [(float(ts[i]), xs[i]) for i in range(xs.shape[0])]
    k = len(rows)

    def fn() -> None:
        for i in range(n):
            t, x = rows[i % k]
            evaluate(t, x, z)

    return Side(f"{kind}, Python", fn, n, "eval")


def eval_plans(n_compiled: int, n_python: int, t_points: float) -> list[Plan]:
    """full_rbf / SPA cost per evaluation at 9, 81, 729 centres, compiled and Python.

    ``n_compiled`` and ``n_python`` are the evaluations per block at 9
    centres; larger networks get proportionally fewer (at least 50). The
    points evaluated are :func:`operating_points` of a ``t_points`` s run.
    """
    plans = []
    for how, side, n0 in (("compiled", _compiled_side, n_compiled), ("Python", _python_side, n_python)):
        for m in CENTRES:
            n = max(50, int(n0 * 9 / m))

            def build(side=side, m=m, n=n) -> Pair:
                points = operating_points(t_points)
                return Pair(side("full_rbf", m, n, points), side("spa", m, n, points))

            plans.append(Plan(f"eval_{how.lower()}_{m}", "eval",
                              f"evaluation, {how}, {m} centres: full_rbf / spa", build))
    return plans


def analytic_plan(t_final: float) -> Plan:
    """Analytic engine: full_rbf / SPA wall time (``record.wall_time_s``) of a ``t_final`` s run."""

    def build() -> Pair:
        from spa_mj.engines.analytic import simulate

        stopped: list[str] = []

        def side(kind: str) -> Side:
            sc = load_scenario(None, [f"controller.kind={kind}", _ENGAGED,
                                      f"sim.t_final={t_final:g}", f"sim.t_steady={t_final / 2:g}"])

            def fn() -> float:
                rec = simulate(assemble(sc))
                if rec.diverged:
                    stopped.append(f"{kind} diverged: {rec.reason}")
                return rec.wall_time_s

            return Side(f"{kind}, {sc.sim.method}", fn, 1, "run")

        return Pair(side("full_rbf"), side("spa"), [lambda: sorted(set(stopped))])

    return Plan("analytic_full_rbf_over_spa", "analytic",
                f"analytic engine, {t_final:g} s run: full_rbf / spa", build)
