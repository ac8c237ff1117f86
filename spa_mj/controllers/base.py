"""The controller interface shared by both engines and its config base.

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
the common keys ``kind``, ``c`` and the estimator keys) and a factory
``factory(sc, reference) -> Controller``, registered in :data:`~spa_mj.controllers.registry.CONTROLLERS`
next to its definition (:mod:`spa_mj.controllers.registry`), which wraps every factory so that
``controller.estimator = "observer"`` puts the built controller behind a
Luenberger observer (:class:`spa_mj.controllers.observer.Observed`, docs/equations.md
§10); nothing else has to know about the estimator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spa_mj.infra.errors import ScenarioError
from spa_mj.infra.schema import Choice, ListOf, Real, Section, key, kind_key
from spa_mj.model.surface import floats4

__all__ = [
    "Controller",
    "ControllerConfig",
    "EMPTY",
    "eps_key",
    "DEFAULT_OBSERVER_POLES",
    "DEFAULT_OBSERVER_NOISE",
]

#: ``z'`` of a controller without state.
EMPTY = np.zeros(0)

#: Bound on each of c1, c2, c3.
C_BOUND = 1e6

#: Poles of ``observer_gain = "place"``, 1/s (docs/equations.md §10: about twice
#: the fastest pole of the default LQR loop, |λ| ≈ 51 rad/s, and three times the
#: plant's torsional mode, |λ| ≈ 35.6 rad/s; T·max|λ| = 0.16 at the default 1 ms
#: control period of sampled mode).
DEFAULT_OBSERVER_POLES = (-100.0, -120.0, -140.0, -160.0)

#: Noise intensities of ``observer_gain = "lqe"`` (the default gain): white torque
#: noise on the drive and on the load, (N m)^2 s, and white noise on the measured
#: θ2 and θ1, rad^2 s (docs/equations.md §10). The angles' intensity is the
#: quantisation noise of a 4096-count encoder read every 1 ms,
#: (2π/4096)²/12 · 1e-3 s; the drive carries the unknown torque (the paper's
#: disturbance acts there), the load 1e4 times less, which puts the filter's
#: drive-side bandwidth near (W/(Jd² V))^(1/4) ≈ 1.3e4 rad/s and its load side
#: near 44 rad/s.
DEFAULT_OBSERVER_NOISE = (1.0, 1e-4, 2e-10, 2e-10)

#: Bound on |observer pole|, 1/s.
OBSERVER_POLE_BOUND = 1e6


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
    estimator: str = key(
        "state",
        Choice("state", "observer"),
        doc='what the controller is fed: "state" (the measured x as given) or "observer" (a Luenberger '
            "observer on the nominal model reconstructs x from the measured θ2 and θ1; docs/equations.md §10)",
    )
    observer_gain: str = key(
        "lqe",
        Choice("lqe", "place"),
        doc='observer gain L: "lqe" (Kalman gain from observer_noise) or "place" (poles observer_poles)',
    )
    observer_poles: tuple[float, float, float, float] = key(
        DEFAULT_OBSERVER_POLES,
        ListOf(Real(-OBSERVER_POLE_BOUND, 0.0, hi_open=True), n=4),
        unit="1/s",
        doc='eig(A - L C) for observer_gain = "place": four distinct real poles < 0',
    )
    observer_noise: tuple[float, float, float, float] = key(
        DEFAULT_OBSERVER_NOISE,
        ListOf(Real(0.0, 1e12, lo_open=True), n=4),
        unit="(N m)^2 s, (N m)^2 s, rad^2 s, rad^2 s",
        doc='for observer_gain = "lqe": white-noise intensities of the drive torque, the load torque, '
            "the measured θ2 and the measured θ1",
    )

    def _check(self) -> None:
        p = sorted(self.observer_poles)
        scale = max(abs(v) for v in p)
        for a, b in zip(p, p[1:]):
            if b - a <= 1e-6 * scale:
                raise ScenarioError(
                    f"{self.section}.observer_poles must be four distinct poles, got {list(self.observer_poles)}"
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
    native_kernel : str or spa_mj.native.NativeSpec or None
        The compiled counterpart for the MuJoCo engine's native callbacks,
        or ``"module:attribute"`` naming it (imported on first use); it
        applies to the class that defines it, not to subclasses. None: the
        Python callbacks run this controller.
    """

    name = "base"
    n_z = 0
    n_adaptive = 0
    native_kernel = None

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

    def surface_gain(self, adaptive, hh):
        """The frozen surface gain ``K`` of ``u = -K s`` along a record, N m per unit of ``s``; None if undefined.

        Parameters
        ----------
        adaptive : ndarray (N, n_adaptive)
            The recorded adaptive state.
        hh : ndarray (N,)
            The recorded ``hᵀh``.

        ``f4 K`` is the local loop gain of the surface dynamics
        ``s' = -f4 K s + ...`` (docs/equations.md §9) that the numerical
        sentinel compares with the integrator's stability region. Defined by
        the laws whose torque is a gain times ``s`` (spa, ideal); None for
        the others (their gains are not a frozen multiple of ``s``).
        """
        return None

    def diagnostics(self, t: float, x, z) -> tuple[float, float]:
        """Return ``(s, hᵀh)`` at ``(t, x, z)`` for the record."""
        return self.surface.evaluate(t, floats4(x))[1], self.hth(t, x, z)
