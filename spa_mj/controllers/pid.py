"""PID on the load-angle error with a filtered derivative, CONTROL.md §7."""

from __future__ import annotations

import numpy as np

from .base import Controller

__all__ = ["PIDController", "DEFAULT_GAINS"]

#: Default (kp N m/rad, ki N m/(rad s), kd N m s/rad, tau_d s); see README.
DEFAULT_GAINS = (2.0, 1.0, 0.05, 0.002)


class PIDController(Controller):
    """``u = -(kp e0 + ki ∫e0 dt + kd ė0_f)`` with ``e0 = x1 - xd``.

    The derivative is filtered with time constant ``tau_d``: the state
    ``ζ`` obeys ``ζ' = (e0 - ζ)/tau_d`` and ``ė0_f = (e0 - ζ)/tau_d``,
    i.e. ``kd s/(tau_d s + 1)`` on ``e0``. The controller state is
    ``z = [∫e0 dt, ζ]``; neither is adaptive. ``ζ(0) = e0(0)`` so that the
    derivative starts at zero (no kick).

    Parameters
    ----------
    surface : ErrorSurface
        Supplies the reference (and ``s`` for the record).
    kp, ki, kd, tau_d : float
        Gains and filter time constant (``tau_d`` > 0).
    e0_initial : float
        ``e0(0)`` to start the filter at.
    """

    name = "pid"
    n_z = 2
    n_adaptive = 0

    def __init__(self, surface, kp, ki, kd, tau_d, e0_initial=0.0):
        super().__init__(surface)
        self.kp, self.ki, self.kd, self.tau_d = (float(v) for v in (kp, ki, kd, tau_d))
        self.e0_initial = float(e0_initial)

    def initial_state(self):
        return np.array([0.0, self.e0_initial])

    def evaluate(self, t, x, z):
        e0 = float(x[0]) - self.surface.reference.derivatives(t)[0]
        integ, zeta = float(z[0]), float(z[1])
        de = (e0 - zeta) / self.tau_d
        u = -(self.kp * e0 + self.ki * integ + self.kd * de)
        return u, np.array([e0, de])
