"""The linearization report: one object, its JSON document and its text.

:func:`build_report` runs every check of the package on a scenario and returns
a :class:`LinearizationReport`. ``to_json()`` is the document that
``spa-mj linearize --json`` prints and ``--out`` writes as ``linearize.json``;
``to_text()`` is the side-by-side text the command prints. Every key of the
document is described once, in docs/linearize.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import control
import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.linearize.closed_loop import caveats, closed_loop_ideal, hurwitz_check, ideal_eps
from spa_mj.linearize.discrete import transition_check
from spa_mj.linearize.observed import observer_check
from spa_mj.linearize.numerics import (
    REL_ERROR_DEFINITION,
    STATE_NAMES,
    classify_poles,
    dc_behaviour,
    jsonable,
    mat,
    pairs,
    rel_entry_error,
    transfer_zeros,
)
from spa_mj.linearize.routes import analytic_system, mujoco_system, python_control_system

__all__ = ["SCHEMA", "ROUTES", "OperatingPoint", "Route", "LinearizationReport", "build_report", "report", "format_report"]

#: ``schema`` of the JSON document.
SCHEMA = "spa_mj.linearize/1"

#: The routes in report order; the first is the reference of the others.
ROUTES = ("analytic", "python_control", "mujoco")

_METHODS = {
    "analytic": "closed form of docs/equations.md section 1 (spa_mj.model.plant.state_matrices)",
    "python_control": "control.linearize of control.nlsys(spa_mj.model.plant.dynamics)",
    "mujoco": "central differences of qacc through mj_forward on models/cmd.xml, mapped to paper order",
}


@dataclass(frozen=True)
class OperatingPoint:
    """Where the routes linearize: state ``x`` (paper order, rad, rad/s) and drive torque ``u`` (N m)."""

    x: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    u: float = 0.0

    def to_json(self) -> dict:
        return {"x": [float(v) for v in self.x], "u": float(self.u)}


@dataclass
class Route:
    """One linearization route: its state space, or why it could not be computed.

    Attributes
    ----------
    name : str
        ``"analytic"``, ``"python_control"`` or ``"mujoco"``.
    method : str
        One phrase: how the matrices were obtained.
    system : control.StateSpace or None
        Paper order, ``u = Td`` (N m), ``y = θ2`` (rad); None when unavailable.
    reference : control.StateSpace or None
        The analytic system the errors are measured against (None for analytic).
    info : dict
        Route-specific extras (mujoco: native-order matrices, ``fd_step``, ...).
    error : str or None
        Why the route is unavailable.
    """

    name: str
    method: str
    system: control.StateSpace | None
    reference: control.StateSpace | None = None
    info: dict = field(default_factory=dict)
    error: str | None = None

    @property
    def available(self) -> bool:
        return self.system is not None

    @property
    def rel_errors(self) -> tuple[float, float] | None:
        """``(rel_error_A, rel_error_B)`` against the reference (dimensionless), or None."""
        if self.system is None or self.reference is None:
            return None
        return (rel_entry_error(self.system.A, self.reference.A), rel_entry_error(self.system.B, self.reference.B))

    @property
    def max_rel_error(self) -> float | None:
        e = self.rel_errors
        return None if e is None else max(e)

    def to_json(self) -> dict:
        if self.system is None:
            return {"available": False, "error": self.error}
        s = self.system
        poles = s.poles()
        zeros, null = transfer_zeros(s)
        entry = {
            "method": self.method,
            "A": mat(s.A),
            "B": mat(s.B),
            "C": mat(s.C),
            "D": mat(s.D),
            "poles": pairs(poles),
            "pole_classes": classify_poles(poles),
            "zeros": pairs(zeros) if zeros else [],
            "transfer_identically_zero": null,
            "dc": dc_behaviour(s),
        }
        e = self.rel_errors
        if e is not None:
            entry.update(rel_error_A=e[0], rel_error_B=e[1], max_rel_error=max(e))
        entry.update(self.info)
        return entry


@dataclass
class LinearizationReport:
    """Everything ``spa-mj linearize`` found for one scenario (docs/linearize.md).

    Attributes
    ----------
    scenario : str
        The scenario's source (file name or ``"defaults"``).
    plant : spa_mj.model.plant.Plant
        The plant that was linearized.
    operating_point : OperatingPoint
    routes : dict of str to Route
        In :data:`ROUTES` order.
    transition_fd : dict or None
        :func:`~spa_mj.linearize.discrete.transition_check` (None without the mujoco route).
    hurwitz : dict
        :func:`~spa_mj.linearize.closed_loop.hurwitz_check` of the scenario's c.
    closed_loop_ideal : dict
        :func:`~spa_mj.linearize.closed_loop.closed_loop_ideal`, or, when c is not
        Hurwitz, ``eps``, ``eps_source``, ``poles = None`` and ``reason``.
    caveats : list of str
    observer : dict or None
        :func:`~spa_mj.linearize.observed.observer_check` when
        ``controller.estimator = "observer"``, else None (no key in the JSON).
    figure : str or None
        Path of the Bode figure once written.
    """

    scenario: str
    plant: _plant.Plant
    operating_point: OperatingPoint
    routes: dict[str, Route]
    transition_fd: dict | None
    hurwitz: dict
    closed_loop_ideal: dict
    caveats: list[str]
    observer: dict | None = None
    figure: str | None = None

    @property
    def systems(self) -> dict[str, control.StateSpace]:
        """The state spaces of the available routes, by route name."""
        return {k: r.system for k, r in self.routes.items() if r.available}

    @property
    def max_rel_error(self) -> dict[str, float | None]:
        """Each non-reference route's larger A/B relative entry error (None if unavailable)."""
        return {k: r.max_rel_error for k, r in self.routes.items() if k != ROUTES[0]}

    def to_json(self) -> dict:
        """The JSON-able document (non-finite floats as ``"inf"``/``"-inf"``, NaN as ``null``)."""
        p = self.plant.params
        doc = {
            "schema": SCHEMA,
            "scenario": self.scenario,
            "plant": {**dataclasses.asdict(p), "backlash": self.plant.backlash,
                      "drive_friction": self.plant.drive_friction, "load_friction": self.plant.load_friction},
            "operating_point": self.operating_point.to_json(),
            "state_order": list(STATE_NAMES),
            "input": "Td (N m, drive torque)",
            "output": "theta2 (rad, load angle)",
            "torsional_frequency_undamped": _plant.torsional_frequency(p),
            "velocity_gain_closed_form": p.gr / (p.c11 * p.gr**2 + p.c12),
            "routes": {k: r.to_json() for k, r in self.routes.items()},
            "max_rel_error": self.max_rel_error,
            "max_rel_error_definition": REL_ERROR_DEFINITION,
        }
        if self.transition_fd is not None:
            doc["transition_fd"] = self.transition_fd
        doc.update(hurwitz=self.hurwitz, closed_loop_ideal=self.closed_loop_ideal, caveats=list(self.caveats))
        if self.observer is not None:
            doc["observer"] = self.observer
        if self.figure is not None:
            doc["figure"] = self.figure
        return jsonable(doc)

    def to_text(self) -> str:
        """The human-readable side-by-side text (:func:`format_report` of :meth:`to_json`)."""
        return format_report(self.to_json())


def build_report(scenario, x0=None, u0: float = 0.0) -> LinearizationReport:
    """Run the three routes, the discrete-time check, Hurwitz and the ideal closed loop.

    A MuJoCo failure is recorded in the report (route ``available: false`` with
    the error), never raised: the other routes are still reported.

    Parameters
    ----------
    scenario : Scenario
    x0 : array_like, shape (4,), optional
        Operating point in the paper's order (default 0), rad and rad/s.
    u0 : float
        Operating drive torque, N m.
    """
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    plant = scenario.plant.model
    an = analytic_system(plant.params)
    routes = {
        "analytic": Route("analytic", _METHODS["analytic"], an),
        "python_control": Route(
            "python_control", _METHODS["python_control"], python_control_system(plant.params, plant.backlash, x0, u0), an
        ),
    }
    transition = None
    try:
        mj, info = mujoco_system(scenario, x0, u0)
    except Exception as exc:  # MuJoCo missing or refusing: report, do not hide
        routes["mujoco"] = Route("mujoco", _METHODS["mujoco"], None, an, error=f"{exc.__class__.__name__}: {exc}")
    else:
        routes["mujoco"] = Route("mujoco", _METHODS["mujoco"], mj, an, info=info)
        try:
            transition = transition_check(scenario)
        except Exception as exc:
            transition = {"available": False, "reason": f"{exc.__class__.__name__}: {exc}"}
    hz = hurwitz_check(scenario.controller.c)
    if hz["is_hurwitz"]:
        cl = closed_loop_ideal(scenario)
    else:
        e, source = ideal_eps(scenario)
        cl = {"eps": e, "eps_source": source, "poles": None, "reason": hz["reason"]}
    return LinearizationReport(
        scenario=str(scenario.source),
        plant=plant,
        operating_point=OperatingPoint(tuple(float(v) for v in x0), float(u0)),
        routes=routes,
        transition_fd=transition,
        hurwitz=hz,
        closed_loop_ideal=cl,
        caveats=caveats(scenario),
        observer=observer_check(scenario) if getattr(scenario.controller, "estimator", "state") == "observer" else None,
    )


def report(scenario, x0=None, u0: float = 0.0) -> dict:
    """The JSON document of ``scenario``: ``build_report(scenario, x0, u0).to_json()``."""
    return build_report(scenario, x0, u0).to_json()


# --------------------------------------------------------------------- text


def _fmt_c(z) -> str:
    re, im = z
    if abs(im) < 1e-12 * max(1.0, abs(re)):
        return f"{re:.6g}"
    return f"{re:.6g} {'+' if im >= 0 else '-'} {abs(im):.6g}j"


def _matrices(doc: dict, avail: list[str]) -> list[str]:
    w = 13
    labels = ("x1 th2", "x2 th2'", "x3 th1", "x4 th1'")
    lines = []
    head = "         " + " | ".join(f"{r:^{4 * w}}" for r in avail)
    for name in ("A", "B"):
        lines += [f"{name}:", head]
        for i in range(4):
            cells = ["".join(f"{v:>{w}.6g}" for v in doc["routes"][r][name][i]).ljust(4 * w) for r in avail]
            lines.append(f"  {labels[i]:<7}" + " | ".join(cells))
        lines.append("")
    return lines


def _route_table(doc: dict, avail: list[str]) -> list[str]:
    lines = [f"{'':18}" + "".join(f"{r:>26}" for r in avail)]

    def row(label, f):
        lines.append(f"{label:<18}" + "".join(f"{f(doc['routes'][r]):>26}" for r in avail))

    def tors(e, key):
        t = e["pole_classes"]["torsional"]
        return f"{t[0][key]:.6g}" if t else "-"

    def dc(e):
        if e["transfer_identically_zero"]:
            return "y/u = 0 (uncoupled)"
        if e["dc"]["velocity_gain"] is not None:
            return f"{e['dc']['velocity_gain']:.6g}"
        return f"{e['dc']['integrators']} integrators" if e["dc"]["integrators"] else f"static {e['dc']['static_gain']:.6g}"

    row("rigid-body pole", lambda e: ", ".join(_fmt_c(z) for z in e["pole_classes"]["rigid_body"]) or "-")
    row("real pole", lambda e: ", ".join(f"{v:.6g}" for v in e["pole_classes"]["real"]) or "-")
    row("torsional pair", lambda e: _fmt_c(e["pole_classes"]["torsional"][0]["pole"]) if e["pole_classes"]["torsional"] else "-")
    row("  wn (rad/s)", lambda e: tors(e, "wn"))
    row("  zeta", lambda e: tors(e, "zeta"))
    row("zeros of y/u", lambda e: "-" if e["transfer_identically_zero"] else (", ".join(_fmt_c(z) for z in e["zeros"]) or "none"))
    row("y/u ~ K/s, K", dc)
    row("max rel error", lambda e: f"{e['max_rel_error']:.2e}" if "max_rel_error" in e else "(reference)")
    return lines


def _transition_text(tf: dict) -> list[str]:
    if not tf.get("available"):
        return [f"mjd_transitionFD: not available ({tf.get('reason')})"]
    lines = [
        f"mjd_transitionFD ({tf['integrator']}, h = {tf['timestep']:g} s) vs control.c2d(analytic, zoh): "
        f"rel diff A {tf['rel_error_A_vs_c2d']:.3e}, B {tf['rel_error_B_vs_c2d']:.3e}",
        f"  expected order: {tf['expected_order_text']}",
    ]
    oc = tf.get("order_check")
    if oc:
        lines.append(
            f"  measured: h = {oc['timesteps'][0]:g} -> A {oc['rel_error_A'][0]:.3e}, B {oc['rel_error_B'][0]:.3e}; "
            f"h = {oc['timesteps'][1]:g} -> A {oc['rel_error_A'][1]:.3e}, B {oc['rel_error_B'][1]:.3e}; "
            f"order A {oc['measured_order_A']:.3f}, B {oc['measured_order_B']:.3f}"
        )
    s = tf["rel_error_vs_scheme"]
    lines.append(f"  vs the exact semi-implicit Euler map of the analytic model: A {s['A']:.2e}, B {s['B']:.2e}")
    return lines


def _loop_text(hz: dict, cl: dict) -> list[str]:
    c1, c2, c3 = hz["c"]
    lines = [
        f"Hurwitz: l^3 + {c3:g} l^2 + {c2:g} l + {c1:g}; roots (python-control): " + ", ".join(_fmt_c(z) for z in hz["roots"]),
        "  Routh: " + "; ".join(f"{r['condition']} ({r['value']:g}) {'ok' if r['ok'] else 'FAILS'}" for r in hz["routh"]),
        f"  verdict: {'Hurwitz' if hz['is_hurwitz'] else 'NOT Hurwitz: ' + hz['reason']}",
    ]
    if cl.get("poles") is not None:
        lines.append(
            f"closed loop, ideal controller, eps = {cl['eps']:g} s (from {cl['eps_source']}): poles "
            + ", ".join(_fmt_c(z) for z in cl["poles"])
        )
        lines.append(
            "  expected (Hurwitz roots, -1/eps): " + ", ".join(_fmt_c(z) for z in cl["expected_poles"])
            + f"; max pole distance {cl['max_pole_error']:.2e}, char. polynomial rel error {cl['max_rel_charpoly_error']:.2e}"
        )
    return lines


def _observer_text(ob: dict) -> list[str]:
    if not ob.get("available"):
        return [f"observer: not available ({ob.get('reason')})"]
    lines = [
        f"observer (y = [theta2, theta1], gain {ob['gain']}, observability rank {ob['observability_rank']}):",
        "  plant poles (nominal):   " + ", ".join(_fmt_c(z) for z in ob["plant_poles"]),
        "  observer poles designed: " + ", ".join(_fmt_c(z) for z in ob["poles_designed"]),
        "  achieved eig(A - L C):   " + ", ".join(_fmt_c(z) for z in ob["poles_achieved"])
        + f"; max pole distance {ob['max_pole_error']:.2e}",
    ]
    sm = ob.get("sampled")
    if sm:
        allowed = sm["max_lambda_T_allowed"]
        bound = f"allowed <= {allowed:.4g}; " if allowed is not None else ""
        lines.append(f"  sampled at T = {sm['control_period']:g} s: max |lambda| T = {sm['max_abs_lambda_T']:.3g} "
                     f"({bound}forward Euler would give max |1 + lambda T| = {sm['euler_factor']:.3g})")
        if "poles_discrete" in sm:
            lines.append("  exact discrete observer eig(Phi - L_d C): " + ", ".join(_fmt_c(z) for z in sm["poles_discrete"])
                         + f"; max distance to the designed ones {sm['max_discrete_pole_error']:.2e}")
    cl = ob["closed_loop"]
    lines.append(f"  closed loop, {cl['controller']} at the estimate: poles " + ", ".join(_fmt_c(z) for z in cl["poles"]))
    lines.append(f"  expected (separation: state feedback and observer poles): max pole distance "
                 f"{cl['max_pole_error']:.2e} ({cl['max_rel_pole_error']:.2e} relative)")
    return lines


def format_report(doc: dict) -> str:
    """The human-readable text of a report document (:meth:`LinearizationReport.to_json`)."""
    routes = [r for r in ROUTES if r in doc["routes"]]
    avail = [r for r in routes if "A" in doc["routes"][r]]
    op = doc["operating_point"]
    lines = [
        f"spa-mj linearize: {doc['scenario']}",
        f"operating point x = {op['x']}, u = {op['u']:g} N m; state order {doc['state_order']}",
        "",
    ]
    lines += _matrices(doc, avail)
    lines += _route_table(doc, avail)
    for r in routes:
        if "error" in doc["routes"][r]:
            lines.append(f"{r}: not available ({doc['routes'][r]['error']})")
    lines.append(
        f"undamped torsional frequency sqrt(k(1/Jl + 1/(gr^2 Jd))) = {doc['torsional_frequency_undamped']:.6g} rad/s; "
        f"K = gr/(c11 gr^2 + c12) = {doc['velocity_gain_closed_form']:.6g} rad/s per N m"
    )
    lines.append(f"relative error: {doc['max_rel_error_definition']}")
    if doc.get("transition_fd"):
        lines += [""] + _transition_text(doc["transition_fd"])
    lines += [""] + _loop_text(doc["hurwitz"], doc["closed_loop_ideal"])
    if doc.get("observer"):
        lines += [""] + _observer_text(doc["observer"])
    lines += [f"CAVEAT: {c}" for c in doc["caveats"]]
    if doc.get("figure"):
        lines.append(f"Bode figure: {doc['figure']}")
    return "\n".join(lines)
