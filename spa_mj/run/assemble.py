"""Scenario -> plant, signals and controller objects (the first arrow of the data flow).

Both engines start from :func:`assemble`, so they run the very same objects.
The controller and the disturbance are built by the factory their ``kind``
registered (:data:`spa_mj.controllers.CONTROLLERS`,
:data:`spa_mj.model.signals.DISTURBANCES`); an unregistered kind raises.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spa_mj.controllers import CONTROLLERS, Controller
from spa_mj.model.plant import Plant
from spa_mj.scenario import Scenario, SimConfig, tracking_bound
from spa_mj.model.sensors import Sensor, make_sensor
from spa_mj.model.signals import DISTURBANCES, Disturbance, SineReference

__all__ = ["Assembly", "assemble", "make_reference", "make_disturbance", "make_controller", "make_sensor"]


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
        Initial state, rad and rad/s.
    sensor : Sensor
        What the controller measures (``[sensor]``; an ideal one by default):
        the engines evaluate ``controller`` on ``sensor``'s measurement of the
        true state (docs/drive.md).
    max_tracking_error : float
        The resolved ``sim.max_tracking_error``, rad (0: not checked;
        :func:`spa_mj.scenario.tracking_bound`).
    """

    scenario: Scenario
    plant: Plant
    sim: SimConfig
    reference: SineReference
    disturbance: Disturbance
    controller: Controller
    x0: np.ndarray
    sensor: Sensor = Sensor()
    max_tracking_error: float = 0.0


def make_reference(sc: Scenario) -> SineReference:
    """The ``[reference]`` signal."""
    return sc.reference.signal()


def make_disturbance(sc: Scenario) -> Disturbance:
    """The ``[disturbance]`` signal, built by its kind's registered factory.

    Raises
    ------
    spa_mj.infra.registry.UnknownKind
        ``disturbance.kind`` is not registered (a :class:`~spa_mj.infra.errors.ScenarioError`).
    """
    return DISTURBANCES.get(sc.disturbance.kind).factory(sc)


def make_controller(sc: Scenario, reference: SineReference | None = None) -> Controller:
    """The ``[controller]`` object (working on the *nominal* model), built by its kind's factory.

    Parameters
    ----------
    sc : Scenario
    reference : SineReference, optional
        The reference to track (default: ``sc``'s).

    Raises
    ------
    spa_mj.infra.registry.UnknownKind
        ``controller.kind`` is not registered (a :class:`~spa_mj.infra.errors.ScenarioError`).
    """
    factory = CONTROLLERS.get(sc.controller.kind).factory
    return factory(sc, reference if reference is not None else make_reference(sc))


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
        sensor=make_sensor(sc.sensor, sc.sim),
        max_tracking_error=tracking_bound(sc),
    )
