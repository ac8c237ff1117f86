"""Gaussian RBF layer and its input-scaling presets (docs/equations.md §5, paper eqs. [11]–[14]).

Pure math: NumPy only.

The paper's network is 7-9-1 with centres ``A_j = [a_j, ..., a_j]`` (the same
value in every input coordinate) and widths ``b_j``::

    h_j(α) = exp(-‖α̃ - A_j‖² / (2 b_j²)),   α̃ = α ⊘ σ   (element-wise)

Because every centre is a multiple of the all-ones vector,
``‖α̃ - a_j 1‖² = Σα̃_i² - 2 a_j Σα̃_i + n a_j²``: the layer needs only the
sum and the sum of squares of the scaled input, which is how :meth:`RBFLayer.h`
evaluates it (``h_direct`` is the textbook form, kept for tests).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["N_INPUTS", "MAX_NODES", "PAPER_CENTERS", "PAPER_WIDTH", "RBFLayer", "auto_input_scale"]

#: Dimension of the network input α = [x1, x2, x3, x4, s, s/ε, v].
N_INPUTS = 7
#: Most hidden nodes a scenario may ask for (docs/scenario.md, limits).
MAX_NODES = 1000
#: The paper's centres a = 0.1 [-2, -1.5, ..., 2].
PAPER_CENTERS = (-0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.15, 0.2)
#: The paper's width b_j = 5.
PAPER_WIDTH = 5.0


def auto_input_scale(alpha0, width: float) -> np.ndarray:
    """The *engaged* preset: ``σ_i = max(1, |α_i(0)| / b)`` (docs/equations.md §5).

    Parameters
    ----------
    alpha0 : array_like, shape (7,)
        The network input at the initial condition.
    width : float
        The Gaussian width ``b`` (the largest one if they differ).

    Returns
    -------
    ndarray, shape (7,)
        Scale factors, each >= 1, so that ``|α̃_i(0)| <= b``.
    """
    alpha0 = np.asarray(alpha0, dtype=float)
    return np.maximum(1.0, np.abs(alpha0) / float(width))


class RBFLayer:
    """Gaussian hidden layer with scaled input.

    Parameters
    ----------
    centers : sequence of m floats
        ``a_j``: centre ``A_j = a_j [1, ..., 1]``.
    widths : float or sequence of m floats
        ``b_j`` > 0.
    input_scale : sequence of 7 floats, optional
        ``σ`` > 0 (default all ones: the paper's literal, unscaled input).
    """

    def __init__(self, centers, widths, input_scale=None):
        self.centers = np.asarray(centers, dtype=float).reshape(-1)
        m = self.centers.size
        self.widths = np.broadcast_to(np.asarray(widths, dtype=float), (m,)).copy()
        if np.any(self.widths <= 0):
            raise ValueError("RBF widths must be > 0")
        if input_scale is None:
            input_scale = np.ones(N_INPUTS)
        self.input_scale = np.asarray(input_scale, dtype=float).reshape(-1)
        if self.input_scale.size != N_INPUTS or np.any(self.input_scale <= 0):
            raise ValueError("input_scale must be 7 numbers > 0")
        self._inv_scale = (1.0 / self.input_scale).tolist()
        # exponent of h_j: -(S2 - 2 a_j S1 + n a_j^2) / (2 b_j^2)
        self._k = -1.0 / (2.0 * self.widths**2)
        self._lin = -2.0 * self.centers
        self._const = N_INPUTS * self.centers**2
        # plain-float copies: h_j = exp(k (S2 + lin S1 + const)) and, for hth,
        # h_j² = exp(2 k (...)), the SPA hot path
        self._h_terms = list(zip(self._k.tolist(), self._lin.tolist(), self._const.tolist()))
        self._hh_terms = list(zip((2.0 * self._k).tolist(), self._lin.tolist(), self._const.tolist()))

    @property
    def m(self) -> int:
        """Number of hidden nodes."""
        return int(self.centers.size)

    def scaled(self, alpha) -> np.ndarray:
        """Return ``α̃ = α ⊘ σ``."""
        return np.asarray(alpha, dtype=float) / self.input_scale

    def _sums(self, alpha) -> tuple[float, float]:
        """``(Σ α̃_i, Σ α̃_i²)`` of the scaled input."""
        s1 = 0.0
        s2 = 0.0
        for a, w in zip(alpha, self._inv_scale):
            q = a * w
            s1 += q
            s2 += q * q
        return s1, s2

    def h(self, alpha) -> np.ndarray:
        """Hidden-layer output ``h(α)``, shape (m,), each in (0, 1].

        The exponentials are the C library's (``math.exp`` per node), not NumPy's
        vectorised ``np.exp``: on CPUs where NumPy dispatches to a SIMD exp that is
        1 ulp off libm for some arguments, results would otherwise depend on the
        machine, and the compiled callbacks (:mod:`spa_mj.native`) could not
        reproduce them bit for bit.
        """
        s1, s2 = self._sums(alpha)
        return np.array([math.exp(k * (s2 + lin * s1 + c)) for k, lin, c in self._h_terms])

    def h_direct(self, alpha) -> np.ndarray:
        """``h(α)`` from the textbook formula (slow reference for tests)."""
        at = self.scaled(alpha)
        d2 = np.sum((at[None, :] - self.centers[:, None]) ** 2, axis=1)
        return np.exp(-d2 / (2.0 * self.widths**2))

    def hth(self, alpha) -> float:
        """``hᵀh = Σ_j h_j²``, the only network quantity the SPA controller needs.

        Plain float arithmetic (no arrays): it runs inside every MuJoCo step.
        """
        s1, s2 = self._sums(alpha)
        return sum([math.exp(k2 * (s2 + lin * s1 + c)) for k2, lin, c in self._hh_terms])

