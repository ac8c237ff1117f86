"""Units and labels of the metrics the report shows: the one place to switch.

The units are those of docs/results.md (``metrics.json``). When the metric
declarations of the package provide a unit, :func:`unit_of` prefers them.
"""

from __future__ import annotations

from functools import lru_cache

__all__ = ["METRIC_UNITS", "RUN_METRICS", "POINT_METRICS", "unit_of", "label_of"]

METRIC_UNITS = {
    "rms_error_ss": "rad",
    "max_error_ss": "rad",
    "iae": "rad s",
    "max_abs_u": "N m",
    "peak_abs_u": "N m",
    "control_energy": "N² m² s",
    "max_abs_u_cmd": "N m",
    "peak_abs_u_cmd": "N m",
    "torque_limit": "N m",
    "saturated_fraction": "",
    "final_adaptive": "",
    "max_hh": "",
    "max_hh_ss": "",
    "lost_track_at": "s",
    "diverged_at": "s",
    "t_final": "s",
    "wall_time_s": "s",
    "setup_time_s": "s",
    "timestep": "s",
    "timestep_used": "s",
    "steps": "",
}
"""Metric name -> unit (SI; empty for a pure number)."""

_LABELS = {
    "rms_error_ss": "rms e (steady window)",
    "max_error_ss": "max |e| (steady window)",
    "iae": "IAE = ∫|e| dt",
    "max_abs_u": "max |u| on the record grid",
    "peak_abs_u": "peak |u| over every evaluation",
    "control_energy": "∫u² dt",
    "max_abs_u_cmd": "max |u_cmd| on the grid",
    "peak_abs_u_cmd": "peak |u_cmd|",
    "torque_limit": "torque limit",
    "saturated_fraction": "saturated fraction",
    "final_adaptive": "final adaptive state",
    "lost_track_at": "lost track at",
    "diverged_at": "diverged at",
    "wall_time_s": "wall time (loop)",
    "setup_time_s": "setup time",
    "steps": "steps",
    "t_final": "t_final",
}

RUN_METRICS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "peak_abs_u", "control_energy",
               "max_abs_u_cmd", "peak_abs_u_cmd", "torque_limit", "saturated_fraction", "final_adaptive",
               "lost_track_at", "diverged_at", "t_final", "wall_time_s", "setup_time_s", "steps")
"""The metrics of a run's page, in order (those present in ``metrics.json``)."""

POINT_METRICS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy")
"""The metrics of a study point's light section and of the point table."""


@lru_cache(maxsize=1)
def _declared() -> dict:
    """Units declared by the package's metric declarations, when it has them."""
    try:  # the declared outputs table, when the installed package provides one
        from spa_mj.run import outputs  # type: ignore[attr-defined]
    except ImportError:
        return {}
    table = getattr(outputs, "UNITS", None)
    return dict(table) if isinstance(table, dict) else {}


def unit_of(name: str) -> str:
    """The unit of metric ``name`` ('' when it is a pure number or unknown)."""
    return str(_declared().get(name, METRIC_UNITS.get(name, "")))


def label_of(name: str) -> str:
    """A short human label of metric ``name`` (the name itself when none is known)."""
    return _LABELS.get(name, name)
