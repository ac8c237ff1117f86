"""Metrics of one run, CONTROL.md §8: pure functions over a :class:`~spa_mj.record.Record`."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["trapezoid", "compute_metrics"]


def trapezoid(y, t) -> float:
    """Trapezoid-rule integral of ``y`` over the grid ``t``."""
    y = np.asarray(y, dtype=float)
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def compute_metrics(record, t_steady: float) -> dict:
    """CONTROL.md §8 on the record grid.

    Parameters
    ----------
    record : Record
    t_steady : float
        Start of the steady-state window ``[t_steady, t_final]``, s.

    Returns
    -------
    dict
        ``rms_error_ss`` (rad), ``max_error_ss`` (rad), ``iae`` (rad s),
        ``max_abs_u`` (N m), ``control_energy`` (N² m² s), ``final_adaptive``
        (φ̂ for SPA, the list Ŵ for full_rbf, None without adaptive state),
        ``diverged``, ``diverged_at`` (s or None), ``diverged_reason``.
        For a diverged run the metrics that need the whole run are None.
    """
    t, e, u = record.t, record.e, record.u
    out: dict = {}
    if record.diverged:
        out.update(rms_error_ss=None, max_error_ss=None, iae=None, max_abs_u=None, control_energy=None)
    else:
        ss = t >= t_steady - 1e-12
        out["rms_error_ss"] = float(math.sqrt(np.mean(e[ss] ** 2)))
        out["max_error_ss"] = float(np.max(np.abs(e[ss])))
        out["iae"] = trapezoid(np.abs(e), t)
        out["max_abs_u"] = float(np.max(np.abs(u)))
        out["control_energy"] = trapezoid(u * u, t)
    p = record.adaptive.shape[1]
    if p == 0 or record.adaptive.shape[0] == 0:
        out["final_adaptive"] = None
    elif p == 1:
        out["final_adaptive"] = float(record.adaptive[-1, 0])
    else:
        out["final_adaptive"] = [float(v) for v in record.adaptive[-1]]
    out["diverged"] = bool(record.diverged)
    out["diverged_at"] = None if record.diverged_at is None else float(record.diverged_at)
    out["diverged_reason"] = record.reason
    return out
