"""Scenario -> plant, signals and controller objects (the first arrow of the data flow).

Both engines start from :func:`assemble`, so they run the very same objects.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .controllers import (
    Controller,
    FullRBFController,
    IdealController,
    LQRController,
    PIDController,
    SPAController,
)
from .plant import Plant
from .rbf import RBFLayer, auto_input_scale
from .scenario import Scenario, SimConfig
from .signals import (
    Disturbance,
    NoDisturbance,
    NoiseDisturbance,
    SineDisturbance,
    SineReference,
    StepDisturbance,
)
from .surface import ErrorSurface

__all__ = ["Assembly", "assemble", "make_reference", "make_disturbance", "make_controller"]


@dataclass(frozen=True)
class Assembly:
    """Everything one closed-loop run needs, built from a :class:`Scenario`.

    Attributes
    ----------
    scenario : Scenario
    plant : Plant
        The complete simulated plant (linear parameters, backlash, friction).
    sim : SimConfig
        The run settings (engine, horizon, integrator, ...).
    reference : SineReference
    disturbance : Disturbance
    controller : Controller
    x0 : ndarray, shape (4,)
    """

    scenario: Scenario
    plant: Plant
    sim: SimConfig
    reference: SineReference
    disturbance: Disturbance
    controller: Controller
    x0: np.ndarray


def make_reference(sc: Scenario) -> SineReference:
    """The ``[reference]`` signal."""
    return SineReference(sc.reference.amplitude, sc.reference.frequency)


def make_disturbance(sc: Scenario) -> Disturbance:
    """The ``[disturbance]`` signal (noise covers ``[0, sim.t_final]``)."""
    d = sc.disturbance
    if d.kind == "none":
        return NoDisturbance(d.on)
    if d.kind == "sine":
        return SineDisturbance(d.amplitude, d.frequency, d.on)
    if d.kind == "step":
        return StepDisturbance(d.amplitude, d.t_start, d.on)
    return NoiseDisturbance(d.amplitude, d.dt, d.seed, sc.sim.t_final, d.on)


def input_scale(sc: Scenario, surface: ErrorSurface) -> np.ndarray:
    """The RBF input scaling σ of ``controller.rbf.input_scale`` (CONTROL.md §5)."""
    rbf = sc.controller.rbf
    if rbf.input_scale == "literal":
        return np.ones(7)
    if rbf.input_scale == "auto":
        x0 = np.asarray(sc.sim.x0, dtype=float)
        _, s0, v0, _ = surface.evaluate(0.0, x0)
        alpha0 = ErrorSurface.alpha(x0, s0, v0, sc.controller.eps)
        return auto_input_scale(alpha0, rbf.max_width)
    return np.asarray(rbf.input_scale, dtype=float)


def make_controller(sc: Scenario, reference: SineReference | None = None) -> Controller:
    """The ``[controller]`` object, working on the *nominal* model."""
    c = sc.controller
    reference = reference or make_reference(sc)
    surface = ErrorSurface(sc.nominal, c.c, reference)
    if c.kind in ("spa", "full_rbf"):
        layer = RBFLayer(c.rbf.centers, c.rbf.width, input_scale(sc, surface))
        if c.kind == "spa":
            return SPAController(surface, layer, c.eps, c.gamma, c.eta, c.a, c.phi0)
        return FullRBFController(surface, layer, c.eps, c.gamma, c.eta)
    if c.kind == "ideal":
        return IdealController(surface, c.eps)
    if c.kind == "lqr":
        return LQRController(surface, c.lqr_q, c.lqr_r)
    e00 = sc.sim.x0[0] - reference.derivatives(0.0)[0]
    return PIDController(surface, c.kp, c.ki, c.kd, c.tau_d, e0_initial=e00)


def assemble(sc: Scenario) -> Assembly:
    """Build the plant, signals and controller of a scenario."""
    ref = make_reference(sc)
    return Assembly(
        scenario=sc,
        plant=sc.plant.model,
        sim=sc.sim,
        reference=ref,
        disturbance=make_disturbance(sc),
        controller=make_controller(sc, ref),
        x0=np.asarray(sc.sim.x0, dtype=float),
    )
