"""The scenario's sections as dataclasses; every key is declared on its field.

``[plant]``, ``[reference]`` and ``[sim]`` are defined here, ``[sensor]`` in
:mod:`spa_mj.model.sensors`; ``[controller]``
and ``[disturbance]`` hold the config of their ``kind``, defined next to the
controller or signal (:data:`spa_mj.controllers.CONTROLLERS`,
:data:`spa_mj.model.signals.DISTURBANCES`). ``[nominal]`` takes the six CMD keys of
``[plant]``, each defaulting to ``[plant]``'s value.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from spa_mj.controllers import CONTROLLERS, ControllerConfig
from spa_mj.model.plant import PAPER, CMDParams, Plant
from spa_mj.infra.schema import Boolean, Choice, Either, Integer, ListOf, Real, Section, key, to_plain
from spa_mj.model.sensors import SensorConfig
from spa_mj.model.signals import AMPLITUDE_BOUND, DISTURBANCES, FREQUENCY_BOUND, DisturbanceConfig, SineReference
from spa_mj.scenario.limits import LIMITS

__all__ = [
    "PARAM_NAMES",
    "PlantConfig",
    "ReferenceConfig",
    "SimConfig",
    "tracking_bound",
    "Scenario",
    "SECTIONS",
    "PARAM_BOUNDS",
]

#: The linear CMD parameters, the keys ``[nominal]`` shares with ``[plant]``.
PARAM_NAMES = ("Jd", "Jl", "c11", "c12", "gr", "k")
#: Range of every CMD parameter (SI units): the model stays finite and invertible.
PARAM_BOUNDS = (1e-9, 1e9)

_PARAM = Real(*PARAM_BOUNDS)


@dataclass(frozen=True)
class PlantConfig(Section):
    """``[plant]``: the physical CMD (what is simulated). SI units, radians."""

    section = "plant"

    Jd: float = key(PAPER.Jd, _PARAM, unit="kg m^2", doc="drive inertia (total, reflected at the drive)")
    Jl: float = key(PAPER.Jl, _PARAM, unit="kg m^2", doc="load inertia (total, reflected at the load)")
    c11: float = key(PAPER.c11, _PARAM, unit="N m s/rad", doc="drive viscous damping")
    c12: float = key(PAPER.c12, _PARAM, unit="N m s/rad", doc="load viscous damping")
    gr: float = key(PAPER.gr, _PARAM, unit="1", doc="gear ratio (drive turns per load turn)")
    k: float = key(PAPER.k, _PARAM, unit="N m/rad", doc="torsional spring on the load side of the gear")
    drive_friction: float = key(0.0, Real(0.0, 1e9), unit="N m", doc="Coulomb friction torque on the drive shaft")
    load_friction: float = key(0.0, Real(0.0, 1e9), unit="N m", doc="Coulomb friction torque on the load shaft")
    backlash: float = key(0.0, Real(0.0, 1e3), unit="rad", doc="total dead-zone width of the spring deflection")
    torque_limit: float = key(
        0.0, Real(0.0, 1e9), unit="N m",
        doc="motor torque limit: the plant receives the commanded torque clipped to ±torque_limit "
            "(0: unlimited; docs/drive.md)",
    )

    @property
    def params(self) -> CMDParams:
        """The linear part as :class:`~spa_mj.model.plant.CMDParams`."""
        return CMDParams(**{n: getattr(self, n) for n in PARAM_NAMES})

    @property
    def model(self) -> Plant:
        """The complete simulated plant (linear part, backlash, friction)."""
        return Plant(self.params, self.backlash, self.drive_friction, self.load_friction, self.torque_limit)


@dataclass(frozen=True)
class ReferenceConfig(Section):
    """``[reference]``: the desired load angle ``xd = amplitude sin(frequency t)``."""

    section = "reference"

    kind: str = key("sine", Choice("sine"), doc="shape of xd(t)")
    amplitude: float = key(1.0, Real(-AMPLITUDE_BOUND, AMPLITUDE_BOUND), unit="rad", doc="amplitude of xd")
    frequency: float = key(1.0, Real(0.0, FREQUENCY_BOUND), unit="rad/s", doc="angular frequency of xd")

    def signal(self) -> SineReference:
        """The reference as a signal object."""
        return SineReference(self.amplitude, self.frequency)


_T = LIMITS["t_final"]


@dataclass(frozen=True)
class SimConfig(Section):
    """``[sim]``: horizon, record grid, initial state and engine settings."""

    section = "sim"

    engine: str = key("analytic", Choice("analytic", "mujoco"),
                      doc='"analytic" (SciPy ODE of docs/equations.md §1) or "mujoco" (the MJCF model)')
    t_final: float = key(20.0, Real(0.0, _T, lo_open=True), unit="s", doc="length of the run")
    x0: tuple[float, float, float, float] = key(
        (0.5, 0.0, 0.0, 0.0), ListOf(Real(-1e6, 1e6), n=4), unit="rad, rad/s, rad, rad/s",
        doc="initial state [θ2, θ2', θ1, θ1']",
    )
    record_dt: float = key(0.001, Real(0.0, _T, lo_open=True), unit="s",
                           doc="uniform record grid; must divide t_final into whole steps")
    t_steady: float = key(10.0, Real(0.0, _T), unit="s", doc="start of the steady-state metric window; < t_final")
    timestep: float = key(2e-5, Real(0.0, 1.0, lo_open=True), unit="s",
                          doc="MuJoCo physics step (default chosen by measurement: docs/engines.md, 'Defaults')")
    integrator: str = key("RK4", Choice("Euler", "implicitfast", "RK4"),
                          doc="MuJoCo integrator (RK4 by default: Euler at 1e-5 s is 65x off on stiff adaptive loops)")
    control_mode: str = key(
        "continuous", Choice("continuous", "sampled"),
        doc='"continuous" (u evaluated in every physics step) or "sampled" (zero-order hold, MuJoCo)',
    )
    control_period: float = key(0.001, Real(0.0, _T, lo_open=True), unit="s", doc="hold period of sampled control")
    method: str = key("Radau", Choice("Radau", "BDF", "LSODA"), doc="SciPy solver of the analytic engine")
    rtol: float = key(1e-8, Real(0.0, 1.0, lo_open=True, hi_open=True), unit="1",
                      doc="relative tolerance of the analytic engine")
    atol: float = key(1e-10, Real(1e-20, 1.0, hi_open=True), unit="state units",
                      doc="absolute tolerance of the analytic engine; >= 1e-20 (below about 1e-150 the "
                          "solver's squared error norm overflows)")
    divergence_bound: float = key(1e6, Real(0.0, 1e300, lo_open=True), unit="rad, rad/s",
                                  doc="a run whose max |x_i| exceeds this is declared diverged (both engines)")
    callbacks: str = key(
        "native", Choice("native", "python"),
        doc='MuJoCo: "native" (compiled numba callbacks; falls back to "python" with the reason recorded when '
            'a controller or disturbance has no compiled kernel) or "python" (the readable reference path)',
    )
    max_tracking_error: str | float = key(
        "auto", Either((str, Choice("auto")), ((int, float), Real(0.0, 1e9)), expected="'auto' or a number >= 0"),
        unit="rad",
        doc="a run whose |e| exceeds this at a grid time t >= t_steady ends lost_track (exit 1; the run goes on "
            "to t_final). \"auto\": |reference.amplitude| (an error as large as the reference itself tracks no "
            "better than standing still), or |x0[0]| for a zero reference; 0: not checked",
    )
    refine: str = key(
        "auto", Choice("auto", "off"),
        doc='MuJoCo: "auto" reruns at timestep/2, /4, ... when the numerical sentinel trips, the run ends '
            'lost_track or diverged, or a step check disagrees, until two successive steps agree '
            '(docs/engines.md); "off" reports the run as it is (unresolved when the sentinel tripped)',
    )
    max_refinements: int = key(11, Integer(0, 16), doc="most halvings of sim.timestep by sim.refine = \"auto\" (docs/engines.md: the stiffest loop of the a x gamma study of SPA's tuning space needs 10 to be quiet)")
    step_check: bool = key(
        False, Boolean(),
        doc="rerun at half the MuJoCo timestep (analytic: rtol and atol / 100) and report the relative change "
            "of the steady metrics as step_check in metrics.json",
    )


def tracking_bound(sc) -> float:
    """The ``sim.max_tracking_error`` a run is held to, rad (0: not checked).

    A number is taken as given; ``"auto"`` is ``|reference.amplitude|``, or
    ``|x0[0]|`` when the reference is zero (then 0 when both are zero).
    """
    v = sc.sim.max_tracking_error
    if v != "auto":
        return float(v)
    return abs(float(sc.reference.amplitude)) or abs(float(sc.sim.x0[0]))


def _table(cls: type, doc: str):
    return field(default_factory=cls, metadata={"table": cls, "doc": doc})


def _kinded(registry, base: type, kind: str, doc: str):
    return field(default_factory=lambda: registry.config(kind),
                 metadata={"registry": registry, "base": base, "doc": doc})


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario.

    ``nominal`` already holds ``[plant]``'s values where the file left them
    out; ``controller`` and ``disturbance`` are the configs of their kinds;
    ``source`` (the file it came from) does not take part in comparisons.
    """

    plant: PlantConfig = _table(PlantConfig, "the physical CMD (what is simulated)")
    nominal: CMDParams = field(
        default_factory=CMDParams,
        metadata={"nominal": PlantConfig, "doc": "what the controller believes; each key defaults to [plant]'s"},
    )
    reference: ReferenceConfig = _table(ReferenceConfig, "the desired load angle xd(t)")
    disturbance: DisturbanceConfig = _kinded(DISTURBANCES, DisturbanceConfig, "sine", "the torque disturbance d(t)")
    controller: ControllerConfig = _kinded(CONTROLLERS, ControllerConfig, "spa", "the controller")
    sensor: SensorConfig = _table(SensorConfig, "what the controller measures: encoders, noise, delay (docs/drive.md)")
    sim: SimConfig = _table(SimConfig, "horizon, record grid, initial state, engine settings")
    source: str = field(default="<defaults>", compare=False)

    def replace(self, **sections) -> "Scenario":
        """Return a copy with whole sections replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict in the file's layout (what :func:`~spa_mj.scenario.to_toml` writes)."""
        out: dict[str, Any] = {}
        for name in SECTIONS:
            v = getattr(self, name)
            out[name] = dataclasses.asdict(v) if name == "nominal" else to_plain(v)
        return out


#: Section name -> its field on :class:`Scenario` (file order).
SECTIONS = {f.name: f for f in dataclasses.fields(Scenario) if f.metadata}
