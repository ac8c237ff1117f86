"""How far a run's numbers can be trusted: the sentinel, the status and the agreement of two steps.

A run's verdict (docs/engines.md, "Statuses and refinement") is only as good
as its integration. Three pieces decide it:

**The sentinel.** Along a run the surface controllers act, for ``s``, as a
first-order loop ``s' = -λ s + ...`` with the local loop gain ``λ = f4 K``
(docs/equations.md §9; ``K`` the frozen gain of ``u = -K s``, ``f4`` the
simulated plant's input gain). An explicit method of step ``h`` is stable on
that pole only while ``λ h`` stays inside its stability interval on the
negative real axis: 2 for Euler, about 2.785 for classic RK4
(:data:`STABILITY_INTERVAL`). The sentinel is

    sentinel = max over the record of λ · h / r(integrator)

and *trips* above :data:`TRIP` = 1 / :data:`IN_STEP_RATIO` ≈ 0.37: the record
grid misses the loop gain's in-step peaks, which on paper run 1 are 2.7
times its largest grid value, so a grid sentinel above 0.37 means the
in-step gain may leave the stability interval. It is evaluated on the record grid from the recorded
φ̂ and hᵀh, which the native and Python callback paths record bit for bit
alike, so it is the same number on both paths, and it costs one vectorised
product per run. ``max_loop_gain`` (1/s) is the largest ``λ``. MuJoCo's
``implicitfast`` treats passive and actuator-velocity terms implicitly, not
forces computed by user callbacks, so the controller's loop is explicit
there too and counts as Euler. In sampled mode the integrator steps a held
torque, so the controller's gain does not enter its stability: the sentinel
is 0 and the sampled loop's own limit, ``f4 K T < 2``, is a property of the
digital controller that the run measures (``max_loop_gain`` is still
reported). The analytic engine's solvers are implicit: its sentinel is 0,
and its numerics are bounded by a work limit instead
(:func:`spa_mj.engines.analytic.work_bound`). Where ``K`` is not defined
(lqr, pid, full_rbf) the sentinel is 0 and ``max_loop_gain`` null; their
runs are still refined when they end lost or diverged.

**The status** of one run (:func:`classify`): ``unresolved`` when the
analytic solver passed its work bound; else ``diverged`` when the record
says so; else ``lost_track``; else ``ok``. The refinement
(:mod:`spa_mj.run.pipeline`) turns the status of a run whose numerics are
in doubt into ``unresolved``.

**Agreement** of a run and its refined run (:func:`agree`): the same status,
and every steady metric (``rms_error_ss``, ``max_error_ss``,
``final_adaptive``) finite on both and within :data:`TOLERANCE` (1 %)
relative; two diverged runs agree when their divergence times do (within 1 %
or one record interval).
"""

from __future__ import annotations

import math

import numpy as np

from spa_mj.run.outputs import STEADY_METRICS

__all__ = ["STABILITY_INTERVAL", "IN_STEP_RATIO", "TRIP", "TOLERANCE", "OUT_OF_REACH", "out_of_reach", "loop_gains",
           "sentinel", "classify", "agree", "rel_change"]

#: Length of the stability interval on the negative real axis, λh, of each MuJoCo integrator for a
#: force computed by a user callback: Euler's |1 + z| <= 1 ends at z = -2; RK4's
#: |1 + z + z²/2 + z³/6 + z⁴/24| <= 1 ends at z = -2.785293563...
STABILITY_INTERVAL = {"Euler": 2.0, "implicitfast": 2.0, "RK4": 2.785293563405282}

#: In-step peak of the loop gain over its largest record-grid value, measured on paper run 1 on
#: MuJoCo (docs/equations.md §9: f4 K h reaches 0.33 on the 1 ms grid and about 0.9 inside the
#: sub-millisecond torque spikes at h = 1e-5 s).
IN_STEP_RATIO = 0.9 / 0.33

#: The sentinel trips above this: the grid's loop gain times :data:`IN_STEP_RATIO` reaches the
#: stability interval.
TRIP = 1.0 / IN_STEP_RATIO

#: Largest relative change of a steady metric between two agreeing steps.
TOLERANCE = 0.01

#: The refinement gives up early (:func:`out_of_reach`) when a tripped sentinel, halved for every
#: halving the ladder has left, would still be this many times :data:`TRIP`. The allowance is for the
#: loop gain of a coarser run overstating the gain of the resolved one: over the 28 refined MuJoCo
#: points of the a × γ study (docs/engines.md, "Measured: SPA's tuning space on both engines"; 136
#: rungs before the resolved one) it overstated it by at most 6.6 times (a = 0.18, γ = 16 at
#: h = 2.5e-6 s), 5.0 times once (a = 1, γ = 63 at 2e-5 s), 2.3 times or less on every other rung.
OUT_OF_REACH = 100.0


def out_of_reach(sentinel: float, halvings_left: int) -> bool:
    """Can no halving the ladder has left quiet this sentinel? (:data:`OUT_OF_REACH`).

    The ladder's finest step is ``2 ** halvings_left`` times finer; a sentinel that, scaled down by
    that factor, is still :data:`OUT_OF_REACH` times the trip level will not be quiet there, so
    the rungs in between are not run (a = 0.102 under a 10 N m limit: 6.5·10⁵ at 2e-5 s over 3 s).
    """
    return not sentinel * 0.5 ** halvings_left <= OUT_OF_REACH * TRIP


def loop_gains(record, assembly) -> np.ndarray | None:
    """The local loop gain ``f4 K`` on the record grid, 1/s; None where the controller defines no ``K``."""
    from spa_mj.model.plant import f4

    K = assembly.controller.surface_gain(record.adaptive, record.hh)
    if K is None:
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        return f4(assembly.plant.params) * np.abs(np.asarray(K, dtype=float))


def sentinel(record, assembly) -> tuple[float, float | None]:
    """``(sentinel, max_loop_gain)`` of a run (see the module docstring).

    ``max_loop_gain`` is None where undefined; a non-finite gain on the
    record makes both infinite (a run whose gain overflowed trips).
    """
    g = loop_gains(record, assembly)
    if g is None or g.size == 0:
        return 0.0, None
    peak = float(np.max(g)) if np.all(np.isfinite(g)) else math.inf
    sim = assembly.sim
    if sim.engine != "mujoco" or sim.control_mode != "continuous":
        return 0.0, peak
    return peak * float(sim.timestep) / STABILITY_INTERVAL[sim.integrator], peak


def classify(record, doc: dict, assembly) -> tuple[str, str | None]:
    """The status of one run from its record and metrics: ``(status, reason)`` (reason None for ok).

    The reason of a lost or diverged run starts with ``at t = ...``; the
    lost-track bound named is the resolved ``assembly.max_tracking_error``.
    """
    why = record.extra.get("unresolved")
    if why:
        return "unresolved", why
    if doc.get("diverged"):
        at = doc.get("diverged_at")
        return "diverged", f"at t = {'n/a' if at is None else f'{at:.6g}'} s: {doc.get('diverged_reason')}"
    if doc.get("lost_track"):
        return "lost_track", (f"at t = {doc['lost_track_at']:.6g} s: |e| > sim.max_tracking_error = "
                              f"{assembly.max_tracking_error:g} rad after sim.t_steady = {assembly.sim.t_steady:g} s")
    return "ok", None


def rel_change(a, b) -> float | None:
    """``|a - b| / max(|a|, |b|)`` in the 2-norm (0 when both are 0); None unless both are finite numbers."""
    if a is None or b is None:
        return None
    va = np.atleast_1d(np.asarray(a, dtype=float))
    vb = np.atleast_1d(np.asarray(b, dtype=float))
    if va.shape != vb.shape or not (np.all(np.isfinite(va)) and np.all(np.isfinite(vb))):
        return None
    scale = max(float(np.linalg.norm(va)), float(np.linalg.norm(vb)))
    return 0.0 if scale == 0.0 else float(np.linalg.norm(va - vb)) / scale


def agree(coarse: dict, fine: dict, status_coarse: str, status_fine: str, record_dt: float) -> tuple[bool, str]:
    """Do a run (``coarse`` metrics) and its refined run (``fine``) agree? ``(agree, why)``."""
    if status_coarse != status_fine:
        return False, f"status {status_coarse} at the coarser step, {status_fine} at the finer"
    if status_fine == "diverged":
        a, b = coarse.get("diverged_at"), fine.get("diverged_at")
        if a is None or b is None:
            return False, "no divergence time to compare"
        if abs(a - b) <= max(TOLERANCE * max(abs(a), abs(b)), record_dt * (1 + 1e-9)):
            return True, f"both diverged, at t = {a:.6g} and {b:.6g} s"
        return False, f"diverged at t = {a:.6g} and {b:.6g} s"
    changes = []
    for name in STEADY_METRICS:
        if name == "final_adaptive" and coarse.get(name) is None and fine.get(name) is None:
            continue  # no adaptive state
        r = rel_change(coarse.get(name), fine.get(name))
        if r is None:
            return False, f"{name} is not a finite number on both steps"
        if r >= TOLERANCE:
            changes.append(f"{name} {100 * r:.3g}%")
    if changes:
        return False, "changed by " + ", ".join(changes) + f" (tolerance {100 * TOLERANCE:g}%)"
    return True, f"the steady metrics agree within {100 * TOLERANCE:g}%"
