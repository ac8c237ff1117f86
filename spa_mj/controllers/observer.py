"""Output feedback: a Luenberger observer on the nominal CMD feeding any controller, docs/equations.md §10.

With ``controller.estimator = "observer"`` the controller no longer reads
the four states. It measures the two angles ``y = C x = [θ2, θ1]`` and is
evaluated at the estimate ``x̂`` of a full-order observer on the nominal
linear model (friction and backlash absent, the disturbance unknown)::

    x̂' = A x̂ + B u + L (y - C x̂),      C = [[1, 0, 0, 0], [0, 0, 1, 0]]

so that with a linear plant equal to the nominal model and no disturbance
the estimation error ``e = x - x̂`` obeys ``e' = (A - L C) e`` whatever the
controller does. The gain ``L`` (4 x 2) comes from python-control:
``control.place(A.T, C.T, poles).T`` for chosen poles, or
``control.lqe(A, G, C, QN, RN)`` (the steady Kalman-Bucy gain) for white
torque noise on the drive and load shafts (``G = [B_drive, B_load]``) and
white measurement noise on the two angles.

:class:`Observed` is a :class:`~spa_mj.controllers.base.Controller`: its
state is ``z = [z_inner..., x̂ (4)]``, so both engines integrate the observer
with the controller's own state (the analytic engine in the ODE, MuJoCo in
the motor's activation in continuous mode, the run loop's update at the
control rate in sampled mode, where the observer is the exact zero-order-hold
discretisation of the design so that this update lands on it).
:func:`make_observed` is what the controller
registry calls when a scenario asks for the observer
(:func:`spa_mj.controllers.registry.with_estimator`).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.controllers.base import Controller
from spa_mj.infra.errors import ScenarioError

__all__ = [
    "C_MEASURED",
    "Observed",
    "ObserverDesign",
    "design",
    "place_gain",
    "lqe_gain",
    "noise_input",
    "euler_factor",
    "zoh",
    "MAX_LAMBDA_T",
    "make_observed",
]

#: The measurement matrix: ``y = [θ2, θ1] = C x`` with ``x = [θ2, θ2', θ1, θ1']``.
C_MEASURED = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


def _check_observable(A: np.ndarray, C: np.ndarray) -> None:
    """Raise ``ValueError`` when ``(A, C)`` is not observable (rank of ``control.obsv``)."""
    import control

    O = np.asarray(control.obsv(A, C))
    rank = int(np.linalg.matrix_rank(O))
    if rank < A.shape[0]:
        raise ValueError(
            f"the nominal model is not observable from the measured [θ2, θ1]: the observability matrix "
            f"has rank {rank} < {A.shape[0]}"
        )


def noise_input(p: _plant.CMDParams) -> np.ndarray:
    """``G`` (4 x 2): how white torques on the drive and on the load enter ``x'`` (columns in that order)."""
    return np.array([[0.0, 0.0], [0.0, 1.0 / p.Jl], [0.0, 0.0], [1.0 / p.Jd, 0.0]])


def place_gain(A, C, poles) -> np.ndarray:
    """``L`` with ``eig(A - L C) = poles`` by duality: ``control.place(A.T, C.T, poles).T``.

    Raises
    ------
    ValueError
        ``(A, C)`` is not observable, or the placement failed or missed the
        poles by more than 1e-6 of the largest ``|pole|``.
    """
    import control

    A, C = np.asarray(A, dtype=float), np.asarray(C, dtype=float)
    _check_observable(A, C)
    with warnings.catch_warnings():
        # SciPy's YT iteration may stop before its eigenvector-conditioning goal; the
        # poles are still placed, which is checked below.
        warnings.filterwarnings("ignore", message="Convergence was not reached", category=UserWarning)
        L = np.asarray(control.place(A.T, C.T, list(poles)), dtype=float).T
    if not np.all(np.isfinite(L)):
        raise ValueError(f"pole placement of the observer at {list(poles)} gave a non-finite gain")
    got = np.sort_complex(np.linalg.eigvals(A - L @ C))
    want = np.sort_complex(np.asarray(poles, dtype=complex))
    if np.max(np.abs(got - want)) > 1e-6 * np.max(np.abs(want)):
        raise ValueError(f"pole placement of the observer at {list(poles)} reached {got.tolist()} only")
    return L


def lqe_gain(A, G, C, QN, RN) -> tuple[np.ndarray, np.ndarray]:
    """The steady Kalman-Bucy gain ``L`` and its poles ``eig(A - L C)``: ``control.lqe(A, G, C, QN, RN)``.

    Parameters
    ----------
    A, G, C : array_like
        Model, noise input (4 x 2) and measurement (2 x 4) matrices.
    QN : array_like, (2, 2)
        Process-noise intensity, (N m)^2 s.
    RN : array_like, (2, 2)
        Measurement-noise intensity, rad^2 s.

    Raises
    ------
    ValueError
        Not observable, or the Riccati equation has no stabilizing solution
        (python-control's error message is kept).
    """
    import control

    A, C = np.asarray(A, dtype=float), np.asarray(C, dtype=float)
    _check_observable(A, C)
    try:
        L, _, E = control.lqe(A, np.asarray(G, dtype=float), C, np.asarray(QN, dtype=float),
                              np.asarray(RN, dtype=float))
    except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
        raise ValueError(f"control.lqe found no Kalman gain: {exc}") from None
    L = np.asarray(L, dtype=float)
    if not np.all(np.isfinite(L)):
        raise ValueError("control.lqe gave a non-finite Kalman gain")
    return L, np.asarray(E)


def euler_factor(poles, T: float) -> float:
    """``max |1 + λ T|`` over ``poles`` (1/s) at control period ``T`` (s).

    What a forward-Euler observer at the control rate would do to an error
    mode ``e' = λ e`` (``e_{k+1} = (1 + λ T) e_k``); reported for comparison
    (docs/equations.md §10: the sampled observer is discretised exactly instead).
    """
    return float(max(abs(1.0 + complex(lam) * T) for lam in poles))


#: Largest ``T·max|λ|`` of placed poles accepted in sampled mode (docs/equations.md
#: §10): beyond it the discrete poles ``exp(λ T)`` crowd the origin
#: (``exp(-π) ≈ 0.04`` per period, a near dead-beat observer that follows the
#: quantised samples), and a complex pole with ``|Im λ| T > π`` would alias.
MAX_LAMBDA_T = math.pi


def zoh(A, B, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(Φ, Γ)`` of ``x' = A x + B u`` over ``T`` (s)."""
    from scipy.linalg import expm

    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(-1, 1)
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * T)
    return E[:n, :n], E[:n, n]


class ObserverDesign:
    """The observer of a scenario: model, gain, designed and achieved poles.

    Attributes
    ----------
    A : ndarray (4, 4)
        Nominal state matrix.
    B : ndarray (4,)
        Input column, 1/(kg m^2).
    C : ndarray (2, 4)
        :data:`C_MEASURED`.
    L : ndarray (4, 2)
        The observer gain.
    gain : str
        ``"place"`` or ``"lqe"``.
    poles_designed : ndarray of complex (4,)
        ``observer_poles`` (place) or the Kalman filter's poles as ``control.lqe`` returns them.
    poles_achieved : ndarray of complex (4,)
        ``eig(A - L C)``.
    noise : tuple of 4 floats or None
        The lqe intensities (drive torque, load torque, θ2, θ1).
    G : ndarray (4, 2) or None
        lqe: the noise input (:func:`noise_input`).
    T, Phi, Gamma, L_d, poles_discrete_designed, poles_discrete : float, ndarray or None
        Sampled mode only (:meth:`discretise`): control period (s), the exact
        zero-order-hold model, the discrete gain, the poles it was designed
        for (``exp(λ T)``, or those ``control.dlqe`` returns) and
        ``eig(Φ - L_d C)``.
    """

    def __init__(self, A, B, C, L, gain, poles_designed, noise=None):
        self.A = np.asarray(A, dtype=float)
        self.B = np.asarray(B, dtype=float).reshape(-1)
        self.C = np.asarray(C, dtype=float)
        self.L = np.asarray(L, dtype=float)
        self.gain = gain
        self.poles_designed = np.asarray(poles_designed, dtype=complex)
        self.poles_achieved = np.linalg.eigvals(self.A - self.L @ self.C)
        self.noise = noise
        self.G = None
        self.T = None
        self.Phi = self.Gamma = self.L_d = self.poles_discrete = self.poles_discrete_designed = None

    def discretise(self, T: float) -> "ObserverDesign":
        """Add the sampled-mode observer at control period ``T`` (s) and return ``self``.

        ``Φ, Γ`` are the exact zero-order-hold model. ``"place"``: ``L_d``
        places ``eig(Φ - L_d C)`` at ``exp(λ T)`` for the designed poles
        ``λ``, the continuous design's decay per period. ``"lqe"``: ``L_d`` is
        the Kalman gain of the sampled system, ``control.dlqe(Φ, I, C, Qd, Rd)``
        with the process noise integrated over the period (Van Loan,
        ``Qd = ∫ e^{As} G QN Gᵀ e^{Aᵀs} ds``) and the angle noise averaged over
        it (``Rd = RN / T``). Either way a held torque and samples every ``T``
        give ``e_{k+1} = (Φ - L_d C) e_k`` exactly.
        """
        import control
        from scipy.linalg import expm

        self.T = T = float(T)
        self.Phi, self.Gamma = zoh(self.A, self.B, T)
        if self.gain == "place":
            self.poles_discrete_designed = np.exp(self.poles_designed * T)
            self.L_d = place_gain(self.Phi, self.C, self.poles_discrete_designed)
        else:
            wd, wl, v2, v1 = self.noise
            GQG = self.G @ np.diag([wd, wl]) @ self.G.T
            n = self.A.shape[0]
            F = expm(np.block([[-self.A, GQG], [np.zeros((n, n)), self.A.T]]) * T)
            Qd = F[n:, n:].T @ F[:n, n:]
            Qd = 0.5 * (Qd + Qd.T)
            try:
                L_d, _, E = control.dlqe(self.Phi, np.eye(n), self.C, Qd, np.diag([v2, v1]) / T)
            except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
                raise ValueError(f"control.dlqe found no Kalman gain for the sampled observer: {exc}") from None
            self.L_d = np.asarray(L_d, dtype=float)
            self.poles_discrete_designed = np.asarray(E, dtype=complex)
        self.poles_discrete = np.linalg.eigvals(self.Phi - self.L_d @ self.C)
        return self

    @property
    def error_matrix(self) -> np.ndarray:
        """``A - L C``: ``e' = (A - L C) e`` for a plant equal to the nominal model, 1/s."""
        return self.A - self.L @ self.C


def design(nominal: _plant.CMDParams, cfg) -> ObserverDesign:
    """The observer of ``cfg`` (a :class:`~spa_mj.controllers.base.ControllerConfig`) on ``nominal``.

    Raises
    ------
    ValueError
        Not observable, a failed placement or no Kalman gain.
    """
    A, B, _, _ = _plant.state_matrices(nominal)
    C = C_MEASURED
    if cfg.observer_gain == "place":
        poles = tuple(float(v) for v in cfg.observer_poles)
        return ObserverDesign(A, B, C, place_gain(A, C, poles), "place", poles)
    wd, wl, v2, v1 = (float(v) for v in cfg.observer_noise)
    G = noise_input(nominal)
    L, E = lqe_gain(A, G, C, np.diag([wd, wl]), np.diag([v2, v1]))
    d = ObserverDesign(A, B, C, L, "lqe", E, noise=(wd, wl, v2, v1))
    d.G = G
    return d


class Observed(Controller):
    """``inner`` evaluated at the observer's estimate ``x̂`` instead of the state.

    ::

        u, z_inner' = inner.evaluate(t, x̂, z_inner)
        x̂'          = A x̂ + B u_obs + L ([θ2, θ1]_measured - C x̂)

    Only the two measured angles ``x[0]`` (θ2) and ``x[2]`` (θ1) of the ``x``
    handed to :meth:`evaluate` are read; its velocities are ignored.
    ``u_obs`` is ``u`` clipped to ``±torque_limit`` when one is given (the
    torque the drive actually applies, which it knows), else ``u``.

    Parameters
    ----------
    inner : Controller
        Any controller; its ``surface`` and ``n_adaptive`` are this one's.
    L : array_like, (4, 2)
        Observer gain.
    A : array_like, (4, 4)
        Nominal state matrix.
    B : array_like, (4,) or (4, 1)
        Nominal input column.
    x_hat0 : array_like, (4,)
        ``x̂(0)``, rad and rad/s.
    torque_limit : float, optional
        N m, > 0; None (the default) for no clip.
    discrete : ObserverDesign, optional
        Sampled mode: a design after :meth:`ObserverDesign.discretise`. The
        estimate then follows the exact discrete observer
        ``x̂_{k+1} = Φ x̂_k + Γ u_k + L_d (y_k - C x̂_k)``, returned as
        ``x̂' = (x̂_{k+1} - x̂_k)/T`` so that the run loop's update
        ``z + T z'`` at the control rate lands on it.

    Attributes
    ----------
    n_z : int
        ``inner.n_z + 4``.
    x_hat_slice : slice
        Where ``x̂`` sits in ``z``.
    native_kernel : str
        Its compiled counterpart (:mod:`spa_mj.native.observed`): native
        whenever ``inner`` has a kernel.
    """

    native_kernel = "spa_mj.native.observed:OBSERVED"

    def __init__(self, inner: Controller, L, A, B, x_hat0, torque_limit: float | None = None, discrete=None):
        super().__init__(inner.surface)
        self.inner = inner
        self.name = inner.name
        self.n_inner = int(inner.n_z)
        self.n_z = self.n_inner + 4
        self.n_adaptive = int(inner.n_adaptive)
        self.x_hat_slice = slice(self.n_inner, self.n_inner + 4)
        self.L = np.array(L, dtype=float).reshape(4, 2)
        self.A = np.array(A, dtype=float).reshape(4, 4)
        self.B = np.array(B, dtype=float).reshape(4)
        self.M = self.A - self.L @ C_MEASURED  # e' = M e
        self.x_hat0 = np.array(x_hat0, dtype=float).reshape(4)
        self.torque_limit = None if not torque_limit else float(torque_limit)
        self._y = np.zeros(2)
        self.T = None
        if discrete is not None:
            self.T = float(discrete.T)
            self.L_d = np.array(discrete.L_d, dtype=float)
            self.Gamma = np.array(discrete.Gamma, dtype=float).reshape(4)
            self.Phi = np.array(discrete.Phi, dtype=float)
            self.M_d = self.Phi - self.L_d @ C_MEASURED  # e_{k+1} = M_d e_k

    def initial_state(self) -> np.ndarray:
        return np.concatenate([np.asarray(self.inner.initial_state(), dtype=float), self.x_hat0])

    def _split(self, z):
        n = self.n_inner
        return z[:n], np.asarray(z[n : n + 4], dtype=float)

    def evaluate(self, t, x, z):
        z_in, xh = self._split(z)
        u, zdot_in = self.inner.evaluate(t, xh, z_in)
        u = float(u)
        ua = u
        lim = self.torque_limit
        if lim is not None and not -lim <= u <= lim:
            ua = math.copysign(lim, u) if u == u else u
        innov = self._y  # y - C x̂, formed first: L is large (1e8 for the default Kalman gain)
        innov[0] = x[0] - xh[0]
        innov[1] = x[2] - xh[2]
        if self.T is None:
            xhdot = self.A @ xh + self.B * ua + self.L @ innov
        else:
            xhdot = (self.Phi @ xh + self.Gamma * ua + self.L_d @ innov - xh) / self.T
        if self.n_inner == 0:
            return u, xhdot
        out = np.empty(self.n_z)
        out[: self.n_inner] = zdot_in
        out[self.n_inner :] = xhdot
        return u, out

    def x_hat(self, z) -> np.ndarray:
        """``x̂`` out of a controller state ``z`` (a copy), rad and rad/s."""
        return np.array(z[self.x_hat_slice], dtype=float)

    def surface_gain(self, adaptive, hh):
        """The wrapped controller's (its adaptive state leads ``z``)."""
        return self.inner.surface_gain(adaptive, hh)

    def hth(self, t, x, z):
        z_in, xh = self._split(z)
        return self.inner.hth(t, xh, z_in)

    def diagnostics(self, t, x, z):
        """``(s, hᵀh)`` of the inner controller at ``x̂``: what it acted on."""
        z_in, xh = self._split(z)
        return self.inner.diagnostics(t, xh, z_in)


def _sampled_design(sc, d: ObserverDesign) -> ObserverDesign | None:
    """Sampled mode: ``d`` discretised at the control period (placed poles beyond ``T·|λ| = π`` refused)."""
    sim = sc.sim
    if getattr(sim, "control_mode", "continuous") != "sampled":
        return None
    T = float(sim.control_period)
    fastest = float(np.max(np.abs(d.poles_designed)))
    if d.gain == "place" and not fastest * T <= MAX_LAMBDA_T:
        raise ScenarioError(
            f"controller.observer_poles in sampled mode: the fastest pole, |λ| = {fastest:.4g} 1/s, is too fast "
            f"for sim.control_period = {T:g} s: T·max|λ| = {fastest * T:.3g} > π, so exp(λ T) is a near dead-beat "
            f"observer that follows every sample (docs/equations.md §10); use poles with |λ| <= "
            f"{MAX_LAMBDA_T / T:.4g} 1/s"
        )
    return d.discretise(T)


def make_observed(sc, inner: Controller) -> Observed:
    """The observer of scenario ``sc`` around ``inner`` (what the controller registry builds).

    ``x̂(0)`` is the angles of ``sim.x0`` with zero velocities: a drive knows
    the angles it starts from (its encoders), not its velocities. The model
    is ``sc.nominal``; the torque limit, when the scenario's plant has one
    (``plant.torque_limit > 0``), clips the torque fed to the observer.

    Raises
    ------
    ValueError
        The nominal model is not observable from the angles, or no gain (a bad input at validation).
    spa_mj.infra.errors.ScenarioError
        Sampled mode with ``observer_gain = "place"`` and
        ``sim.control_period · max|λ| > π``.

    In sampled mode the observer is the exact discretisation of the design at
    ``sim.control_period`` (:meth:`ObserverDesign.discretise`).
    """
    cfg = sc.controller
    d = design(sc.nominal, cfg)
    sampled = _sampled_design(sc, d)
    x0 = np.asarray(sc.sim.x0, dtype=float)
    limit = float(sc.plant.torque_limit)
    return Observed(inner, d.L, d.A, d.B, (x0[0], 0.0, x0[2], 0.0), torque_limit=limit if limit > 0.0 else None,
                    discrete=sampled)
