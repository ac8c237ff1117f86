"""Single-parameter adaptive (SPA) RBF controller, CONTROL.md §6 (Theorem 2, [15], [19])."""

from __future__ import annotations

import numpy as np

from .base import Controller

__all__ = ["SPAController"]


class SPAController(Controller):
    """The paper's controller: one adaptive parameter φ̂ estimating ``φ = ‖W*‖²``.

    ::

        u   = -(1 / (2 a²)) s φ̂ hᵀh
        φ̂'  = (γ / (2 a²)) s² hᵀh - η φ̂        (κ = η/γ, so κγ = η)

    Parameters
    ----------
    surface : ErrorSurface
        Error function ``s``, ``v`` from the nominal model.
    layer : RBFLayer
        Gaussian layer fed with ``α = [x1, x2, x3, x4, s, s/ε, v]``.
    eps : float
        ``ε`` > 0 (enters only through ``α``).
    gamma, eta : float
        ``γ`` > 0, ``η`` > 0.
    a : float
        Design constant ``a`` > 0 (1 reproduces the paper).
    phi0 : float
        ``φ̂(0)`` (the paper: 0).
    """

    name = "spa"
    n_z = 1
    n_adaptive = 1

    def __init__(self, surface, layer, eps, gamma, eta, a=1.0, phi0=0.0):
        super().__init__(surface)
        self.layer = layer
        self.eps = float(eps)
        self.gamma = float(gamma)
        self.eta = float(eta)
        self.a = float(a)
        self.phi0 = float(phi0)
        self._ku = 1.0 / (2.0 * self.a**2)
        self._kg = self.gamma / (2.0 * self.a**2)

    def initial_state(self) -> np.ndarray:
        return np.array([self.phi0])

    def _s_hh(self, t, x):
        s, alpha = self.surface.s_alpha(t, x, self.eps)
        return s, self.layer.hth(alpha)

    def evaluate(self, t, x, z):
        s, hh = self._s_hh(t, x)
        phi = float(z[0])
        u = -self._ku * s * phi * hh
        phidot = self._kg * s * s * hh - self.eta * phi
        return u, np.array([phidot])

    def hth(self, t, x, z):
        return self._s_hh(t, x)[1]

    def diagnostics(self, t, x, z):
        return self._s_hh(t, x)

    def equilibrium(self, s: float, hh: float) -> float:
        """Adaptive equilibrium ``φ̂* = γ s² hᵀh / (2 a² η)`` at frozen ``s``, ``hᵀh``."""
        return self._kg * s * s * hh / self.eta
