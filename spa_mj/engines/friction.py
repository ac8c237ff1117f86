"""Coulomb friction with stick-slip for the analytic engine (docs/engines.md).

Each shaft with a friction level ``F > 0`` (``plant.load_friction`` on the
load θ2, ``plant.drive_friction`` on the drive θ1, N m) is in one of three
modes, held constant over a solver run so that the right-hand side stays
smooth there:

- slipping forward (``+1``) or backward (``-1``): the friction torque is
  ``-mode F``, its acceleration ``-mode F / J``;
- stuck (``0``): the shaft's velocity and acceleration are exactly 0. It
  stays stuck while the net torque of everything else on it (spring, motor,
  disturbance; the viscous term vanishes at rest) lies within ``[-F, F]``:
  the static level is the Coulomb level, as MuJoCo's ``frictionloss``.

The modes change at events found on the solver's dense output after every
accepted step (:meth:`StickSlip.check`): a slipping shaft whose velocity
reaches 0 sticks when ``|T| <= F``, else it slips on towards the sign of
``T``; a stuck shaft is released, towards the sign of ``T``, when ``|T|``
passes ``F``. The engine then restarts its solver from the event with the
new modes (:mod:`spa_mj.engines.analytic`). No smoothing: between events the
equations are exactly those of docs/equations.md §1 plus a constant torque.

The net torque ``T`` of a shaft is ``J`` times its frictionless acceleration,
read off the right-hand side (:meth:`StickSlip.apply`).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.optimize

__all__ = ["StickSlip", "friction_work_rate"]

#: Per shaft: (name, position index, velocity index, inertia attribute, friction attribute).
SHAFTS = (("load", 0, 1, "Jl", "load_friction"), ("drive", 2, 3, "Jd", "drive_friction"))

#: Interior samples of a step searched for a velocity back at 0 right after a release.
_SAMPLES = 32


def friction_work_rate(plant, x) -> np.ndarray:
    """Power dissipated by Coulomb friction ``F2 |θ2'| + F1 |θ1'|`` along states ``x`` (n, 4), W."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    return plant.load_friction * np.abs(x[:, 1]) + plant.drive_friction * np.abs(x[:, 3])


class StickSlip:
    """The friction modes of one analytic run and their events.

    Parameters
    ----------
    plant : Plant
        ``plant.load_friction``, ``plant.drive_friction`` (N m) and the
        inertias ``plant.params.Jl``, ``plant.params.Jd`` (kg m^2).

    Attributes
    ----------
    mode : list of int or None
        Per shaft of :data:`SHAFTS`: ``+1``, ``-1`` (slipping), ``0`` (stuck),
        None (no friction on that shaft, or not started).
    net : ndarray, shape (2,)
        The net non-friction torque on each shaft at the last right-hand-side
        evaluation, N m.
    events : int
        Mode changes so far (stick, release, reversal).
    evaluations : int
        Right-hand-side evaluations spent on the events (added to the run's
        ``steps``).
    """

    def __init__(self, plant):
        p = plant.params
        self.shafts = []
        for j, (name, ipos, ivel, jattr, fattr) in enumerate(SHAFTS):
            F = float(getattr(plant, fattr))
            if F > 0.0:
                self.shafts.append((j, ipos, ivel, float(getattr(p, jattr)), F))
        self.mode: list = [None, None]
        self.net = np.zeros(2)
        self.g = np.zeros(2)
        self.events = 0
        self.evaluations = 0

    # -------------------------------------------------------------- right-hand side

    def apply(self, out) -> None:
        """Add the friction of the current modes to the frictionless derivative ``out`` (in place).

        Records :attr:`net`. A stuck shaft gets zero velocity derivative and
        zero acceleration; a slipping one ``-mode F / J``.
        """
        for j, ipos, ivel, J, F in self.shafts:
            self.net[j] = J * out[ivel]
            m = self.mode[j]
            if m == 0:  # a non-finite torque stays visible: the engine's check ends the run
                out[ipos] = 0.0
                out[ivel] = 0.0 if math.isfinite(out[ivel]) else math.nan
            elif m is not None:
                out[ivel] -= m * F / J

    def hold(self, y):
        """``y`` (a state, or states as columns) with the stuck shafts' velocities exactly 0.

        A copy when a shaft is stuck, else ``y`` itself.
        """
        stuck = [ivel for j, _, ivel, _, _ in self.shafts if self.mode[j] == 0]
        if not stuck:
            return y
        y = np.array(y, dtype=float)
        y[stuck] = 0.0
        return y

    # -------------------------------------------------------------- modes and events

    def _net_at(self, rhs, t: float, y) -> np.ndarray:
        if not (rhs.t == t and np.array_equal(rhs.y, y) and math.isfinite(rhs.u)):
            self.evaluations += 1
            rhs(t, y)
        return self.net.copy()

    def _g(self, j: int, ivel: int, F: float, y, net) -> float:
        m = self.mode[j]
        return F - abs(net[j]) if m == 0 else m * y[ivel]

    def start(self, rhs, t: float, y, forced: dict | None = None):
        """Set the modes at a solver start ``(t, y)``; return ``y`` with stuck velocities exactly 0.

        A shaft moving keeps slipping with the sign of its velocity; a shaft
        at rest sticks when ``|T| <= F``, else slips towards ``sign(T)``;
        ``forced`` (shaft -> mode) overrides that decision (a release).
        """
        forced = forced or {}
        y = np.array(y, dtype=float)
        for j, _, ivel, _, _ in self.shafts:
            if self.mode[j] == 0:
                y[ivel] = 0.0
        net = self._net_at(rhs, t, y) if any(y[s[2]] == 0.0 for s in self.shafts) else self.net
        for j, _, ivel, _, F in self.shafts:
            if j in forced:
                self.mode[j] = forced[j]
            elif y[ivel] != 0.0:
                self.mode[j] = 1 if y[ivel] > 0.0 else -1
            else:  # at rest: the viscous term is 0 and T is the whole frictionless torque
                self.mode[j] = 0 if abs(net[j]) <= F else (1 if net[j] > 0.0 else -1)
        for j, _, ivel, _, F in self.shafts:
            self.g[j] = self._g(j, ivel, F, y, net)
        return y

    def check(self, rhs, t0: float, t1: float, y1, sol):
        """After an accepted step ``[t0, t1]`` with dense output ``sol``: the earliest event, or None.

        Returns ``(t_e, stopped, forced)``: the event time, the velocity index
        of a slipping shaft whose velocity reached 0 there (else None) and the
        mode forced at the restart (a release, shaft -> mode), or None when
        no shaft changes mode in the step;
        without an event the shafts' event functions at ``t1`` become the
        reference for the next step.
        """
        g1 = self.g.copy()
        if any(self.mode[j] == 0 for j, *_ in self.shafts):
            net = self._net_at(rhs, t1, y1)
        else:
            net = self.net
        best = None
        for j, _, ivel, _, F in self.shafts:
            g1[j] = self._g(j, ivel, F, y1, net)
            hit = self._crossing(rhs, j, ivel, F, t0, t1, self.g[j], g1[j], sol)
            if hit is not None and (best is None or hit < best[0]):
                best = (hit, j)
        if best is None:
            self.g = g1
            return None
        t_e, j = best
        self.events += 1
        ivel = SHAFTS[j][2]
        if self.mode[j] != 0:
            return t_e, ivel, {}
        self._net_at(rhs, t_e, self.hold(sol(t_e)))
        return t_e, None, {j: 1 if self.net[j] > 0.0 else -1}

    def _crossing(self, rhs, j, ivel, F, t0, t1, g0, g1, sol):
        """The time in ``[t0, t1]`` at which shaft ``j``'s event function passes 0, or None."""
        if self.mode[j] == 0:  # stuck: released when F - |T| < 0
            if g1 >= 0.0:
                return None
            if g0 <= 0.0:
                return t0

            def g(t):
                self._net_at(rhs, t, self.hold(sol(t)))
                return F - abs(self.net[j])
        else:  # slipping: stops when mode * v reaches 0
            if g1 > 0.0 or (g1 == 0.0 and g0 <= 0.0):
                return None
            m = self.mode[j]

            def g(t):
                return m * sol(t)[ivel]

            if g0 <= 0.0:  # just released: the first return to 0 after the velocity left it
                ts = np.linspace(t0, t1, _SAMPLES + 2)[1:]
                gs = m * sol(ts)[ivel]
                pos = np.flatnonzero(gs > 0.0)
                if pos.size == 0:
                    return t1  # it never left 0 at the solver's resolution
                back = np.flatnonzero(gs[pos[0]:] <= 0.0)
                if back.size == 0:  # the dense output disagrees with the step's end in the last bits
                    return t1
                k = pos[0] + back[0]
                t0, t1 = float(ts[k - 1]), float(ts[k])
                if gs[k] == 0.0:
                    return t1
        return _root(g, t0, t1)


def _root(g, t0: float, t1: float) -> float:
    """The zero of ``g`` in ``[t0, t1]`` (s), ``g(t0) > 0 >= g(t1)`` expected; the end that is 0, else ``t1``."""
    ga, gb = g(t0), g(t1)
    if ga == 0.0:
        return t0
    if gb == 0.0 or ga * gb > 0.0:  # no bracket at the dense output's resolution: the step's end
        return t1
    return float(scipy.optimize.brentq(g, t0, t1, xtol=1e-14, rtol=4 * np.finfo(float).eps))
