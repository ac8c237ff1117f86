"""The drive's picture: models/cmd.xml's visual parts posed from the paper's state.

The two bodies with joints (the drive and the load) take the recorded angles
through :func:`spa_mj.engines.mujoco.model.set_state` (``x = [θ2, θ2', θ1,
θ1']``, rad, rad/s). The visual-only mocap bodies of cmd.xml (no joint, no
mass) are posed from them by the drive's kinematics (:class:`Poser`):

* the gear stage: a planetary gear, sun on the drive, ring fixed, the carrier
  its output at ``θ1/gr`` (drawn with ratio 4's proportions), the planets
  rolling on the ring;
* the claw coupling of the backlash ``b``: the spring's lower end sits at
  ``φs = θ2 + dz``, with ``z = θ1/gr - θ2`` and the dead-band twist
  ``dz = sign(z) max(|z| - b/2, 0)``; the carrier's dog moves inside the jaws'
  slot by the gap ``θ1/gr - φs`` (in ``[-b/2, b/2]``), drawn magnified so that
  the whole play spans :data:`GAP_DRAWN` rad each way; a jaw the dog presses on
  turns red. Without backlash the jaws close on the dog;
* the torsion bar (the spring ``k``) between ``φs`` and ``θ2``: fins at angles
  interpolated along it, and its colour by the twist ``dz`` (red for positive,
  violet for negative, full at :data:`TWIST_FULL` rad).

Nothing here needs a GL context: :mod:`spa_mj.view.render` draws the posed model.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

__all__ = ["GAP_DRAWN", "TWIST_FULL", "CAMERA", "visual_model", "Poser", "pose"]

GAP_DRAWN = 0.3
"""Drawn free play of the claw coupling (rad, each way): the dog's offset in the slot is the gap
``θ1/gr - φs`` scaled so that ``b/2`` of real gap is drawn as this angle."""
TWIST_FULL = 0.1
"""Torsion-bar twist (rad) at which its colour is fully red (positive) or violet (negative)."""
CAMERA = "side"
"""The fixed camera of cmd.xml the frames are rendered from."""

_SHAFT_RGBA = np.array([0.6, 0.6, 0.62, 1.0])
_PLUS_RGBA = np.array([0.9, 0.15, 0.1, 1.0])
_MINUS_RGBA = np.array([0.55, 0.2, 0.85, 1.0])
_JAW_CONTACT_RGBA = np.array([0.9, 0.15, 0.1, 1.0])


def visual_model(plant, width: int = 640, height: int = 480):
    """cmd.xml built for ``plant`` (:func:`~spa_mj.engines.mujoco.model.build_spec`) for rendering.

    The coupling's jaws are placed for the plant's backlash (closed on the dog
    without it) and the offscreen buffer is sized ``width`` x ``height``.

    Returns
    -------
    mujoco.MjModel

    Raises
    ------
    spa_mj.engines.EngineError
        MuJoCo refuses the model for this plant.
    """
    from spa_mj.engines.mujoco.model import build_spec, compile_spec

    spec = build_spec(plant, SimpleNamespace(timestep=1e-3, integrator="RK4"), visuals=True)
    dog = spec.geom("dog")
    r, half_r, half_w = float(dog.pos[0]), float(dog.size[0]), float(dog.size[1])
    closed = 2.0 * math.atan(half_w / (r - half_r))  # jaw angle touching the dog at its inner corners
    angle = closed + (GAP_DRAWN if plant.backlash > 0.0 else 0.0)
    for name, sign in (("jaw_plus", 1.0), ("jaw_minus", -1.0)):
        g = spec.geom(name)
        a = sign * angle
        g.pos = [r * math.cos(a), r * math.sin(a), 0.0]
        g.quat = [math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)]
    spec.visual.global_.offwidth = max(int(width), 640)
    spec.visual.global_.offheight = max(int(height), 480)
    return compile_spec(spec)


def _zquat(a: float) -> np.ndarray:
    return np.array([math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)])


class Poser:
    """Addresses of the visual bodies of a compiled cmd.xml, and their pose from a state.

    Parameters
    ----------
    m : mujoco.MjModel
        A :func:`visual_model` (its ``geom_rgba`` of the torsion bar and the
        jaws is rewritten on every :meth:`apply`).
    gr : float
        Gear ratio (drive angle over carrier angle).
    backlash : float
        Total dead-band width ``b`` of the spring deflection (rad).
    """

    def __init__(self, m, gr: float, backlash: float):
        import mujoco

        self.m, self.gr, self.half = m, float(gr), 0.5 * float(backlash)

        def mocap(name):
            return int(m.body_mocapid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)])

        def geom(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        self.carrier, self.dog, self.end = mocap("carrier"), mocap("dog"), mocap("spring_end")
        self.planets = [mocap(f"planet{p}") for p in range(3)]
        self.planet_pos0 = [self._body_pos(f"planet{p}") for p in range(3)]
        sun, wheel = m.geom_size[geom("sun")][0], m.geom_size[geom("planet0_wheel")][0]
        self.sun_over_planet = float(sun / wheel)
        self.twist = []
        i = 0
        while mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"twist{i}") >= 0:
            self.twist.append((mocap(f"twist{i}"), self._body_pos(f"twist{i}")[2]))
            i += 1
        bar = geom("torsion_bar")
        zc, hz = float(m.geom_pos[bar][2]), float(m.geom_size[bar][1])
        self.bar, self.bar_lo, self.bar_hi = bar, zc - hz, zc + hz
        self.jaw_plus, self.jaw_minus = geom("jaw_plus"), geom("jaw_minus")
        self.jaw_rgba = np.array(m.geom_rgba[self.jaw_plus])

    def _body_pos(self, name: str) -> np.ndarray:
        return np.array(self.m.body(name).pos)

    def angles(self, x) -> dict:
        """The drive's angles (rad) for the paper's state ``x``: see the module docstring."""
        th2, th1 = float(x[0]), float(x[2])
        carrier = th1 / self.gr
        z = carrier - th2
        dz = math.copysign(max(abs(z) - self.half, 0.0), z)
        end = th2 + dz
        gap = carrier - end
        drawn = GAP_DRAWN * max(-1.0, min(1.0, gap / self.half)) if self.half > 0.0 else 0.0
        return {"theta1": th1, "theta2": th2, "carrier": carrier, "twist": dz, "spring_end": end,
                "gap": gap, "dog": end + drawn, "contact": abs(z) >= self.half and z != 0.0}

    def apply(self, d, x) -> dict:
        """Write ``x`` into ``qpos``/``qvel`` and pose the mocap bodies and colours (then ``mj_forward``)."""
        import mujoco

        from spa_mj.engines.mujoco.model import set_state

        m = self.m
        a = self.angles(x)
        set_state(m, d, x)
        c, th1 = a["carrier"], a["theta1"]
        for k, p0 in zip(self.planets, self.planet_pos0):
            beta = math.atan2(p0[1], p0[0])
            r = math.hypot(p0[0], p0[1])
            d.mocap_pos[k] = [r * math.cos(beta + c), r * math.sin(beta + c), p0[2]]
            # rolling on the fixed ring: spin c - (θ1 - c) S/P, meshing phase 2β for S = P
            d.mocap_quat[k] = _zquat(2.0 * beta + c - (th1 - c) * self.sun_over_planet)
        d.mocap_quat[self.carrier] = _zquat(c)
        d.mocap_quat[self.end] = _zquat(a["spring_end"])
        d.mocap_quat[self.dog] = _zquat(a["dog"])
        span = self.bar_hi - self.bar_lo
        for k, z in self.twist:
            s = min(1.0, max(0.0, (z - self.bar_lo) / span))
            d.mocap_quat[k] = _zquat(a["spring_end"] + (a["theta2"] - a["spring_end"]) * s)
        w = min(1.0, abs(a["twist"]) / TWIST_FULL)
        tip = _PLUS_RGBA if a["twist"] >= 0.0 else _MINUS_RGBA
        m.geom_rgba[self.bar] = (1.0 - w) * _SHAFT_RGBA + w * tip
        m.geom_rgba[self.jaw_plus] = _JAW_CONTACT_RGBA if a["contact"] and a["gap"] > 0 else self.jaw_rgba
        m.geom_rgba[self.jaw_minus] = _JAW_CONTACT_RGBA if a["contact"] and a["gap"] < 0 else self.jaw_rgba
        mujoco.mj_forward(m, d)
        return a


def pose(m, d, x, plant) -> dict:
    """Pose ``m``, ``d`` (a :func:`visual_model`) at the paper's state ``x``; returns the drive's angles (rad).

    Keys: ``theta1``, ``theta2``, ``carrier`` (``θ1/gr``), ``twist`` (``dz``),
    ``spring_end`` (``φs``), ``gap`` (``θ1/gr - φs``), ``dog`` (drawn), ``contact``.
    """
    return Poser(m, plant.params.gr, plant.backlash).apply(d, x)
