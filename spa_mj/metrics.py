"""Metrics of one run (docs/equations.md §8): pure functions over a :class:`~spa_mj.record.Record`."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["trapezoid", "compute_metrics"]


def trapezoid(y, t) -> float:
    """Trapezoid-rule integral of ``y`` over the grid ``t`` (0 for fewer than two points)."""
    y = np.asarray(y, dtype=float)
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _finite(v: float) -> float | None:
    """``v`` as a float, or None when it is not finite (never a NaN in a metrics file)."""
    v = float(v)
    return v if math.isfinite(v) else None


def compute_metrics(record, t_steady: float) -> dict:
    """The metrics of docs/equations.md §8 on the record grid.

    Parameters
    ----------
    record : Record
    t_steady : float
        Start of the steady-state window ``[t_steady, t_final]``, s.

    Returns
    -------
    dict
        ``rms_error_ss`` (rad): root mean square of ``e`` over the grid points
        in the window; ``max_error_ss`` (rad): largest ``|e|`` there; ``iae``
        (rad s): trapezoid integral of ``|e|`` over the whole run;
        ``max_abs_u`` (N m); ``control_energy`` (N² m² s): trapezoid integral
        of ``u²``; ``final_adaptive`` (φ̂ for SPA, the list Ŵ for full_rbf,
        None without adaptive state); ``diverged``, ``diverged_at`` (s or
        None), ``diverged_reason``. For a diverged run (or an empty tape) the
        metrics that need the whole run are None, and a window without grid
        points gives None for the two steady-state metrics.
    """
    t = np.asarray(record.t, dtype=float)
    e = np.asarray(record.e, dtype=float)
    u = np.asarray(record.u, dtype=float)
    out: dict = dict.fromkeys(("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy"))
    if not record.diverged and t.size > 0:
        ss = t >= t_steady - 1e-12
        if np.any(ss):
            out["rms_error_ss"] = _finite(math.sqrt(np.mean(e[ss] ** 2)))
            out["max_error_ss"] = _finite(np.max(np.abs(e[ss])))
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow is reported as None
            out["iae"] = _finite(trapezoid(np.abs(e), t))
            out["max_abs_u"] = _finite(np.max(np.abs(u)))
            out["control_energy"] = _finite(trapezoid(u * u, t))
    adaptive = np.asarray(record.adaptive, dtype=float)
    last = adaptive[-1] if adaptive.ndim == 2 and adaptive.shape[0] > 0 and adaptive.shape[1] > 0 else None
    if last is None:
        out["final_adaptive"] = None
    elif last.size == 1:
        out["final_adaptive"] = _finite(last[0])
    else:
        out["final_adaptive"] = [_finite(v) for v in last]
    out["diverged"] = bool(record.diverged)
    out["diverged_at"] = None if record.diverged_at is None else _finite(record.diverged_at)
    out["diverged_reason"] = record.reason
    return out
