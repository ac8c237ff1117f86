"""Linearization cross-checks of the CMD and of the Hurwitz choice of c1..c3.

``spa-mj linearize`` linearizes the coupled motor drive (docs/equations.md §1)
at an operating point (default ``x = 0``, ``u = 0``) three ways and compares
them, checks MuJoCo's discrete-time step against ``control.c2d``, the Hurwitz
property of ``λ³ + c3 λ² + c2 λ + c1`` and the closed loop under the ideal
controller (and, with ``controller.estimator = "observer"``, the observer and
the loop with it). docs/linearize.md describes every check and every key of the
report. The rooms:

:mod:`~spa_mj.linearize.numerics`
    relative entry error, multiple-root refinement, pole matching and
    classification, DC behaviour, transmission zeros, JSON helpers;
:mod:`~spa_mj.linearize.routes`
    the analytic, python-control and MuJoCo (central differences) routes;
:mod:`~spa_mj.linearize.discrete`
    ``mjd_transitionFD`` against ``c2d`` and the exact semi-implicit map;
:mod:`~spa_mj.linearize.closed_loop`
    Hurwitz check, ideal closed loop, caveats;
:mod:`~spa_mj.linearize.observed`
    the observer of ``controller.estimator = "observer"`` beside the plant,
    and the loop it closes (separation principle);
:mod:`~spa_mj.linearize.report`
    :class:`LinearizationReport` with ``to_json()`` / ``to_text()``;
:mod:`~spa_mj.linearize.command`
    :func:`main`, the ``spa-mj linearize`` command.
"""

from __future__ import annotations

from spa_mj.linearize.closed_loop import (
    caveats,
    closed_loop_ideal,
    hurwitz_check,
    hurwitz_roots,
    ideal_controller,
    ideal_eps,
)
from spa_mj.linearize.command import bode_figure, main
from spa_mj.linearize.discrete import (
    EXPECTED_ORDER,
    ORDER_TIMESTEPS,
    mujoco_transition,
    semi_implicit_map,
    transition_check,
)
from spa_mj.linearize.observed import closed_loop_observed, observed_controller, observer_check
from spa_mj.linearize.numerics import (
    REL_ERROR_DEFINITION,
    STATE_NAMES,
    classify_poles,
    dc_behaviour,
    match_poles,
    refine_multiple_roots,
    rel_entry_error,
    transfer_zeros,
)
from spa_mj.linearize.report import (
    ROUTES,
    SCHEMA,
    LinearizationReport,
    OperatingPoint,
    Route,
    build_report,
    format_report,
    report,
)
from spa_mj.linearize.routes import analytic_system, mujoco_system, python_control_system

__all__ = [
    "STATE_NAMES",
    "REL_ERROR_DEFINITION",
    "rel_entry_error",
    "refine_multiple_roots",
    "match_poles",
    "classify_poles",
    "dc_behaviour",
    "transfer_zeros",
    "analytic_system",
    "python_control_system",
    "mujoco_system",
    "ORDER_TIMESTEPS",
    "EXPECTED_ORDER",
    "semi_implicit_map",
    "mujoco_transition",
    "transition_check",
    "hurwitz_roots",
    "hurwitz_check",
    "ideal_eps",
    "ideal_controller",
    "closed_loop_ideal",
    "caveats",
    "observer_check",
    "observed_controller",
    "closed_loop_observed",
    "SCHEMA",
    "ROUTES",
    "OperatingPoint",
    "Route",
    "LinearizationReport",
    "build_report",
    "report",
    "format_report",
    "bode_figure",
    "main",
]
