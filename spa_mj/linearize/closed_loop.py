"""The Hurwitz check of c1..c3, the ideal closed loop and the caveats.

The error dynamics of docs/equations.md §3 are stable when
``λ³ + c3 λ² + c2 λ + c1`` is Hurwitz; under the ideal controller of
docs/equations.md §4 the sliding variable obeys ``s' = −s/ε``, so the linearized
loop (plant = nominal) has exactly the Hurwitz roots plus ``−1/ε``.
docs/linearize.md ("Hurwitz", "Ideal closed loop", "Caveats") describes the keys.
"""

from __future__ import annotations

import control
import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.model.surface import routh_hurwitz
from spa_mj.linearize.numerics import STATE_NAMES, mat, match_poles, pairs, refine_multiple_roots

__all__ = ["hurwitz_roots", "hurwitz_check", "ideal_eps", "ideal_controller", "closed_loop_ideal", "caveats"]


# ------------------------------------------------------------------ Hurwitz


def _charpoly(c) -> list[float]:
    c1, c2, c3 = (float(v) for v in c)
    return [1.0, c3, c2, c1]


def hurwitz_roots(c) -> np.ndarray:
    """Roots of ``λ³ + c3 λ² + c2 λ + c1`` through python-control (1/s).

    Parameters
    ----------
    c : sequence of 3 floats
        ``(c1, c2, c3)`` of docs/equations.md §3 (1/s³, 1/s², 1/s).

    Returns
    -------
    ndarray of complex, shape (3,)
        The poles of ``control.tf([1], [1, c3, c2, c1])``, with numerically split
        multiple roots merged (:func:`~spa_mj.linearize.numerics.refine_multiple_roots`),
        sorted by real part.
    """
    poly = _charpoly(c)
    return refine_multiple_roots(control.tf([1.0], poly).poles(), poly)


def hurwitz_check(c) -> dict:
    """Hurwitz check of ``λ³ + c3 λ² + c2 λ + c1``: roots, Routh conditions, verdict.

    The verdict is :func:`spa_mj.model.surface.routh_hurwitz` (the same check that
    scenario validation uses); ``roots_agree`` says whether the roots found by
    python-control tell the same (all real parts < 0 exactly when Routh holds).

    Returns
    -------
    dict
        ``c``, ``polynomial`` (coefficients, highest power first), ``roots``
        (``[re, im]`` pairs, 1/s, multiple roots refined), ``roots_raw`` (as the
        eigenvalue solver returns them), ``routh`` (list of
        ``{condition, value, ok}``; ``value`` is the quantity that must be > 0),
        ``reason``, ``is_hurwitz``, ``roots_agree``.
    """
    poly = _charpoly(c)
    _, c3, c2, c1 = poly
    ok, reason = routh_hurwitz((c1, c2, c3))
    roots = hurwitz_roots((c1, c2, c3))
    stable = bool(np.all(roots.real < 0.0))
    conds = [
        {"condition": "c1 > 0", "value": c1, "ok": c1 > 0.0},
        {"condition": "c3 > 0", "value": c3, "ok": c3 > 0.0},
        {"condition": "c3*c2 > c1", "value": c3 * c2 - c1, "ok": c3 * c2 > c1},
    ]
    return {
        "c": [c1, c2, c3],
        "polynomial": poly,
        "roots": pairs(roots),
        "roots_raw": pairs(control.tf([1.0], poly).poles()),
        "routh": conds,
        "reason": reason,
        "is_hurwitz": bool(ok),
        "roots_agree": stable == bool(ok),
    }


# --------------------------------------------------------- ideal controller


def ideal_eps(scenario, eps: float | None = None) -> tuple[float, str]:
    """The boundary-layer ``ε`` (s) of the ideal closed loop and where it comes from.

    ``eps`` if given; else the scenario controller's ``eps`` when its kind has
    one (spa, full_rbf, ideal); else the ideal controller's default.

    Returns
    -------
    eps : float
        s.
    source : str
        One phrase for the report (``closed_loop_ideal.eps_source``).
    """
    kind = scenario.controller.kind
    if eps is not None:
        return float(eps), "the caller's argument"
    own = getattr(scenario.controller, "eps", None)
    if own is not None:
        return float(own), f"controller.eps, kind {kind!r}"
    return float(_ideal_config_default_eps()), f"the ideal controller's default: kind {kind!r} has no eps"


def _ideal_config_default_eps() -> float:
    from spa_mj.controllers.ideal import IdealConfig

    return IdealConfig().eps


def ideal_controller(scenario, eps: float):
    """The ideal controller on the scenario's nominal model, its c, this ``eps``, ``xd ≡ 0``.

    Built by :func:`spa_mj.run.assemble.make_controller` (the controller registry) on
    a copy of the scenario whose ``[controller]`` is
    ``spa_mj.controllers.ideal.IdealConfig(c, eps)``, with a zero-amplitude sine
    reference (so ``x = 0`` is the loop's equilibrium).
    """
    from spa_mj.run.assemble import make_controller
    from spa_mj.controllers.ideal import IdealConfig
    from spa_mj.model.signals import SineReference

    sc = scenario.replace(controller=IdealConfig(c=tuple(scenario.controller.c), eps=float(eps)))
    return make_controller(sc, SineReference(0.0, scenario.reference.frequency))


def closed_loop_ideal(scenario, eps: float | None = None) -> dict:
    """The CMD under the ideal controller (docs/equations.md §4), linearized by python-control.

    The loop is made autonomous by a reference of zero amplitude (``xd ≡ 0``), so
    ``x = 0`` is its equilibrium; the controller is :func:`ideal_controller`
    (nominal model of the scenario) and the plant is :func:`spa_mj.model.plant.dynamics`
    with the scenario's plant and backlash. The ``nlsys`` has one input, a torque
    ``w`` (N m) added on the drive, and output ``θ2``. With plant = nominal the
    output obeys ``s' = −s/ε`` and ``e0''' + c3 e0'' + c2 e0' + c1 e0 = s``, so the
    characteristic polynomial is ``(λ³ + c3 λ² + c2 λ + c1)(λ + 1/ε)``.

    The triple root of the paper's ``(λ + 3)³`` is ill-conditioned (a relative
    perturbation δ of the matrix moves it by about ``3 δ^(1/3)``), so the
    characteristic polynomial coefficients are compared as well as the poles.

    Parameters
    ----------
    scenario : Scenario
    eps : float, optional
        ``ε`` (s); default :func:`ideal_eps`.

    Returns
    -------
    dict
        ``eps`` (s), ``eps_source``, ``A``, ``B``, ``poles``, ``poles_raw``,
        ``expected_poles`` (Hurwitz roots and ``−1/ε``), ``max_pole_error``
        (1/s, after best matching), ``charpoly``, ``expected_charpoly``,
        ``max_rel_charpoly_error``, ``nominal_equals_plant``.
    """
    from spa_mj.controllers.base import EMPTY

    e, source = ideal_eps(scenario, eps)
    ctrl = ideal_controller(scenario, e)
    plant = scenario.plant.model
    p, b = plant.params, plant.backlash

    def upd(t, x, u, params):
        return _plant.dynamics(p, x, ctrl.u(t, x, EMPTY) + float(u[0]), backlash=b)

    def out(t, x, u, params):
        return np.array([x[0]])

    nl = control.nlsys(upd, out, inputs=["w"], states=list(STATE_NAMES), outputs=["theta2"], name="cmd_ideal_loop")
    lin = control.linearize(nl, np.zeros(4), [0.0])
    A = np.asarray(lin.A)
    poly = np.real(np.poly(A))
    raw = np.linalg.eigvals(A)
    poles = refine_multiple_roots(raw, poly)
    hpoly = _charpoly(scenario.controller.c)
    expected = np.concatenate([hurwitz_roots(scenario.controller.c), [-1.0 / e]])
    expected_poly = np.polymul(hpoly, [1.0, 1.0 / e])
    return {
        "eps": e,
        "eps_source": source,
        "A": mat(A),
        "B": mat(lin.B),
        "poles": pairs(poles),
        "poles_raw": pairs(raw),
        "expected_poles": pairs(expected),
        "max_pole_error": match_poles(poles, expected),
        "charpoly": [float(v) for v in poly],
        "expected_charpoly": [float(v) for v in expected_poly],
        "max_rel_charpoly_error": float(np.max(np.abs(poly - expected_poly) / np.abs(expected_poly))),
        "nominal_equals_plant": scenario.nominal == p,
    }


# ------------------------------------------------------------------ caveats


def caveats(scenario) -> list[str]:
    """What the linearization means when the scenario is not the linear CMD.

    One sentence each for backlash (the dead band uncouples the linearization
    at ``z = 0``), Coulomb friction (MuJoCo differences the stick regime) and a
    nominal model that differs from the plant (the ideal loop's expected poles
    assume plant = nominal). Empty for the paper's plant.
    """
    pl = scenario.plant.model
    out = []
    if pl.backlash > 0:
        out.append(
            f"backlash = {pl.backlash:g} rad: at z = 0 the spring sits inside the dead band, so the "
            "python_control and mujoco linearizations there have no spring coupling (k -> 0: two free "
            "inertias); the analytic route is the backlash-free closed form. Neither is the plant's "
            "behaviour outside the band (|z| > b/2), where the slope is k again. The transitionFD "
            "comparison and the ideal closed loop at x = 0 (no input path to theta2 there) are "
            "likewise the in-band, uncoupled linearization, not the Hurwitz design."
        )
    if pl.has_friction:
        out.append(
            f"Coulomb friction (drive {pl.drive_friction:g} N m, load {pl.load_friction:g} N m): at rest "
            "the mujoco finite differences see the stick regime (the friction constraint holds the shaft, "
            "softened by solref/solimp), not the sliding plant; the analytic and python_control routes "
            "(and the ideal closed loop) have no friction model, so their mismatch with mujoco is the "
            "friction constraint, not an error."
        )
    if scenario.nominal != pl.params:
        out.append(
            "the controller's nominal model differs from the plant: the ideal closed loop's poles are not "
            "exactly the Hurwitz roots and -1/eps (expected_poles assume plant = nominal)."
        )
    return out
