"""The desired (ideal) controller of Theorem 1, CONTROL.md §4 ([6]–[10])."""

from __future__ import annotations

from ..surface import floats4
from .base import EMPTY, Controller

__all__ = ["IdealController"]


class IdealController(Controller):
    """``u = -(F(x) + v)/f4 - s/(ε f4)``: exact nominal model, ``s' = -s/ε`` when d = 0.

    Parameters
    ----------
    surface : ErrorSurface
    eps : float
        ``ε`` > 0, s.
    """

    name = "ideal"

    def __init__(self, surface, eps):
        super().__init__(surface)
        self.eps = float(eps)
        self._inv_f4 = 1.0 / surface.f4

    def evaluate(self, t, x, z):
        _, s, v, F = self.surface.evaluate(t, floats4(x))
        return -(F + v + s / self.eps) * self._inv_f4, EMPTY
