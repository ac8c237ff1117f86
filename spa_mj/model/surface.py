"""Tracking errors, the error function ``s``, ``v`` and the network input ``α``.

docs/equations.md §3 and §4 (paper eqs. [3]–[5], [10]). Pure math: no engine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.model.plant import CMDParams

__all__ = ["routh_hurwitz", "check_hurwitz", "SurfaceState", "ErrorSurface", "floats4"]


def floats4(x) -> tuple[float, float, float, float]:
    """The state as four Python floats (the fast path's arithmetic is on floats)."""
    return float(x[0]), float(x[1]), float(x[2]), float(x[3])


def routh_hurwitz(c) -> tuple[bool, str]:
    """Routh test of ``λ³ + c3 λ² + c2 λ + c1`` (docs/equations.md §3).

    Parameters
    ----------
    c : sequence of 3 floats
        ``(c1, c2, c3)``.

    Returns
    -------
    ok : bool
        True when all three roots have negative real part.
    reason : str
        The first Routh condition that fails, or ``"c1 > 0, c3 > 0, c3*c2 > c1"``.
    """
    c1, c2, c3 = (float(v) for v in c)
    if not c1 > 0.0:
        return False, f"Routh condition c1 > 0 fails (c1 = {c1:g})"
    if not c3 > 0.0:
        return False, f"Routh condition c3 > 0 fails (c3 = {c3:g})"
    if not c3 * c2 > c1:
        return False, f"Routh condition c3*c2 > c1 fails ({c3:g}*{c2:g} = {c3 * c2:g} <= {c1:g})"
    return True, "c1 > 0, c3 > 0, c3*c2 > c1"


def check_hurwitz(c) -> None:
    """Raise ``ValueError`` with the Routh reason when ``c`` is not Hurwitz."""
    ok, reason = routh_hurwitz(c)
    if not ok:
        raise ValueError(f"gains c = {list(c)} do not make λ³ + c3 λ² + c2 λ + c1 Hurwitz: {reason}")


@dataclass(frozen=True)
class SurfaceState:
    """Everything the error function gives at one instant.

    Attributes
    ----------
    e : tuple of 4 floats
        ``e_i = y_i - xd^(i)``, i = 0..3 (rad, rad/s, rad/s^2, rad/s^3).
    s : float
        ``c1 e0 + c2 e1 + c3 e2 + e3``.
    v : float
        ``c1 e1 + c2 e2 + c3 e3 - xd''''``.
    F : float
        ``F(x)`` of the nominal model, rad/s^4.
    """

    e: tuple[float, float, float, float]
    s: float
    v: float
    F: float


class ErrorSurface:
    """The error function of docs/equations.md §3 for one nominal model and gains.

    Parameters
    ----------
    nominal : CMDParams
        The model the controller believes (used for ``y2``, ``y3``, ``F``, ``f4``).
    c : sequence of 3 floats
        ``(c1, c2, c3)``; refused unless Hurwitz.
    reference : object with ``derivatives(t)``
        Gives ``(xd, xd', xd'', xd''', xd'''')``.
    """

    def __init__(self, nominal: CMDParams, c, reference):
        check_hurwitz(c)
        self.nominal = nominal
        self.c = tuple(float(v) for v in c)
        self.reference = reference
        self.a1, self.a2, self.a3 = _plant.output_coefficients(nominal)
        self.f4 = _plant.f4(nominal)
        p = nominal
        # f2(x) = g1 x1 + g3 x3 + g4 x4 of the nominal model
        self._g1 = (p.k / p.gr) / p.Jd
        self._g3 = -(p.k / p.gr**2) / p.Jd
        self._g4 = -p.c11 / p.Jd

    def evaluate(self, t: float, x) -> tuple[float, float, float, float]:
        """Fast path: return ``(e0, s, v, F)`` at time ``t`` (s) and state ``x``.

        Plain float arithmetic (no arrays) so that it can run inside every
        physics step of MuJoCo, and so that a compiler could translate it.
        ``x`` is any 4-sequence; pass Python floats for speed (NumPy scalars
        work, at several times the cost).
        """
        x1, x2, x3, x4 = x
        a1, a2, a3 = self.a1, self.a2, self.a3
        c1, c2, c3 = self.c
        r0, r1, r2, r3, r4 = self.reference.derivatives(t)
        y2 = a1 * x1 + a2 * x2 + a3 * x3
        y3 = a1 * x2 + a2 * y2 + a3 * x4
        F = a1 * y2 + a2 * y3 + a3 * (self._g1 * x1 + self._g3 * x3 + self._g4 * x4)
        e0, e1, e2, e3 = x1 - r0, x2 - r1, y2 - r2, y3 - r3
        s = c1 * e0 + c2 * e1 + c3 * e2 + e3
        v = c1 * e1 + c2 * e2 + c3 * e3 - r4
        return e0, s, v, F

    def state(self, t: float, x) -> SurfaceState:
        """Return the full :class:`SurfaceState` at ``(t, x)`` (slow, for analysis)."""
        y = _plant.output_derivatives(self.nominal, x)
        r = self.reference.derivatives(t)
        e = tuple(float(y[i] - r[i]) for i in range(4))
        c1, c2, c3 = self.c
        s = c1 * e[0] + c2 * e[1] + c3 * e[2] + e[3]
        v = c1 * e[1] + c2 * e[2] + c3 * e[3] - r[4]
        return SurfaceState(e=e, s=s, v=v, F=float(_plant.big_f(self.nominal, x)))

    def s_alpha(self, t: float, x, eps: float) -> tuple[float, tuple]:
        """Fast path: ``(s, α)`` with ``α = (x1, x2, x3, x4, s, s/ε, v)`` as a tuple of floats."""
        xf = floats4(x)
        _, s, v, _ = self.evaluate(t, xf)
        return s, (*xf, s, s / eps, v)

    @staticmethod
    def alpha(x, s: float, v: float, eps: float) -> np.ndarray:
        """Network input ``α = [x1, x2, x3, x4, s, s/ε, v]`` (docs/equations.md §4, [10])."""
        return np.array([x[0], x[1], x[2], x[3], s, s / eps, v], dtype=float)
