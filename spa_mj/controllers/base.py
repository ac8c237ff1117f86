"""The controller interface shared by both engines, its config base and registry.

A controller is a small object with an explicit state ``z`` (the adaptive
parameters, plus any filter states) and pure functions of ``(t, x, z)``:

* :meth:`Controller.evaluate` returns the torque ``u`` (N m) and ``z'`` together,
  sharing one evaluation of the error function and of the network;
* :meth:`Controller.u` is its first half;
* :meth:`Controller.diagnostics` returns ``(s, hᵀh)`` for the record.

The analytic engine integrates ``[x, z]`` with SciPy; the MuJoCo engine stores
``z`` in the actuator's activation and calls the same object from its
callbacks. Controllers never hold time, plant state or history of their own.

Every kind has a config dataclass (derived from :class:`ControllerConfig`:
the common keys ``kind`` and ``c``) and a factory
``factory(sc, reference) -> Controller``, registered in :data:`CONTROLLERS`
next to its definition.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..registry import Registry
from ..schema import ListOf, Real, Section, key, kind_key
from ..surface import floats4

__all__ = ["Controller", "ControllerConfig", "CONTROLLERS", "EMPTY", "eps_key"]

#: ``z'`` of a controller without state.
EMPTY = np.zeros(0)

#: ``controller.kind`` -> (config class, factory ``(sc, reference) -> Controller``).
CONTROLLERS = Registry("controller.kind")

#: Bound on each of c1, c2, c3.
C_BOUND = 1e6


@dataclass(frozen=True)
class ControllerConfig(Section):
    """``[controller]`` keys common to every kind.

    ``c`` defines the error function ``s = c1 e0 + c2 e1 + c3 e2 + e3``
    (docs/equations.md §3) used by the model-based controllers and recorded
    for every kind; ``λ³ + c3 λ² + c2 λ + c1`` must be Hurwitz.
    """

    section = "controller"

    kind: str = kind_key("", "the controller (one of the registered kinds)")
    c: tuple[float, float, float] = key(
        (27.0, 27.0, 9.0),
        ListOf(Real(-C_BOUND, C_BOUND), n=3),
        unit="1/s^3, 1/s^2, 1/s",
        doc="c1, c2, c3 of s = c1 e0 + c2 e1 + c3 e2 + e3; λ³ + c3 λ² + c2 λ + c1 must be Hurwitz",
    )


def eps_key(doc: str = "ε of the target dynamics s' = -s/ε (docs/equations.md §4)"):
    """The ``eps`` key shared by the kinds that use it (s)."""
    return key(0.1, Real(1e-6, 1e6), unit="s", doc=doc)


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

    def hth(self, t: float, x, z) -> float:
        """``hᵀh`` of the network at ``(t, x)``; NaN for a controller without one."""
        return math.nan

    def diagnostics(self, t: float, x, z) -> tuple[float, float]:
        """Return ``(s, hᵀh)`` at ``(t, x, z)`` for the record."""
        return self.surface.evaluate(t, floats4(x))[1], self.hth(t, x, z)
