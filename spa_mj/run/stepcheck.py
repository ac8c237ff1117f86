"""The step check: is a run's answer a property of the loop or of the integration step?

With ``sim.step_check = true`` a scenario is run twice, as given and refined
(docs/engines.md):

* MuJoCo: at half the physics step, ``timestep / 2``. A halved step still
  divides ``record_dt``, ``t_final`` and ``control_period`` into whole steps;
  the refined run may still exceed the step-count limit, which
  :func:`refinement_problem` reports before anything runs.
* analytic: at ``rtol / 100`` and ``atol / 100``. SciPy's solvers accept no
  ``rtol`` below ``100 eps`` (about 2.2e-14); a smaller refined value is
  clamped there and the clamp is recorded (``refined["rtol_clamped"]``).

The steady metrics of docs/equations.md §8 are compared, ``rms_error_ss`` and
``max_error_ss`` (rad), and ``final_adaptive`` when the controller has
adaptive state: φ̂ for SPA as a number, Ŵ for full_rbf as a vector (its
change measured in the 2-norm). The relative change of a metric ``m`` whose
refined value is ``m'`` is

    rel_change = |m - m'| / max(|m|, |m'|)      (0 when both are 0),

bounded by 2 for scalars and symmetric, so that a metric near zero never
produces an infinite or NaN change. The run is *converged* when every
relative change is below :data:`TOLERANCE` (1 %). A run that diverged, a
refined run that diverged, or a metric that is not a finite number on either
run gives ``converged = False`` with the reason.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from spa_mj.run import numerics, outputs
from spa_mj.run.numerics import rel_change

__all__ = ["TOLERANCE", "RTOL_FLOOR", "STEADY_METRICS", "run", "refine", "refinement_problem", "compare",
           "warning_line"]

#: Largest relative change of a steady metric for a converged run (the refinement's too).
TOLERANCE = numerics.TOLERANCE

#: The smallest ``rtol`` SciPy's ODE solvers accept (they raise smaller values to it).
RTOL_FLOOR = 100 * float(np.finfo(float).eps)

#: The metrics compared, in this order (``final_adaptive`` only with adaptive state).
STEADY_METRICS = outputs.STEADY_METRICS


def refine(sim) -> tuple[object, dict]:
    """The refined settings of ``sim`` and what was changed.

    Parameters
    ----------
    sim : SimConfig

    Returns
    -------
    (SimConfig, dict)
        The refined settings; ``{"timestep": {"from": h, "to": h/2}}`` (MuJoCo,
        s) or ``{"rtol": {...}, "atol": {...}}`` (analytic), plus
        ``"rtol_clamped": True`` when ``rtol / 100`` fell below
        :data:`RTOL_FLOOR`.
    """
    if sim.engine == "mujoco":
        h = float(sim.timestep)
        return dataclasses.replace(sim, timestep=h / 2), {"timestep": {"from": h, "to": h / 2}}
    rtol = sim.rtol / 100
    clamped = rtol < RTOL_FLOOR
    rtol = max(rtol, RTOL_FLOOR)
    atol = sim.atol / 100
    what = {"rtol": {"from": float(sim.rtol), "to": rtol}, "atol": {"from": float(sim.atol), "to": atol}}
    if clamped:
        what["rtol_clamped"] = True
    return dataclasses.replace(sim, rtol=rtol, atol=atol), what


def refinement_problem(plant, sim) -> str | None:
    """Why the refined run of a step check cannot run, or None (also None without ``sim.step_check``).

    The halved MuJoCo step doubles the step count, which may exceed the
    scenario's documented limit.
    """
    if not sim.step_check:
        return None
    from spa_mj.engines import unsupported

    fine, _ = refine(sim)
    problem = unsupported(plant, fine)
    return None if problem is None else f"sim.step_check: the refined run cannot run: {problem}"


def compare(record, fine, t_steady: float) -> dict:
    """The ``step_check`` document of a run and its refined run (without ``refined``).

    Returns
    -------
    dict
        ``rel_change`` (metric -> relative change, or None when the metric is
        not a finite number on one of the runs), ``converged`` (bool) and,
        when not converged, ``reason`` (one sentence).
    """
    from spa_mj.run.metrics import compute_metrics

    base, ref = compute_metrics(record, t_steady), compute_metrics(fine, t_steady)
    rel: dict = {}
    for name in STEADY_METRICS:
        if name == "final_adaptive" and base[name] is None and ref[name] is None:
            continue  # no adaptive state: nothing to compare
        rel[name] = rel_change(base.get(name), ref.get(name))
    out = {"rel_change": rel, "converged": False}
    if record.diverged or fine.diverged:
        parts = []
        for what, r in (("the run", record), ("the refined run", fine)):
            if r.diverged:
                at = "n/a" if r.diverged_at is None else f"{r.diverged_at:.6g}"
                parts.append(f"{what} diverged at t = {at} s ({r.reason})")
            else:
                parts.append(f"{what} did not diverge")
        out["reason"] = "; ".join(parts)
        return out
    missing = [k for k, v in rel.items() if v is None]
    if missing:
        out["reason"] = f"not a finite number on both runs: {', '.join(missing)}"
        return out
    over = {k: v for k, v in rel.items() if v >= TOLERANCE}
    if over:
        out["reason"] = "changed by " + ", ".join(f"{k} {100 * v:.3g}%" for k, v in over.items()) + \
                        f" (tolerance {100 * TOLERANCE:g}%)"
        return out
    out["converged"] = True
    return out


def run(assembly) -> tuple[object, dict]:
    """Run ``assembly``; with ``sim.step_check`` also its refined run, and compare.

    Parameters
    ----------
    assembly : Assembly

    Returns
    -------
    (Record, dict)
        The run's record (never the refined one), and the extra metrics for
        ``metrics.json``: ``{}`` without ``sim.step_check``, else
        ``{"step_check": {"rel_change": {...}, "converged": bool,
        "refined": {...}, "refined_wall_time_s": float[, "reason": str]}}``
        (see :func:`compare` and :func:`refine`).

    Whether the scenario and its refined run can run is checked before, by
    :func:`spa_mj.run.pipeline.validate` (:func:`refinement_problem`).
    """
    from spa_mj.engines import simulate

    record = simulate(assembly)
    if not assembly.sim.step_check:
        return record, {}
    sim, what = refine(assembly.sim)
    fine_assembly = dataclasses.replace(assembly, sim=sim, scenario=assembly.scenario.replace(sim=sim))
    fine = simulate(fine_assembly)
    doc = compare(record, fine, assembly.sim.t_steady)
    doc["refined"] = what
    doc["refined_wall_time_s"] = float(fine.wall_time_s)
    return record, {"step_check": doc}


def warning_line(extra_metrics: dict) -> str | None:
    """One line warning that the step check failed, or None (passed or not asked for)."""
    doc = extra_metrics.get("step_check")
    if not doc or doc.get("converged"):
        return None
    what = doc.get("refined", {})
    at = "timestep / 2" if "timestep" in what else "rtol / 100 and atol / 100"
    return f"warning: step check not converged at {at}: {doc.get('reason', 'unknown reason')}"
