"""The controller interface shared by both engines (ARCHITECTURE.md, "the one idea").

A controller is a small object with an explicit state ``z`` (the adaptive
parameters, plus any filter states) and pure functions of ``(t, x, z)``:

* :meth:`Controller.evaluate` returns the torque ``u`` (N m) and ``z'`` together,
  sharing one evaluation of the error function and of the network;
* :meth:`Controller.u` and :meth:`Controller.zdot` are the two halves;
* :meth:`Controller.diagnostics` returns ``(s, hᵀh)`` for the record.

The analytic engine integrates ``[x, z]`` with SciPy; the MuJoCo engine stores
``z`` in the actuator's activation and calls the same object from its
callbacks. Controllers never hold time, plant state or history of their own.
"""

from __future__ import annotations

import math

import numpy as np

from ..surface import floats4

__all__ = ["Controller", "EMPTY"]

#: ``z'`` of a controller without state.
EMPTY = np.zeros(0)


class Controller:
    """Base class. Subclasses set ``name``, ``n_z``, ``n_adaptive`` and ``evaluate``.

    Attributes
    ----------
    name : str
        The ``controller.kind`` that builds it.
    n_z : int
        Length of the controller state ``z``.
    n_adaptive : int
        The first ``n_adaptive`` entries of ``z`` are the adaptive parameters
        that the record calls ``adaptive`` (φ̂ for SPA, Ŵ for the full network).
    surface : ErrorSurface
        The error function, shared with the record (for ``s`` and ``e``).
    """

    name = "base"
    n_z = 0
    n_adaptive = 0

    def __init__(self, surface):
        self.surface = surface

    def initial_state(self) -> np.ndarray:
        """``z(0)``, shape ``(n_z,)``."""
        return np.zeros(self.n_z)

    def evaluate(self, t: float, x, z) -> tuple[float, np.ndarray]:
        """Return ``(u, z')`` at time ``t`` (s), plant state ``x`` and controller state ``z``."""
        raise NotImplementedError

    def u(self, t: float, x, z) -> float:
        """Torque ``u(t, x, z)`` in N m."""
        return self.evaluate(t, x, z)[0]

    def zdot(self, t: float, x, z) -> np.ndarray:
        """State derivative ``z'(t, x, z)``."""
        return self.evaluate(t, x, z)[1]

    def hth(self, t: float, x, z) -> float:
        """``hᵀh`` of the network at ``(t, x)``; NaN for a controller without one."""
        return math.nan

    def diagnostics(self, t: float, x, z) -> tuple[float, float]:
        """Return ``(s, hᵀh)`` at ``(t, x, z)`` for the record."""
        return self.surface.evaluate(t, floats4(x))[1], self.hth(t, x, z)
