"""The analytic engine: the closed loop of CONTROL.md §1 integrated by SciPy.

The state ``[x, z]`` (plant and controller) is integrated with a stiff-capable
implicit method (``sim.method``, default Radau): along an SPA run the
s-dynamics pole sits near ``-f4 K`` with ``f4 ≈ 1.4e4`` and ``K`` up to a few
(CONTROL.md §9), far faster than the plant's own modes. The solution is
sampled on the uniform record grid through the solver's dense output.
Discontinuities of the disturbance (a step) are integration breakpoints.

Coulomb friction is not modelled here (it is the MuJoCo engine's, through
its constraint solver); backlash is, as the exact dead zone of CONTROL.md §1.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from .. import plant as _plant
from ..record import Record, make_record, record_grid
from . import EngineError

__all__ = ["simulate", "closed_loop_rhs"]


class _NonFinite(Exception):
    def __init__(self, t):
        self.t = t


def closed_loop_rhs(assembly):
    """Return ``f(t, y)`` of the closed loop, ``y = [x (4), z (n_z)]``."""
    p = assembly.plant.params
    ctrl = assembly.controller
    dist = assembly.disturbance
    backlash = assembly.plant.backlash
    n_z = ctrl.n_z
    out = np.empty(4 + n_z)

    def rhs(t, y):
        x = y[:4]
        u, zdot = ctrl.evaluate(t, x, y[4:])
        d_drive, d_load = dist.split(t)
        out[:4] = _plant.dynamics(p, x, u, d_drive, d_load, backlash)
        out[4:] = zdot
        if not (math.isfinite(out.sum())):
            raise _NonFinite(t)
        return out.copy()

    return rhs


def simulate(assembly) -> Record:
    """Integrate ``assembly`` from ``sim.x0`` to ``sim.t_final``.

    Returns
    -------
    Record
        On the grid of ``sim.record_dt``. A run whose state becomes
        non-finite, exceeds ``sim.divergence_bound`` or makes the solver fail
        is returned with ``diverged = True``, the time and the reason, and the
        grid points up to that time.
    """
    sim = assembly.sim
    if assembly.plant.has_friction:
        raise EngineError("the analytic engine has no Coulomb friction: use sim.engine = 'mujoco'")
    if sim.control_mode != "continuous":
        raise EngineError("the analytic engine runs control_mode = 'continuous' only: use sim.engine = 'mujoco'")
    ctrl = assembly.controller
    grid = record_grid(sim.t_final, sim.record_dt)
    rhs = closed_loop_rhs(assembly)
    bound = sim.divergence_bound

    def beyond(t, y):
        return bound - np.max(np.abs(y[:4]))

    beyond.terminal = True
    beyond.direction = -1

    y = np.concatenate([assembly.x0, ctrl.initial_state()])
    cuts = [0.0] + [b for b in assembly.disturbance.breakpoints if 0.0 < b < sim.t_final] + [sim.t_final]
    ts, ys = [], []
    steps = 0
    diverged, t_div, reason = False, None, None
    wall0 = time.perf_counter()
    for k in range(len(cuts) - 1):
        ta, tb = cuts[k], cuts[k + 1]
        last = k == len(cuts) - 2
        # grid points of this segment, plus its end (the next segment's start)
        t_eval = np.append(grid[(grid >= ta) & (grid < tb)], tb)
        try:
            sol = solve_ivp(
                rhs, (ta, tb), y, method=sim.method, t_eval=t_eval,
                rtol=sim.rtol, atol=sim.atol, events=beyond,
            )
        except _NonFinite as exc:
            diverged, t_div, reason = True, float(exc.t), "non-finite state or torque"
            break
        steps += int(sol.nfev)
        keep = sol.t.size if (last or sol.status != 0) else sol.t.size - 1
        ts.append(sol.t[:keep])
        ys.append(sol.y.T[:keep])
        if sol.status == 1:
            diverged, t_div = True, float(sol.t_events[0][0])
            reason = f"|x| exceeded divergence_bound = {bound:g}"
            break
        if sol.status < 0:
            diverged, t_div, reason = True, float(sol.t[-1]) if sol.t.size else ta, f"solver failed: {sol.message}"
            break
        y = sol.y[:, -1]
    wall = time.perf_counter() - wall0

    t = np.concatenate(ts) if ts else np.zeros(0)
    Y = np.concatenate(ys) if ys else np.zeros((0, 4 + ctrl.n_z))
    return make_record(
        assembly, "analytic", t, Y[:, :4], Y[:, 4:],
        diverged=diverged, diverged_at=t_div, reason=reason, steps=steps, wall_time_s=wall,
    )

