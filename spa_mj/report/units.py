"""Labels of the metrics the report shows, and their units from the declarations.

The units are :class:`spa_mj.run.outputs.Metrics`' (the ones docs/results.md
lists); the labels and the order of the page are the report's own.
"""

from __future__ import annotations

from spa_mj.run.outputs import STAT_METRICS, unit

__all__ = ["RUN_METRICS", "POINT_METRICS", "unit_of", "label_of"]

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
    "max_loop_gain": "max local loop gain f4 K",
    "lost_track_at": "lost track at",
    "diverged_at": "diverged at",
    "wall_time_s": "wall time (loop)",
    "setup_time_s": "setup time",
    "steps": "steps",
    "t_final": "t_final",
}

RUN_METRICS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "peak_abs_u", "control_energy",
               "max_abs_u_cmd", "peak_abs_u_cmd", "torque_limit", "saturated_fraction", "final_adaptive", "max_loop_gain",
               "lost_track_at", "diverged_at", "t_final", "wall_time_s", "setup_time_s", "steps")
"""The metrics of a run's page, in order (those present in ``metrics.json``)."""

POINT_METRICS = STAT_METRICS
"""The metrics of a study point's light section and of the point table."""


def unit_of(name: str) -> str:
    """The unit of metric ``name`` as declared (:func:`spa_mj.run.outputs.unit`; '' for a pure number)."""
    return unit(name)


def label_of(name: str) -> str:
    """A short human label of metric ``name`` (the name itself when none is known)."""
    return _LABELS.get(name, name)
