"""Small numerics of the linearization report: errors, roots, poles, zeros, JSON.

Nothing here knows about scenarios or MuJoCo: these functions take arrays (or a
python-control ``StateSpace``) and return numbers, so each can be tested on a
hand-made input. The definitions are in docs/linearize.md.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "STATE_NAMES",
    "REL_ERROR_DEFINITION",
    "rel_entry_error",
    "refine_multiple_roots",
    "match_poles",
    "classify_poles",
    "dc_behaviour",
    "transfer_zeros",
    "pairs",
    "mat",
    "jsonable",
]

#: The paper's state order (docs/equations.md §1): load angle and speed, drive angle and speed.
STATE_NAMES = ("theta2", "theta2_dot", "theta1", "theta1_dot")

#: The relative entry error in words (written into the report next to the numbers).
REL_ERROR_DEFINITION = (
    "max over entries of |M_route - M_analytic| / d, d = |M_analytic entry| where it is "
    "non-zero, d = max |M_analytic| (largest entry of that matrix) at zero entries; "
    "the route's error is the larger of its A and B errors"
)


# ------------------------------------------------------------------ JSON helpers


def pairs(values) -> list[list[float]]:
    """Complex numbers as JSON-able ``[re, im]`` pairs, sorted by real then imaginary part."""
    vals = sorted((complex(v) for v in np.atleast_1d(values)), key=lambda z: (z.real, z.imag))
    return [[float(z.real), float(z.imag)] for z in vals]


def mat(M) -> list[list[float]]:
    """A matrix (or vector, as one row) as a list of rows of Python floats."""
    return [[float(v) for v in row] for row in np.atleast_2d(np.asarray(M, dtype=float))]


def jsonable(o):
    """``o`` with NumPy scalars made Python scalars and non-finite floats made strings.

    ``inf``/``-inf`` become the strings ``"inf"``/``"-inf"`` and NaN becomes
    ``None``, so that ``json.dumps(..., allow_nan=False)`` accepts the result.
    """
    if isinstance(o, dict):
        return {k: jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        o = float(o)
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    return o


# ---------------------------------------------------------------- matrix errors


def rel_entry_error(M, ref) -> float:
    """Largest relative entry error of ``M`` against ``ref`` (dimensionless).

    Parameters
    ----------
    M, ref : array_like, same shape

    Returns
    -------
    float
        ``max_ij |M_ij − ref_ij| / d_ij`` with ``d_ij = |ref_ij|`` where
        ``ref_ij ≠ 0`` and ``d_ij = max |ref|`` where ``ref_ij = 0``
        (:data:`REL_ERROR_DEFINITION`): entrywise relative where that is defined,
        normwise at the structural zeros. An all-zero ``ref`` gives the absolute error.
    """
    M = np.asarray(M, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if M.shape != ref.shape:
        raise ValueError(f"shape mismatch {M.shape} vs {ref.shape}")
    scale = float(np.max(np.abs(ref))) if ref.size else 0.0
    diff = np.abs(M - ref)
    if scale == 0.0:
        return float(np.max(diff)) if diff.size else 0.0
    d = np.where(ref != 0.0, np.abs(ref), scale)
    return float(np.max(diff / d))


# ------------------------------------------------------------------------ roots


def _root_key(z):
    return (round(z.real, 12), z.imag)


def refine_multiple_roots(roots, coeffs, cluster_tol: float = 1e-3, accept_tol: float = 1e-10) -> np.ndarray:
    """Replace clusters of numerically split multiple roots by their mean.

    A root of multiplicity ``m`` is found by any eigenvalue solver only to about
    ``eps_machine^(1/m)`` (``(λ + 3)³`` comes out as ``−3.00002``,
    ``−2.99999 ± 1.9e-5j``), while the mean of the cluster is well conditioned
    (sums of roots are coefficients). Roots closer than ``cluster_tol·max(1, |λ|)``
    are merged, and the merge is kept only if the polynomial rebuilt from the
    refined roots matches ``coeffs`` to ``accept_tol`` (relative, per
    coefficient, at least as well as the raw roots do), so distinct close roots
    are never merged.

    Parameters
    ----------
    roots : array_like of complex
        1/s.
    coeffs : array_like
        Monic polynomial coefficients, highest power first.
    cluster_tol, accept_tol : float
        Dimensionless.

    Returns
    -------
    ndarray of complex, sorted by real part
    """
    r = np.atleast_1d(np.asarray(roots, dtype=complex))
    coeffs = np.asarray(coeffs, dtype=float)
    left = sorted(r, key=_root_key)
    out = []
    while left:
        z = left[0]
        near = [i for i, w in enumerate(left) if abs(w - z) <= cluster_tol * max(1.0, abs(z))]
        group = [left[i] for i in near]
        left = [w for i, w in enumerate(left) if i not in near]
        mean = complex(np.mean(group))
        if len(group) > 1 and abs(mean.imag) <= 1e-9 * max(1.0, abs(mean)):
            mean = complex(mean.real, 0.0)
        out += [mean] * len(group)
    out = np.array(sorted(out, key=_root_key))

    def err(rts):
        rebuilt = np.real(np.poly(rts))
        scale = np.maximum(np.abs(coeffs), 1e-300)
        return float(np.max(np.abs(rebuilt - coeffs) / scale))

    if err(out) <= max(accept_tol, err(r)):
        return out
    return np.array(sorted(r, key=_root_key))


def match_poles(got, expected) -> float:
    """Largest distance between two pole sets after the best one-to-one matching (1/s)."""
    from scipy.optimize import linear_sum_assignment

    a = np.atleast_1d(np.asarray(got, dtype=complex))
    b = np.atleast_1d(np.asarray(expected, dtype=complex))
    if a.size != b.size:
        raise ValueError(f"{a.size} poles vs {b.size} expected")
    cost = np.abs(a[:, None] - b[None, :])
    r, c = linear_sum_assignment(cost)
    return float(np.max(cost[r, c]))


# ---------------------------------------------------------- poles, zeros and DC


def classify_poles(poles, zero_tol: float = 1e-6) -> dict:
    """Sort the CMD's poles into rigid-body, real and torsional modes.

    Parameters
    ----------
    poles : array_like of complex
        1/s.
    zero_tol : float
        A pole with ``|λ| <= zero_tol * max(1, max|λ|)`` is a rigid-body mode
        (``λ = 0``); a pole with ``|Im λ|`` above the same bound is oscillatory.

    Returns
    -------
    dict
        ``rigid_body``: list of ``[re, im]`` (the pole at 0; no spring to ground);
        ``real``: list of the other real poles (1/s), ``time_constants`` (s);
        ``torsional``: list of ``{pole: [re, im], wn (rad/s), zeta, wd (rad/s)}``,
        one per complex pair (upper half plane).
    """
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    tol = zero_tol * max(1.0, float(np.max(np.abs(p))) if p.size else 1.0)
    rigid = [z for z in p if abs(z) <= tol]
    rest = [z for z in p if abs(z) > tol]
    real = sorted(float(z.real) for z in rest if abs(z.imag) <= tol)
    tors = []
    for z in sorted((z for z in rest if z.imag > tol), key=abs):
        wn = abs(z)
        tors.append(
            {"pole": [float(z.real), float(z.imag)], "wn": float(wn), "zeta": float(-z.real / wn), "wd": float(z.imag)}
        )
    return {
        "rigid_body": pairs(rigid),
        "real": real,
        "time_constants": [float(-1.0 / r) if r != 0 else math.inf for r in real],
        "torsional": tors,
    }


def dc_behaviour(sys_, zero_tol: float = 1e-6) -> dict:
    """DC behaviour of ``y/u`` of a SISO state space.

    With a simple pole at ``λ ≈ 0`` (the CMD's rigid-body mode) ``y/u ≈ K/s`` near
    ``s = 0``: ``K`` is the residue of ``C (sI − A)⁻¹ B`` at that pole, computed
    from its right and left eigenvectors, ``K = (C v)(wᴴ B)/(wᴴ v)``. For the CMD
    ``K = gr/(c11 gr² + c12)`` (rad/s per N m: the steady load speed per drive
    torque). Without a pole at 0 the static gain ``D − C A⁻¹ B`` is returned.

    Returns
    -------
    dict
        ``integrators`` (number of poles at 0), ``velocity_gain`` (rad/s per N m
        or None), ``static_gain`` (rad per N m, ``inf`` with an integrator).
    """
    import scipy.linalg

    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_.A, sys_.B, sys_.C, sys_.D))
    w_, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    tol = zero_tol * max(1.0, float(np.max(np.abs(w_))))
    zero = [i for i in range(len(w_)) if abs(w_[i]) <= tol]
    if not zero:
        g = D - C @ np.linalg.solve(A, B)
        return {"integrators": 0, "velocity_gain": None, "static_gain": float(g[0, 0])}
    K = None
    if len(zero) == 1:
        i = zero[0]
        v, w = vr[:, i], vl[:, i]
        K = float(np.real((C @ v)[0] * (w.conj() @ B)[0] / (w.conj() @ v)))
    return {"integrators": len(zero), "velocity_gain": K, "static_gain": math.inf}


def transfer_zeros(sys_, tol: float = 1e-12) -> tuple[list[complex], bool]:
    """Finite transmission zeros of SISO ``y/u`` and whether ``y/u`` is identically 0.

    ``y/u ≡ 0`` (all Markov parameters ``C Aᵏ B``, k < n, and ``D`` zero to ``tol``
    relative) happens when the dead band removes the coupling: then zeros are
    meaningless and an empty list is returned with ``True``.

    Returns
    -------
    zeros : list of complex
        1/s.
    identically_zero : bool
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys_.A, sys_.B, sys_.C, sys_.D))
    n = A.shape[0]
    an = max(1.0, float(np.max(np.abs(A))))
    scale = max(float(np.max(np.abs(B))), 1e-300) * max(float(np.max(np.abs(C))), 1e-300)
    ok = float(np.max(np.abs(D))) <= tol * scale
    Ak = np.eye(n)
    for k in range(n):
        if abs((C @ Ak @ B)[0, 0]) > tol * scale * an**k:
            ok = False
            break
        Ak = Ak @ A
    if ok:
        return [], True
    z = np.atleast_1d(sys_.zeros())
    return [complex(v) for v in z if np.isfinite(v)], False
