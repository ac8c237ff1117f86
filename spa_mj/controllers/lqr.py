"""LQR with flatness feed-forward, CONTROL.md §7."""

from __future__ import annotations

import numpy as np

from .. import plant as _plant
from .base import EMPTY, Controller

__all__ = ["LQRController", "DEFAULT_Q", "DEFAULT_R"]

#: Default state weight diag(Q) on x - x_ref = [θ2, θ2', θ1, θ1'] errors.
DEFAULT_Q = (1.0e4, 1.0, 1.0, 1.0e-3)
#: Default input weight R on the torque (N m)^-2.
DEFAULT_R = 1.0


class LQRController(Controller):
    """``u = Td_ff - K (x - x_ref)`` with ``K`` from ``control.lqr(A, B, Q, R)``.

    ``x_ref`` and ``Td_ff`` come from the flat output ``y = θ2`` of the
    nominal model (:func:`spa_mj.plant.flat_reference`), so that with a
    perfect model and no disturbance ``x = x_ref`` is an exact solution.

    Parameters
    ----------
    surface : ErrorSurface
        Supplies the nominal model and the reference (and ``s`` for the record).
    Q : sequence of 4 floats or (4, 4) array
        State weight (a sequence is the diagonal).
    R : float
        Input weight.
    """

    name = "lqr"

    def __init__(self, surface, Q=DEFAULT_Q, R=DEFAULT_R):
        import control  # python-control; only its Riccati solver is used

        super().__init__(surface)
        self.nominal = surface.nominal
        self.reference = surface.reference
        Q = np.asarray(Q, dtype=float)
        self.Q = np.diag(Q) if Q.ndim == 1 else Q
        self.R = np.atleast_2d(float(R))
        A, B, _, _ = _plant.state_matrices(self.nominal)
        K, _, _ = control.lqr(A, B, self.Q, self.R)
        self.K = np.asarray(K, dtype=float).reshape(-1)
        self.closed_loop_poles = np.linalg.eigvals(A - B @ self.K[None, :])

    def evaluate(self, t, x, z):
        x_ref, u_ff = _plant.flat_reference(self.nominal, self.reference.derivatives(t))
        dx = np.asarray(x, dtype=float) - x_ref
        return u_ff - float(self.K @ dx), EMPTY
