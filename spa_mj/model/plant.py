"""The analytic coupled motor drive (CMD), docs/equations.md §1 and §3.

Pure math: imports NumPy only, no engine and no ODE solver.

State, input and output follow the paper (docs/equations.md §1)::

    x = [x1, x2, x3, x4] = [theta2, theta2', theta1, theta1']   (rad, rad/s)
    u = Td                                                      (N m, drive torque)
    y = x1                                                      (rad, load angle)

The spring sits on the load side of the gear: its deflection is
``z = theta1/gr - theta2`` (rad) and its torque on the load is ``k z``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CMDParams",
    "PAPER",
    "Plant",
    "deadzone",
    "f2",
    "f3",
    "f4",
    "output_coefficients",
    "output_derivatives",
    "big_f",
    "dynamics",
    "state_matrices",
    "flat_reference",
    "torsional_frequency",
]


@dataclass(frozen=True)
class CMDParams:
    """Physical parameters of the two-mass drive (SI units).

    Parameters
    ----------
    Jd : float
        Drive inertia (total, reflected at the drive), kg m^2.
    Jl : float
        Load inertia (total, reflected at the load), kg m^2.
    c11 : float
        Drive viscous damping, N m s/rad.
    c12 : float
        Load viscous damping, N m s/rad.
    gr : float
        Gear ratio (drive turns per load turn), dimensionless.
    k : float
        Torsional spring on the load side, N m/rad.
    """

    Jd: float = 0.000425
    Jl: float = 0.3575
    c11: float = 0.004
    c12: float = 0.05
    gr: float = 4.0
    k: float = 8.45


#: The paper's parameter values (docs/equations.md §1).
PAPER = CMDParams()


@dataclass(frozen=True)
class Plant:
    """The complete simulated drive: the linear CMD plus the robustness additions.

    This is what an engine simulates; engines read it (never raw scenario
    sections). The controller's *nominal* model is a separate :class:`CMDParams`.

    Parameters
    ----------
    params : CMDParams
        Inertias, damping, gear ratio and spring (SI units).
    backlash : float
        Total dead-zone width of the spring deflection, rad (0: none).
    drive_friction, load_friction : float
        Coulomb friction torque on the drive and load shafts, N m (0: none).
    torque_limit : float
        The motor's torque limit, N m (0: unlimited): the drive applies
        ``clip(u, -torque_limit, torque_limit)`` of the commanded ``u``
        (:meth:`saturate`; docs/drive.md).
    """

    params: CMDParams = PAPER
    backlash: float = 0.0
    drive_friction: float = 0.0
    load_friction: float = 0.0
    torque_limit: float = 0.0

    @property
    def has_friction(self) -> bool:
        """True when either shaft has Coulomb friction."""
        return self.drive_friction > 0.0 or self.load_friction > 0.0

    @property
    def has_torque_limit(self) -> bool:
        """True when the motor saturates (``torque_limit > 0``)."""
        return self.torque_limit > 0.0

    def saturate(self, u: float) -> float:
        """The torque the motor applies for the commanded ``u`` (N m): ``u`` clipped to the limit.

        A NaN stays NaN (a divergence is reported, never hidden by the clip).
        """
        lim = self.torque_limit
        if lim > 0.0:
            if u > lim:
                return lim
            if u < -lim:
                return -lim
        return u


def deadzone(z: float, backlash: float) -> float:
    """Dead-zone map of total width ``backlash`` (rad), docs/equations.md §1.

    ``dz(z) = z - b/2`` for ``z > b/2``, ``z + b/2`` for ``z < -b/2`` and 0 in
    between. ``backlash = 0`` returns ``z`` unchanged.
    """
    half = 0.5 * backlash
    if z > half:
        return z - half
    if z < -half:
        return z + half
    return 0.0


def f2(p: CMDParams, x) -> float:
    """Drive acceleration ``x4'`` at ``u = 0``, ``d = 0``, rad/s^2 (docs/equations.md §1)."""
    x1, _, x3, x4 = x
    return (-p.c11 * x4 - (p.k / p.gr**2) * x3 + (p.k / p.gr) * x1) / p.Jd


def f3(p: CMDParams) -> float:
    """Input gain of the drive, ``1/Jd`` in 1/(kg m^2)."""
    return 1.0 / p.Jd


def f4(p: CMDParams) -> float:
    """Input gain of ``y4``: ``k/(gr Jl Jd)``, rad/s^4 per N m (docs/equations.md §3).

    With the paper's values ``f4`` is about 1.39e4.
    """
    return p.k / (p.gr * p.Jl * p.Jd)


def output_coefficients(p: CMDParams) -> tuple[float, float, float]:
    """Return ``(a1, a2, a3) = (-k/Jl, -c12/Jl, k/(gr Jl))`` (docs/equations.md §3)."""
    return -p.k / p.Jl, -p.c12 / p.Jl, p.k / (p.gr * p.Jl)


def output_derivatives(p: CMDParams, x) -> tuple[float, float, float, float]:
    """Output ``y`` and its first three time derivatives from the state.

    Computed with the model ``p`` (the *nominal* model when used by a
    controller), docs/equations.md §3: ``y0 = x1``, ``y1 = x2``,
    ``y2 = a1 x1 + a2 x2 + a3 x3``, ``y3 = a1 x2 + a2 y2 + a3 x4``.

    Returns
    -------
    (y0, y1, y2, y3) : tuple of float
        rad, rad/s, rad/s^2, rad/s^3.
    """
    x1, x2, x3, x4 = x
    a1, a2, a3 = output_coefficients(p)
    y2 = a1 * x1 + a2 * x2 + a3 * x3
    y3 = a1 * x2 + a2 * y2 + a3 * x4
    return x1, x2, y2, y3


def big_f(p: CMDParams, x) -> float:
    """``F(x) = a1 y2 + a2 y3 + a3 f2(x)``: ``y''''`` at ``u = 0``, ``d = 0``, rad/s^4."""
    a1, a2, a3 = output_coefficients(p)
    _, _, y2, y3 = output_derivatives(p, x)
    return a1 * y2 + a2 * y3 + a3 * f2(p, x)


def dynamics(
    p: CMDParams,
    x,
    u: float,
    d_drive: float = 0.0,
    d_load: float = 0.0,
    backlash: float = 0.0,
) -> np.ndarray:
    """State derivative of the CMD, docs/equations.md §1 (frictionless).

    Parameters
    ----------
    p : CMDParams
        The physical parameters.
    x : array_like, shape (4,)
        ``[theta2, theta2', theta1, theta1']`` in rad and rad/s.
    u : float
        Drive torque ``Td``, N m.
    d_drive, d_load : float
        Disturbance torques on the drive and on the load shaft, N m.
    backlash : float
        Total dead-zone width of the spring deflection, rad (0: none).

    Returns
    -------
    ndarray, shape (4,)
    """
    x1, x2, x3, x4 = x
    z = x3 / p.gr - x1
    tau = p.k * (deadzone(z, backlash) if backlash > 0.0 else z)
    return np.array(
        [
            x2,
            (-p.c12 * x2 + tau + d_load) / p.Jl,
            x4,
            (u - p.c11 * x4 - tau / p.gr + d_drive) / p.Jd,
        ]
    )


def state_matrices(p: CMDParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linear state-space matrices ``(A, B, C, D)`` of docs/equations.md §1.

    The model is linear without friction and backlash, so these are exact.
    """
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-p.k / p.Jl, -p.c12 / p.Jl, p.k / (p.gr * p.Jl), 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [p.k / (p.gr * p.Jd), 0.0, -p.k / (p.gr**2 * p.Jd), -p.c11 / p.Jd],
        ]
    )
    B = np.array([[0.0], [0.0], [0.0], [1.0 / p.Jd]])
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    D = np.zeros((1, 1))
    return A, B, C, D


def flat_reference(p: CMDParams, yd) -> tuple[np.ndarray, float]:
    """Reference state and feed-forward torque from the flat output (docs/equations.md §7).

    The CMD is flat in ``y = theta2``: given ``yd = (xd, xd', xd'', xd''', xd'''')``
    the model ``p`` gives the state and input that produce exactly that output::

        theta2 = xd
        theta1 = gr (xd + (Jl xd'' + c12 xd') / k)        (and its derivatives)
        Td_ff  = Jd theta1'' + c11 theta1' + (k/gr) (theta1/gr - theta2)

    Parameters
    ----------
    p : CMDParams
    yd : sequence of 5 floats
        ``xd`` and its first four derivatives (rad, rad/s, ...).

    Returns
    -------
    x_ref : ndarray, shape (4,)
    u_ff : float
        N m.
    """
    r0, r1, r2, r3, r4 = yd
    th1 = p.gr * (r0 + (p.Jl * r2 + p.c12 * r1) / p.k)
    th1d = p.gr * (r1 + (p.Jl * r3 + p.c12 * r2) / p.k)
    th1dd = p.gr * (r2 + (p.Jl * r4 + p.c12 * r3) / p.k)
    u_ff = p.Jd * th1dd + p.c11 * th1d + (p.k / p.gr) * (th1 / p.gr - r0)
    return np.array([r0, r1, th1, th1d]), float(u_ff)


def torsional_frequency(p: CMDParams) -> float:
    """Undamped torsional natural frequency ``sqrt(k (1/Jl + 1/(gr^2 Jd)))``, rad/s."""
    return math.sqrt(p.k * (1.0 / p.Jl + 1.0 / (p.gr**2 * p.Jd)))
