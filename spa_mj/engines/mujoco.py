"""The MuJoCo engine: models/cmd.xml with the controller in actuator callbacks.

Model building (public, also used by :mod:`spa_mj.linearize`)
------------------------------------------------------------
:func:`build_spec` loads models/cmd.xml and applies the scenario by
``mujoco.MjSpec`` edits: ``[plant]`` (inertias, damping, ``gr`` as the tendon
coefficient ``1/gr`` on the drive, ``k`` as the tendon stiffness, Coulomb
friction as joint ``frictionloss`` with tight stiction settings, backlash as the
tendon dead band ``springlength = [-b/2, b/2]``), ``[sim]`` (timestep,
integrator), the actuator's ``actdim`` (= ``controller.n_z``; ``dyntype none``
when the controller has no state or in sampled mode) and the shaft of the
disturbance actuator (``disturbance.on``). :func:`compile_model` compiles it.

Compiled without callbacks installed, the two user actuators produce no force
and ``act_dot = 0`` (MuJoCo's behaviour for user dynamics/bias without a
callback): the compiled model is then the passive CMD of CONTROL.md §1.

State order
-----------
MuJoCo's order is the joint order of cmd.xml: ``qpos = [θ1, θ2]`` (drive,
load), ``qvel = [θ1', θ2']``. The paper's state is ``x = [θ2, θ2', θ1, θ1']``
(CONTROL.md §1), so::

    x = [qpos[load], qvel[load], qpos[drive], qvel[drive]]

(addresses taken from the compiled model by joint name). :func:`state_from_data`
and :func:`set_state` convert; :func:`paper_indices` gives the addresses.
"""

from __future__ import annotations

import math
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import mujoco
import numpy as np

import spa_mj

from . import EngineError

__all__ = [
    "MODEL_PATH",
    "STICTION_SOLREF",
    "STICTION_SOLIMP",
    "INTEGRATORS",
    "CallbacksBusyError",
    "build_spec",
    "compile_model",
    "n_act_for",
    "paper_indices",
    "state_from_data",
    "set_state",
    "model_xml",
    "callbacks",
    "simulate",
]

#: models/cmd.xml of the repository.
MODEL_PATH = Path(spa_mj.__file__).resolve().parent.parent / "models" / "cmd.xml"

#: Tight stiction for joint frictionloss (shared notes, mujoco4.md: creep ~5e-8).
STICTION_SOLREF = (0.0002, 1.0)
STICTION_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)

#: ``[sim].integrator`` -> MuJoCo enum.
INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
}


class CallbacksBusyError(EngineError):
    """A MuJoCo run is already using the process-global callbacks."""


# ------------------------------------------------------------ model building


def n_act_for(scenario) -> int:
    """Activation dimension of the ``motor`` actuator for ``scenario``.

    ``controller.n_z`` in continuous mode (the controller state lives in
    ``act``), 0 in sampled mode (the state is updated at the control rate,
    outside MuJoCo's integrator).
    """
    if scenario.sim.control_mode == "sampled":
        return 0
    from ..assemble import make_controller

    return int(make_controller(scenario).n_z)


def build_spec(scenario, n_act: int | None = None) -> mujoco.MjSpec:
    """models/cmd.xml with ``[plant]`` and ``[sim]`` applied by MjSpec edits.

    Parameters
    ----------
    scenario : Scenario
    n_act : int, optional
        ``actdim`` of the ``motor`` actuator (default :func:`n_act_for`).
        0 makes it ``dyntype none`` (bias callback only).
    """
    p = scenario.plant
    sim = scenario.sim
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))

    for name, J, c, fr in (
        ("drive", p.Jd, p.c11, p.drive_friction),
        ("load", p.Jl, p.c12, p.load_friction),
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
            jnt.solref_friction = list(STICTION_SOLREF)
            jnt.solimp_friction = list(STICTION_SOLIMP)

    # The gear and the spring: fixed tendon L = θ1/gr - θ2 (coefficients 1/gr on
    # the drive, -1 on the load), stiffness k, dead band [-b/2, b/2]. MjsWrap
    # coefficients are read-only, so the tendon is rebuilt with the same name.
    old = spec.tendon("shaft")
    if [w.target.name for w in _tendon_wraps(old)] != ["drive", "load"]:
        raise EngineError("models/cmd.xml: tendon 'shaft' must wrap the joints drive, load")
    spec.delete(old)
    half = 0.5 * p.backlash
    shaft = spec.add_tendon(name="shaft", stiffness=[p.k, 0.0, 0.0], springlength=[-half, half])
    shaft.wrap_joint("drive", 1.0 / p.gr)
    shaft.wrap_joint("load", -1.0)

    n = n_act_for(scenario) if n_act is None else int(n_act)
    motor = spec.actuator("motor")
    if n > 0:
        motor.dyntype = mujoco.mjtDyn.mjDYN_USER
        motor.actdim = n
    else:
        motor.dyntype = mujoco.mjtDyn.mjDYN_NONE
        motor.actdim = 0
    spec.actuator("disturbance").target = scenario.disturbance.on

    spec.option.timestep = float(sim.timestep)
    spec.option.integrator = INTEGRATORS[sim.integrator]
    return spec


def _tendon_wraps(tendon):
    return [w for w in tendon.path if w.type == mujoco.mjtWrap.mjWRAP_JOINT]


def compile_model(scenario, n_act: int | None = None) -> mujoco.MjModel:
    """Compile :func:`build_spec` (no callbacks may be installed: see :func:`callbacks`)."""
    return build_spec(scenario, n_act).compile()


def model_xml(spec: mujoco.MjSpec) -> str:
    """The MJCF of a (compiled) spec: the exact physics of a run."""
    return spec.to_xml()


def paper_indices(m: mujoco.MjModel) -> tuple[int, int, int, int]:
    """``(qpos_load, qvel_load, qpos_drive, qvel_drive)`` addresses of ``x1..x4``."""
    jl, jd = m.joint("load"), m.joint("drive")
    return int(jl.qposadr[0]), int(jl.dofadr[0]), int(jd.qposadr[0]), int(jd.dofadr[0])


def state_from_data(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """The paper's ``x = [θ2, θ2', θ1, θ1']`` from MuJoCo's ``qpos``, ``qvel``."""
    ql, vl, qd, vd = paper_indices(m)
    return np.array([d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd]])


def set_state(m: mujoco.MjModel, d: mujoco.MjData, x) -> None:
    """Write the paper's ``x`` into ``qpos``, ``qvel`` (call ``mj_forward`` after if needed)."""
    ql, vl, qd, vd = paper_indices(m)
    d.qpos[ql], d.qvel[vl], d.qpos[qd], d.qvel[vd] = (float(v) for v in x)
