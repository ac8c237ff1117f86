"""The compiled Luenberger observer: any controller with a kernel, evaluated at the estimate x̂.

:class:`spa_mj.controllers.observer.Observed` names :data:`OBSERVED` as its
``native_kernel``. The kernel does what ``Observed.evaluate`` does, with the
same floating-point operations in the same order (bit for bit, see
tests/test_native.py)::

    u, z_inner' = inner(p_inner, t, x̂, z_inner)          (through the inner kernel's C entry)
    u_obs = u clipped to ±torque_limit (when one is given; NaN stays NaN)
    continuous:  x̂' = (A x̂ + B u_obs) + L (y - C x̂)
    sampled:     x̂' = (((Φ x̂ + Γ u_obs) + L_d (y - C x̂)) - x̂) / T

with ``y - C x̂ = [x1 - x̂1, x3 - x̂3]`` (only the measured angles are read).
The matrix-vector products are ``np.dot`` of a matrix and a vector, which
numba routes to BLAS ``dgemv``, the routine NumPy's ``@`` calls for these
shapes (:func:`gemv_check` measures that the two agree here; a plain loop
does not, since OpenBLAS uses fused multiply-adds).

The state is ``z = [z_inner..., x̂ (4)]`` as in Python. Block (offsets in the
observer's block)::

    0 address of the inner kernel's C entry (this process), 1 n_z of the inner controller,
    2 length of the inner block, 3 mode (0 continuous, 1 sampled),
    4 torque limit (N m; 0: none), 5 T (s, sampled mode; else 0),
    6..21 A or Φ (4 x 4, row-major), 22..25 B or Γ, 26..33 L or L_d (4 x 2, row-major),
    34..35 scratch (y - C x̂), 36..39 scratch (A x̂), 40..43 scratch (L (y - C x̂)),
    44.. the inner controller's block
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray, njit

from spa_mj.native import kernels as K
from spa_mj.native.memory import call_controller, f64_ptr
from spa_mj.native.specs import NativeSpec, entry_address, native_for, why_not_controller

__all__ = ["OBSERVED", "observed_kernel", "observed_entry", "pack_observed", "gemv_check", "INNER"]

#: Where the inner controller's block starts in the observer's block.
INNER = 44


@njit(**K.JIT)
def observed_kernel(p, t, x1, x2, x3, x4, z, zdot):
    """The observer around the inner kernel whose entry address is ``p[0]`` (module doc)."""
    n_in = int(p[1])
    xh = z[n_in : n_in + 4]
    u = call_controller(int(p[0]), f64_ptr(p.ctypes.data + 8 * INNER), int(p[2]), t,
                        xh[0], xh[1], xh[2], xh[3], f64_ptr(z.ctypes.data), f64_ptr(zdot.ctypes.data), n_in)
    ua = u
    lim = p[4]
    if lim > 0.0 and not -lim <= u <= lim:
        ua = math.copysign(lim, u) if u == u else u
    innov = p[34:36]  # y - C x̂, formed first (as in Python: L is large)
    innov[0] = x1 - xh[0]
    innov[1] = x3 - xh[2]
    M = p[6:22].reshape((4, 4))
    G = p[22:26]
    Lg = p[26:34].reshape((4, 2))
    r1 = p[36:40]
    r2 = p[40:44]
    np.dot(M, xh, r1)
    np.dot(Lg, innov, r2)
    if p[3] == 0.0:
        for i in range(4):
            zdot[n_in + i] = r1[i] + G[i] * ua + r2[i]
    else:
        T = p[5]
        for i in range(4):
            zdot[n_in + i] = (r1[i] + G[i] * ua + r2[i] - xh[i]) / T
    return u


def observed_entry(p, n, t, x1, x2, x3, x4, z, zdot, nz):
    return observed_kernel(carray(p, n), t, x1, x2, x3, x4, carray(z, nz), carray(zdot, nz))


def pack_observed(c) -> list[float]:
    """The observer's block for ``c`` (a :class:`spa_mj.controllers.observer.Observed`); raises ValueError
    when its inner controller has no kernel (the reason is :func:`why_not_controller`'s)."""
    inner = c.inner
    spec = native_for(inner)
    if spec is None:
        raise ValueError(f"the observer's inner controller: {why_not_controller(inner)}")
    n_in = int(inner.n_z)
    if n_in != int(c.n_inner) or int(c.n_z) != n_in + 4:
        raise ValueError(f"n_z = {c.n_z} is not the inner controller's {n_in} + 4")
    block = np.ascontiguousarray(spec.pack(inner), dtype=np.float64).reshape(-1)
    sampled = c.T is not None
    A = c.Phi if sampled else c.A
    B = c.Gamma if sampled else c.B
    L = c.L_d if sampled else c.L
    lim = 0.0 if c.torque_limit is None else float(c.torque_limit)
    head = [float(entry_address(spec)), float(n_in), float(block.size), 1.0 if sampled else 0.0, lim,
            float(c.T) if sampled else 0.0]
    mats = np.concatenate([np.asarray(A, dtype=float).reshape(16), np.asarray(B, dtype=float).reshape(4),
                           np.asarray(L, dtype=float).reshape(8), np.zeros(10)])
    return head + mats.tolist() + block.tolist()


#: The observer's compiled counterpart (named by ``Observed.native_kernel``).
OBSERVED = NativeSpec("observer", observed_kernel, pack_observed, observed_entry)


@njit(**K.JIT)
def _gemv(M, v, out):
    np.dot(M, v, out)


def gemv_check(n: int = 2000, seed: int = 0) -> dict:
    """Pairs ``(matrix, vector)`` of the observer's shapes (4 x 4, 4 x 2) with a spread of
    magnitudes where the compiled ``np.dot`` differs from NumPy's ``@``: ``{shape: count}``
    (0 expected: both are BLAS ``dgemv``)."""
    rng = np.random.default_rng(seed)
    out = {}
    for cols in (4, 2):
        bad = 0
        r = np.empty(4)
        for _ in range(n):
            M = rng.standard_normal((4, cols)) * 10.0 ** rng.uniform(-3, 8, (4, cols))
            v = rng.standard_normal(cols) * 10.0 ** rng.uniform(-3, 3, cols)
            _gemv(M, v, r)
            bad += not np.array_equal(M @ v, r)
        out[f"4x{cols}"] = int(bad)
    return out
