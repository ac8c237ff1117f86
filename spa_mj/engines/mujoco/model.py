"""The MuJoCo model of the drive: models/cmd.xml with the plant and sim settings applied.

:func:`build_spec` reads cmd.xml (the resource package ``spa_mj.models``,
through :mod:`importlib.resources`, so that it works from a checkout and
from an installed wheel alike) and applies, by ``mujoco.MjSpec`` edits:

* the plant (:class:`~spa_mj.model.plant.Plant`): inertias, viscous damping, the
  gear ratio ``gr`` as the tendon coefficient ``1/gr`` on the drive, the
  spring ``k`` as the tendon stiffness, backlash as the tendon dead band
  ``springlength = [-b/2, b/2]``, Coulomb friction as joint
  ``frictionloss`` with tight stiction settings; the torque limit
  ``plant.torque_limit`` as the motor's ``forcerange = [-limit, limit]``
  (``forcelimited``): the bias callback returns the commanded torque and
  MuJoCo clips the actuator force where it applies it, on both callback
  paths alike;
* the sim settings (:class:`~spa_mj.scenario.SimConfig`): ``timestep`` and
  ``integrator``;
* the activation dimension ``n_act`` of the ``motor`` actuator (the
  controller state lives in ``act`` in continuous mode; ``n_act = 0`` makes
  the motor ``dyntype none``) and the joint the ``disturbance`` actuator
  acts on.

The physics runs on cmd.xml without its visual elements (:func:`physics_text`:
no geom, mocap body, light, camera, texture, material or ``<visual>``): every
geom of cmd.xml is massless and contact-free, so they change no number
(tests/test_render.py checks the bits), but MuJoCo computes their poses at
every stage: RK4 steps the full model in 11.9 µs and the physics alone in
4.7 µs (docs/engines.md, "The model: two joints and a tendon"). Rendering
builds the full model (``visuals=True``).

Compiled without callbacks installed, the two user actuators produce no
force and ``act_dot = 0`` (MuJoCo's behaviour for user dynamics/bias without
a callback): the compiled model is then the passive drive of
docs/equations.md §1.

State order
-----------
MuJoCo's order is the joint order of cmd.xml: ``qpos = [θ1, θ2]`` (drive,
load), ``qvel = [θ1', θ2']``. The paper's state is ``x = [θ2, θ2', θ1, θ1']``
(docs/equations.md §1), so::

    x = [qpos[load], qvel[load], qpos[drive], qvel[drive]]

with the addresses taken from the compiled model by joint name
(:func:`paper_indices`); :func:`state_from_data` and :func:`set_state` convert.

This module never builds a controller or reads a scenario: the caller
passes the plant, the sim settings and ``n_act``.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from importlib import resources

import mujoco
import numpy as np

from spa_mj.engines.support import EngineError

__all__ = [
    "MODEL_RESOURCE",
    "STICTION_TIMECONST_STEPS",
    "STICTION_SOLIMP",
    "INTEGRATORS",
    "stiction_solref",
    "model_text",
    "physics_text",
    "build_spec",
    "compile_model",
    "compile_spec",
    "paper_indices",
    "state_from_data",
    "set_state",
]

#: ``(package, file)`` of the MJCF model: ``models/cmd.xml`` of the repository,
#: installed as the resource package ``spa_mj.models``.
MODEL_RESOURCE = ("spa_mj.models", "cmd.xml")

#: Tight stiction for joint frictionloss. Impedance at MuJoCo's maximum (0.9999);
#: the friction constraint's time constant is ``STICTION_TIMECONST_STEPS``
#: timesteps, the smallest MuJoCo accepts (its refsafe clamps it to 2 h).
#: Measured: below the breakaway torque the drive creeps at a speed proportional
#: to the time constant, 1.9e-6 rad/s at 2e-4 s, 1.9e-7 rad/s at 2e-5 s = 2 h for
#: h = 1e-5 and 0.8 of the breakaway torque.
STICTION_TIMECONST_STEPS = 2.0
STICTION_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)

#: ``sim.integrator`` -> MuJoCo enum.
INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}


def stiction_solref(timestep: float) -> tuple[float, float]:
    """``solreffriction`` for a timestep ``h`` (s): ``(2 h, 1)``, critically damped."""
    return (STICTION_TIMECONST_STEPS * float(timestep), 1.0)


def model_text() -> str:
    """The MJCF text of cmd.xml, read from the installed resource package ``spa_mj.models``."""
    package, name = MODEL_RESOURCE
    return resources.files(package).joinpath(name).read_text(encoding="utf-8")


#: MJCF elements that only draw: removed by :func:`physics_text` (and a body with ``mocap="true"``).
VISUAL_TAGS = ("geom", "light", "camera", "visual", "asset")


@functools.lru_cache(maxsize=1)
def _physics_of(text: str) -> str:
    root = ET.fromstring(text)

    def strip(parent):
        for child in list(parent):
            if child.tag in VISUAL_TAGS or (child.tag == "body" and child.get("mocap") == "true"):
                parent.remove(child)
            else:
                strip(child)

    strip(root)
    return ET.tostring(root, encoding="unicode")


def physics_text() -> str:
    """:func:`model_text` without the elements that only draw (:data:`VISUAL_TAGS`, mocap bodies)."""
    return _physics_of(model_text())


def build_spec(plant, sim, n_act: int = 0, disturbance_on: str = "drive", *,
               visuals: bool = False) -> mujoco.MjSpec:
    """cmd.xml with the plant and the sim settings applied by MjSpec edits.

    Parameters
    ----------
    plant : Plant
        The simulated drive: ``plant.params`` (Jd, Jl in kg m², c11, c12 in
        N m s/rad, gr, k in N m/rad), ``plant.backlash`` (rad),
        ``plant.drive_friction`` / ``plant.load_friction`` (N m).
    sim : SimConfig
        ``sim.timestep`` (s) and ``sim.integrator`` (a key of :data:`INTEGRATORS`).
    n_act : int
        ``actdim`` of the ``motor`` actuator: the controller's state dimension
        in continuous mode; 0 (sampled mode, a stateless controller, or the
        passive model) makes the motor ``dyntype none`` (bias callback only).
    disturbance_on : {"drive", "load"}
        The joint the ``disturbance`` actuator acts on.
    visuals : bool
        Keep the elements that only draw (for rendering); by default the
        model is :func:`physics_text`, the same dynamics at 40 % of the cost (RK4).

    Raises
    ------
    EngineError
        cmd.xml does not have the tendon ``shaft`` wrapping drive and load.
    """
    p = plant.params
    spec = mujoco.MjSpec.from_string(model_text() if visuals else physics_text())

    for name, J, c, fr in (
        ("drive", p.Jd, p.c11, plant.drive_friction),
        ("load", p.Jl, p.c12, plant.load_friction),
    ):
        body = spec.body(name)
        body.explicitinertial = True
        body.mass = 1.0
        body.ipos = [0.0, 0.0, 0.0]
        body.inertia = [J, J, J]  # hinge about z: only the zz entry matters
        jnt = spec.joint(name)
        jnt.damping = [c, 0.0, 0.0]
        jnt.armature = 0.0
        jnt.frictionloss = float(fr)
        if fr > 0.0:
            jnt.solref_friction = list(stiction_solref(sim.timestep))
            jnt.solimp_friction = list(STICTION_SOLIMP)

    # The gear and the spring: fixed tendon L = θ1/gr - θ2 (coefficients 1/gr on
    # the drive, -1 on the load), stiffness k, dead band [-b/2, b/2]. MjsWrap
    # coefficients are read-only, so the tendon is rebuilt with the same name.
    old = spec.tendon("shaft")
    if [w.target.name for w in _tendon_wraps(old)] != ["drive", "load"]:
        raise EngineError("models/cmd.xml: tendon 'shaft' must wrap the joints drive, load")
    spec.delete(old)
    half = 0.5 * plant.backlash
    shaft = spec.add_tendon(name="shaft", stiffness=[p.k, 0.0, 0.0], springlength=[-half, half])
    shaft.wrap_joint("drive", 1.0 / p.gr)
    shaft.wrap_joint("load", -1.0)

    n = int(n_act)
    motor = spec.actuator("motor")
    if n > 0:
        motor.dyntype = mujoco.mjtDyn.mjDYN_USER
        motor.actdim = n
    else:
        motor.dyntype = mujoco.mjtDyn.mjDYN_NONE
        motor.actdim = 0
    limit = float(plant.torque_limit)
    if limit > 0.0:  # MuJoCo clips the actuator force (the bias callback's commanded torque) to this range
        motor.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        motor.forcerange = [-limit, limit]
    spec.actuator("disturbance").target = disturbance_on

    spec.option.timestep = float(sim.timestep)
    spec.option.integrator = INTEGRATORS[sim.integrator]
    return spec


def _tendon_wraps(tendon):
    return [w for w in tendon.path if w.type == mujoco.mjtWrap.mjWRAP_JOINT]


def compile_model(plant, sim, n_act: int = 0, disturbance_on: str = "drive") -> mujoco.MjModel:
    """Compile :func:`build_spec` (same arguments).

    No Python MuJoCo callback may be installed while compiling (compilation
    runs the control callback once): compile before
    :func:`~spa_mj.engines.mujoco.callbacks.callbacks` installs them, or
    inside its ``build``.

    Raises
    ------
    EngineError
        MuJoCo refuses the model (:func:`compile_spec`).
    """
    return compile_spec(build_spec(plant, sim, n_act, disturbance_on))


def compile_spec(spec: mujoco.MjSpec) -> mujoco.MjModel:
    """``spec.compile()``; MuJoCo's refusal (e.g. an inertia below its ``mjMINVAL``) is an EngineError.

    Raises
    ------
    EngineError
        One line: MuJoCo's first error line.
    """
    try:
        return spec.compile()
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise EngineError(f"MuJoCo refused the model built from models/cmd.xml: {first}") from None


def paper_indices(m: mujoco.MjModel) -> tuple[int, int, int, int]:
    """``(qpos_load, qvel_load, qpos_drive, qvel_drive)``: the addresses of ``x1..x4``."""
    jl, jd = m.joint("load"), m.joint("drive")
    return int(jl.qposadr[0]), int(jl.dofadr[0]), int(jd.qposadr[0]), int(jd.dofadr[0])


def state_from_data(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """The paper's ``x = [θ2, θ2', θ1, θ1']`` (rad, rad/s) from MuJoCo's ``qpos``, ``qvel``."""
    ql, vl, qd, vd = paper_indices(m)
    return np.array([d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd]])


def set_state(m: mujoco.MjModel, d: mujoco.MjData, x) -> None:
    """Write the paper's ``x`` into ``qpos``, ``qvel`` (call ``mj_forward`` after if needed)."""
    ql, vl, qd, vd = paper_indices(m)
    d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd] = (float(v) for v in x)
