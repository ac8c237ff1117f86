"""``spa-mj margin``: the largest value of a key for which a metric stays within a limit.

::

    spa-mj margin SCENARIO --key plant.backlash --metric rms_error_ss --limit 0.05 --range 0,0.02

The search (docs/margins.md):

1. **Validate everything first**: the options, the key (a real-valued key of
   the scenario), and every value of the coarse grid through the normal
   scenario validation, the engine's checks and a trial assembly. A bad input
   is one line and exit status 2 before any run.
2. **Coarse grid**: ``--coarse N`` (default 7) evenly spaced values from LO
   to HI are run. A value *passes* when its run neither diverged (nor lost
   track) nor failed, and its metric is a finite number ``<= limit``.
   The search is **monotone** when the coarse pattern is passes followed by
   failures (the threshold is bracketed once). When it is not, the output
   says so (``monotone: false``) and the bisection brackets the *last*
   passing coarse value and the failing one after it; ``first_failure``
   then names the smallest failing coarse value, below which every coarse
   value passed.
3. **Bisection** of that bracket ``[a, b]`` (``a`` passes, ``b`` fails) to
   ``b - a <= tol``; the margin is the last passing value ``a``. ``--tol``
   is absolute, in the key's units; default 1 % of ``HI - LO``.

``margin`` is ``null`` when LO itself fails; ``HI`` with ``all_pass: true``
when every coarse value passes (the margin is then at least HI).
``--direction down`` searches the other way: the smallest value, from HI
down, that still passes (e.g. how much softer the spring may be).

A relative limit ``--limit 10x`` is 10 times the metric of the *reference
run*: the scenario as given (with ``--set``), its key unchanged, run first.

Keys whose engine demands whole multiples (``sim.control_period`` on MuJoCo
must be a whole number of ``sim.timestep``) are snapped: every value tried is
rounded to a multiple of ``--snap`` (default: ``sim.timestep`` for
``sim.control_period`` and ``sim.record_dt`` on MuJoCo, else none) and the
tolerance is at least one snap step.

The command (:mod:`spa_mj.studies.margin_command`) runs them through
:func:`spa_mj.studies.sweep.execute` (the coarse grid on
``--workers`` with ``--executor``; the bisection one run at a time in this
process). With ``--out DIR`` the folder holds ``margin.json`` and one
complete results folder per evaluation under ``runs/``; without it the runs'
folders are written to a private temporary folder that is removed at the end.

Exit status: 0 when the search completed, 1 when an evaluation failed (it
raised) or the reference run of a relative limit did not give a number, 2
bad input.
"""

from __future__ import annotations

import math

from spa_mj.infra.errors import ScenarioError
from spa_mj.run.outputs import BOUND_METRICS

__all__ = ["METRICS", "DEFAULT_COARSE", "TOL_FRACTION", "search", "passes", "bisection_steps", "MarginProblem"]

METRICS = BOUND_METRICS
"""Scalar metrics of metrics.json a margin can bound (:data:`spa_mj.run.outputs.BOUND_METRICS`; all >= 0)."""

DEFAULT_COARSE = 7
"""Values on the coarse grid (LO and HI included)."""

COARSE_RANGE = (3, 33)
TOL_FRACTION = 0.01
"""Default ``--tol``: this fraction of ``HI - LO``."""

_SNAPPED = ("sim.control_period", "sim.record_dt")


class MarginProblem(ScenarioError):
    """A bad margin input (one line, exit 2)."""


# ------------------------------------------------------------- the search


def passes(ev: dict, limit: float) -> bool | None:
    """An evaluation passes: status ``ok`` and a finite metric ``<= limit``; None when ``unresolved``.

    An unresolved evaluation (its numerics could not be trusted) neither
    passes nor fails: the search leaves it out of the bracket.
    """
    if ev.get("status") == "unresolved":
        return None
    m = ev.get("metric")
    return ev.get("status") == "ok" and m is not None and math.isfinite(m) and m <= limit


def _snap(v: float, q: float | None, lo: float, hi: float) -> float:
    if not q:
        return v
    s = round(v / q) * q
    return min(max(s, lo), hi)


def search(evaluate, lo: float, hi: float, limit: float, tol: float, coarse: int = DEFAULT_COARSE,
           snap: float | None = None, evaluate_many=None, direction: str = "up") -> dict:
    """The coarse grid, the monotonicity check and the bisection (no I/O of its own).

    ``direction="up"`` (default) looks for the largest passing value,
    starting from LO; ``"down"`` for the smallest, starting from HI (the
    same search on the mirrored key ``lo + hi - value``: "LO" and "HI" below
    then read "HI" and "LO", and ``first_failure`` is the largest failing
    coarse value).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(value, stage) -> dict`` with at least ``status`` (a run's
        status, or "invalid") and ``metric`` (float or None).
    lo, hi : float
        The range, ``lo < hi`` (key units).
    limit : float
        The largest acceptable metric.
    tol : float
        Stop when the bracket is at most this wide (key units), ``> 0``.
    coarse : int
        Coarse-grid size, >= 3.
    snap : float, optional
        Round every value to a multiple of ``snap``.
    evaluate_many : callable, optional
        ``evaluate_many(values) -> list of dicts`` for the coarse grid (e.g.
        in parallel); default: :func:`evaluate` on each value in turn.

    Returns
    -------
    dict
        ``coarse`` (the values), ``monotone``, ``metric_monotone`` (the metric
        non-decreasing over the passing-or-ok coarse values), ``margin``,
        ``bracket`` (``[a, b]`` or None), ``all_pass``, ``first_failure``,
        ``evaluations`` (every evaluation in order, each with ``value``,
        ``stage``, ``pass``: True, False, or None for an unresolved one),
        ``unresolved`` (the values whose numerics could not be trusted: they
        neither pass nor fail, and the bracket is formed without them) and
        ``stopped`` (why the search ended early, or None).
    """
    if direction == "down":
        def mirror(v):
            return lo + hi - v

        res = search(lambda v, stage: evaluate(mirror(v), stage), lo, hi, limit, tol, coarse, snap,
                     evaluate_many and (lambda vs: evaluate_many([mirror(v) for v in vs])))
        for name in ("margin", "first_failure"):
            if res[name] is not None:
                res[name] = mirror(res[name])
        res["coarse"] = [mirror(v) for v in res["coarse"]]
        res["bracket"] = None if res["bracket"] is None else [mirror(v) for v in res["bracket"]]
        for e in res["evaluations"]:
            e["value"] = mirror(e["value"])
        return res
    if direction != "up":
        raise ValueError(f"direction must be 'up' or 'down', got {direction!r}")
    values = _coarse_values(lo, hi, coarse, snap)
    evs = evaluate_many(values) if evaluate_many else [evaluate(v, "coarse") for v in values]
    evals = []
    for v, ev in zip(values, evs, strict=True):
        evals.append({"value": v, "stage": "coarse", **ev, "pass": passes(ev, limit)})
    resolved = [e for e in evals if e["pass"] is not None]  # unresolved values: neither pass nor fail
    values_r = [e["value"] for e in resolved]
    pattern = [e["pass"] for e in resolved]
    k = sum(1 for _ in _prefix(pattern))
    monotone = not any(pattern[k:])
    oks = [e["metric"] for e in evals if e["status"] == "ok" and e["metric"] is not None]
    metric_monotone = all(b >= a for a, b in zip(oks, oks[1:], strict=False))
    fails = [e["value"] for e in resolved if not e["pass"]]
    out = {"coarse": values, "monotone": monotone, "metric_monotone": metric_monotone,
           "first_failure": fails[0] if fails else None, "all_pass": bool(pattern) and all(pattern),
           "bracket": None, "unresolved": [e["value"] for e in evals if e["pass"] is None], "stopped": None}
    if not pattern or not pattern[0]:
        out["margin"] = None
        if not pattern:
            out["stopped"] = "every coarse value is unresolved"
        elif values_r[0] != values[0]:
            out["stopped"] = f"the first resolved coarse value, {values_r[0]:g}, fails"
    elif pattern[-1]:
        out["margin"] = values_r[-1]
        if values_r[-1] != hi:
            out["all_pass"] = False
            out["stopped"] = f"the coarse values above {values_r[-1]:g} are unresolved"
    else:
        last = max(i for i, p in enumerate(pattern) if p)
        a, b = values_r[last], values_r[last + 1]
        while b - a > tol:
            m = _snap(0.5 * (a + b), snap, lo, hi)
            if m <= a or m >= b:  # the snap grid is exhausted
                break
            ev = evaluate(m, "bisect")
            ok = passes(ev, limit)
            evals.append({"value": m, "stage": "bisect", **ev, "pass": ok})
            if ok is None:
                out["stopped"] = f"the bisection reached an unresolved value, {m:g}"
                out["unresolved"].append(m)
                break
            a, b = (m, b) if ok else (a, m)
        out["margin"], out["bracket"] = a, [a, b]
    out["evaluations"] = evals
    return out


def _prefix(pattern):
    for p in pattern:
        if not p:
            return
        yield p


def _coarse_values(lo, hi, n, snap):
    vals = [lo + (hi - lo) * i / (n - 1) for i in range(n)]
    vals[-1] = hi
    vals = [_snap(v, snap, lo, hi) for v in vals]
    out = []
    for v in vals:
        if not out or v > out[-1]:
            out.append(v)
    return out


def bisection_steps(lo, hi, tol, coarse) -> int:
    """Bisection steps a bracket of one coarse step needs to reach ``tol``."""
    step = (hi - lo) / (coarse - 1)
    return max(0, math.ceil(math.log2(step / tol))) if step > tol else 0


# ------------------------------------------------------------- parsing
