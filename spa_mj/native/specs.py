"""Which Python objects have a compiled kernel, and how their parameters are packed.

A :class:`NativeSpec` ties a controller class to its kernel and packer, a
:class:`NativeDisturbance` does the same for a disturbance class. Lookup is
by the object's exact class (a subclass may override ``evaluate``, so it
gets no kernel unless it registers one): :func:`native_for`,
:func:`native_disturbance_for`, and :func:`why_not` for the reason when
there is none (the engine then falls back to the Python callbacks and
records why). :func:`pack` builds the per-run parameter array
(:mod:`spa_mj.native.layout`).

A user who registers a controller kind in ``spa_mj.controllers.CONTROLLERS``
may give it native speed with :func:`register_controller` (a numba
``@njit`` kernel with the convention of :mod:`spa_mj.native.kernels`, and a
packer); without it the kind simply runs on the Python callbacks.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable

import numpy as np

from spa_mj.native import kernels as K
from spa_mj.native import layout as L

__all__ = [
    "NativeSpec",
    "NativeDisturbance",
    "register_controller",
    "register_disturbance",
    "native_for",
    "native_disturbance_for",
    "why_not",
    "pack",
]


class _Unsupported(Exception):
    """Raised by a packer: this object cannot be packed (the message says why)."""


@dataclass(frozen=True)
class NativeSpec:
    """A controller class's compiled counterpart.

    Attributes
    ----------
    kind : str
        Name for messages (the controller's ``name``).
    kernel : numba dispatcher
        ``u = kernel(p, t, x1, x2, x3, x4, z, zdot)`` (see :mod:`spa_mj.native.kernels`).
    pack : callable (controller) -> ndarray
        The controller block (float64, 1-D); raises ``ValueError`` with the
        reason when this particular object cannot be packed.
    """

    kind: str
    kernel: object
    pack: Callable


@dataclass(frozen=True)
class NativeDisturbance:
    """A disturbance class's compiled counterpart: ``d = kernel(q, t)``, ``q = pack(disturbance)``."""

    kind: str
    kernel: object
    pack: Callable


_LOCK = threading.Lock()
_CONTROLLERS: dict[type, NativeSpec] = {}
_DISTURBANCES: dict[type, NativeDisturbance] = {}


def register_controller(cls: type, spec: NativeSpec) -> None:
    """Give instances of exactly ``cls`` the compiled kernel ``spec`` (replaces an earlier one)."""
    with _LOCK:
        _CONTROLLERS[cls] = spec


def register_disturbance(cls: type, spec: NativeDisturbance) -> None:
    """Give instances of exactly ``cls`` the compiled kernel ``spec`` (replaces an earlier one)."""
    with _LOCK:
        _DISTURBANCES[cls] = spec


def _try_pack(spec, obj) -> tuple[np.ndarray | None, str | None]:
    try:
        block = np.ascontiguousarray(spec.pack(obj), dtype=np.float64).reshape(-1)
    except (_Unsupported, ValueError, AttributeError, TypeError) as exc:
        return None, f"{spec.kind}: {exc}"
    return block, None


def _replaced(obj, method: str) -> str | None:
    """Why ``obj`` is not its class's arithmetic: ``method`` replaced on the instance."""
    if method in getattr(obj, "__dict__", {}):
        return f"{type(obj).__name__}.{method} is replaced on this object (the kernel implements the class's)"
    return None


def native_for(controller) -> NativeSpec | None:
    """The compiled counterpart of ``controller``, or None (then see :func:`why_not`)."""
    spec = _CONTROLLERS.get(type(controller))
    if spec is None or _replaced(controller, "evaluate") or _try_pack(spec, controller)[1] is not None:
        return None
    return spec


def native_disturbance_for(disturbance) -> NativeDisturbance | None:
    """The compiled counterpart of ``disturbance``, or None."""
    spec = _DISTURBANCES.get(type(disturbance))
    if spec is None or _replaced(disturbance, "value") or _try_pack(spec, disturbance)[1] is not None:
        return None
    return spec


def why_not(controller, disturbance) -> str | None:
    """Why this pair cannot run on the native callbacks (one line), or None when it can.

    Lookup is by exact class; an object whose ``evaluate`` (controller) or
    ``value`` (disturbance) was replaced on the instance (instrumentation,
    a patched law) is not its class's arithmetic and gets no kernel either.
    """
    spec = _CONTROLLERS.get(type(controller))
    if spec is None:
        return f"no native kernel for the controller class {type(controller).__name__}"
    err = _replaced(controller, "evaluate") or _try_pack(spec, controller)[1]
    if err is not None:
        return err
    dspec = _DISTURBANCES.get(type(disturbance))
    if dspec is None:
        return f"no native kernel for the disturbance class {type(disturbance).__name__}"
    return _replaced(disturbance, "value") or _try_pack(dspec, disturbance)[1]


def pack(controller, disturbance) -> np.ndarray:
    """The per-run parameter array of :mod:`spa_mj.native.layout` for these objects.

    The reference is the controller's own (``controller.surface.reference``,
    the object its Python ``evaluate`` uses). The model-dependent header
    entries (actuator ids, addresses, mode) and ``MAGIC`` are left 0: they
    are written by :func:`spa_mj.native.install`.

    Raises
    ------
    ValueError
        The pair has no native kernel (the message is :func:`why_not`'s).
    """
    why = why_not(controller, disturbance)
    if why is not None:
        raise ValueError(why)
    cblock, _ = _try_pack(_CONTROLLERS[type(controller)], controller)
    dblock, _ = _try_pack(_DISTURBANCES[type(disturbance)], disturbance)
    n = L.CTRL_START + cblock.size + dblock.size
    p = np.zeros(n)
    p[L.H_LEN] = n
    p[L.H_NZ] = int(controller.n_z)
    p[L.H_CTRL] = L.CTRL_START
    p[L.H_NCTRL] = cblock.size
    p[L.H_DISTB] = L.CTRL_START + cblock.size
    p[L.H_NDIST] = dblock.size
    p[L.S_TBAD] = math.nan
    p[L.CTRL_START : L.CTRL_START + cblock.size] = cblock
    p[L.CTRL_START + cblock.size :] = dblock
    return p


# ------------------------------------------------------------- shipped packers


def _exact(obj, cls, what):
    if type(obj) is not cls:
        raise _Unsupported(f"{what} is a {type(obj).__name__}, the kernel implements {cls.__name__}")


def _surface(surface) -> list[float]:
    from spa_mj.model.signals import SineReference
    from spa_mj.model.surface import ErrorSurface

    _exact(surface, ErrorSurface, "the error surface")
    ref = surface.reference
    _exact(ref, SineReference, "the reference")
    c1, c2, c3 = surface.c
    return [surface.a1, surface.a2, surface.a3, surface._g1, surface._g3, surface._g4,
            c1, c2, c3, ref.amplitude, ref.frequency]


def _layer(layer):
    from spa_mj.model.rbf import N_INPUTS, RBFLayer

    _exact(layer, RBFLayer, "the RBF layer")
    inv = list(layer._inv_scale)
    if len(inv) != N_INPUTS or N_INPUTS != 7:
        raise _Unsupported(f"the kernel takes 7 network inputs, the layer has {len(inv)}")
    return inv


def _pack_spa(c) -> list[float]:
    inv = _layer(c.layer)
    terms = list(c.layer._hh_terms)
    m = len(terms)
    return (_surface(c.surface) + [c.eps, c._ku, c._kg, c.eta, m] + inv
            + [t[0] for t in terms] + [t[1] for t in terms] + [t[2] for t in terms])


def _pack_full_rbf(c) -> list[float]:
    inv = _layer(c.layer)
    lay = c.layer
    m = int(lay.m)
    if int(c.n_z) != m:
        raise _Unsupported(f"n_z = {c.n_z} differs from the number of nodes {m}")
    return (_surface(c.surface) + [c.eps, c.gamma, c.eta, m] + inv
            + list(lay._k) + list(lay._lin) + list(lay._const) + [0.0] * m)


def _pack_ideal(c) -> list[float]:
    return _surface(c.surface) + [c.eps, c._inv_f4]


def _pack_lqr(c) -> list[float]:
    from spa_mj.model.signals import SineReference

    _exact(c.reference, SineReference, "the reference")
    p = c.nominal
    Kv = np.asarray(c.K, dtype=float).reshape(-1)
    if Kv.size != 4:
        raise _Unsupported(f"K has {Kv.size} entries, expected 4")
    return [c.reference.amplitude, c.reference.frequency, p.Jd, p.Jl, p.c11, p.c12, p.gr, p.k,
            *Kv.tolist(), 0.0, 0.0, 0.0, 0.0]


def _pack_pid(c) -> list[float]:
    from spa_mj.model.signals import SineReference

    ref = c.surface.reference
    _exact(ref, SineReference, "the reference")
    return [ref.amplitude, ref.frequency, c.kp, c.ki, c.kd, c.tau_d]


def _pack_noise(dist) -> list[float]:
    samples = list(dist._samples)
    return [dist.dt, len(samples), *samples]


def _register_shipped() -> None:
    from spa_mj.controllers.full_rbf import FullRBFController
    from spa_mj.controllers.ideal import IdealController
    from spa_mj.controllers.lqr import LQRController
    from spa_mj.controllers.pid import PIDController
    from spa_mj.controllers.spa import SPAController
    from spa_mj.model.signals import NoDisturbance, NoiseDisturbance, SineDisturbance, StepDisturbance

    register_controller(SPAController, NativeSpec("spa", K.spa_kernel, _pack_spa))
    register_controller(FullRBFController, NativeSpec("full_rbf", K.full_rbf_kernel, _pack_full_rbf))
    register_controller(IdealController, NativeSpec("ideal", K.ideal_kernel, _pack_ideal))
    register_controller(LQRController, NativeSpec("lqr", K.lqr_kernel, _pack_lqr))
    register_controller(PIDController, NativeSpec("pid", K.pid_kernel, _pack_pid))
    register_disturbance(NoDisturbance, NativeDisturbance("none", K.no_disturbance_kernel, lambda d: []))
    register_disturbance(SineDisturbance, NativeDisturbance(
        "sine", K.sine_disturbance_kernel, lambda d: [d.amplitude, d.frequency]))
    register_disturbance(StepDisturbance, NativeDisturbance(
        "step", K.step_disturbance_kernel, lambda d: [d.amplitude, d.t_start]))
    register_disturbance(NoiseDisturbance, NativeDisturbance("noise", K.noise_disturbance_kernel, _pack_noise))


_register_shipped()
