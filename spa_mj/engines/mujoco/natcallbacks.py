"""The native callback set: the compiled controller and disturbance of :mod:`spa_mj.native`.

The same protocol as :class:`~spa_mj.engines.mujoco.pycallbacks.PythonCallbacks`
(``hooks()``, ``hold(u)``, ``error``), with the same per-stage semantics:
one controller evaluation per integrator stage, the controller state in
``act`` (continuous mode) or a held ``u`` (sampled mode). The difference is
where the arithmetic runs: numba-compiled C callbacks that read ``mjData``
through field offsets verified against the Python bindings before anything
is installed, with the run's parameters in ``d.userdata``
(:func:`prepare_spec` sizes it), the kernels called through the entry
addresses written there. Nothing per run lives in a global, so one pair of
hooks serves every native ``MjData`` at once (:mod:`.batch`). The compiled
code is cached on disk across processes (:mod:`spa_mj.native.cache`).

A compiled callback cannot raise: where the Python path raises a
floating-point error, the kernel returns inf or NaN and the callbacks count
the evaluation (:attr:`NativeCallbacks.nonfinite`); the run loops turn a
nonzero count into a divergence (:mod:`.loops`).

:func:`choose` picks the set a run asks for (``sim.callbacks``) and says why
it falls back to Python when it must.
"""

from __future__ import annotations

from spa_mj.engines.mujoco.pycallbacks import PythonCallbacks

__all__ = ["NativeCallbacks", "choose", "native_module", "sensor_why_not"]


def native_module():
    """:mod:`spa_mj.native`, imported on first use (it imports numba, about a second)."""
    from spa_mj import native

    return native


class NativeCallbacks:
    """The compiled callbacks installed on one ``MjData`` (a callback-set factory).

    Parameters
    ----------
    m, d : MjModel, MjData
        Compiled from a spec that went through :meth:`prepare_spec`.
    assembly : Assembly
        ``controller`` and ``disturbance`` must have native kernels
        (:func:`spa_mj.native.why_not` is None).
    sampled : bool

    Raises
    ------
    spa_mj.native.NativeError
        The mjData field offsets do not verify against the bindings, or the
        model is not built for this run (nothing has been installed).

    Attributes
    ----------
    kind : str
        ``"native"`` (what ``record.extra["callbacks"]`` reports).
    run : spa_mj.native.NativeRun
    setup_time_s : float
        Verification, parameter writing and (first use in this process)
        loading the compiled code from the disk cache, or compiling it, s.
    """

    kind = "native"
    error = None  # a compiled callback never raises

    def __init__(self, m, d, assembly, sampled: bool):
        native = native_module()
        sensor = assembly.sensor
        self.run = native.install(m, d, assembly.controller, assembly.disturbance, sampled=bool(sampled),
                                  sensor=None if sensor is None or sensor.ideal else sensor)
        self.setup_time_s = self.run.setup_time_s
        layout = native.layout
        self._bad = d.userdata[layout.S_NBAD : layout.S_NBAD + 2]  # S_NBAD, S_TBAD: read at every grid point

    @staticmethod
    def prepare_spec(spec, assembly, sampled: bool) -> None:
        """Size ``spec.nuserdata`` for the run's parameter array (before compiling)."""
        spec.nuserdata = int(native_module().pack(assembly.controller, assembly.disturbance).size)

    def hooks(self) -> dict:
        """``act_bias`` (and ``act_dyn`` in continuous mode with ``n_z > 0``): ctypes objects."""
        return dict(self.run.hooks)

    def hold(self, u: float) -> None:
        """Sampled mode: apply ``u`` (N m) until the next call."""
        self.run.hold(u)

    def evaluate(self, t: float, x, z):
        """``(u, z')`` from the compiled kernel (sampled mode's sample instants)."""
        return self.run.evaluate(t, x, z)

    @property
    def peak_abs_u(self) -> float:
        """Largest ``|u|`` over every stage so far (sampled: every applied held value), N m."""
        return self.run.peak_abs_u

    @property
    def nonfinite(self) -> tuple[int, float]:
        """``(count, first stage time in s)`` of evaluations with a non-finite ``u`` or ``z'``."""
        bad = self._bad
        return int(bad[0]), float(bad[1])


def choose(assembly, callback_set=None):
    """The callback-set factory for a run, and why Python runs when native was asked.

    Parameters
    ----------
    assembly : Assembly
        ``assembly.sim.callbacks`` is ``"native"`` or ``"python"``.
    callback_set : factory, optional
        An explicit factory (tests, instrumentation): used as given.

    Returns
    -------
    (factory, fallback)
        ``fallback`` is None, or one line: why the native callbacks cannot run
        this controller/disturbance (no kernel, e.g. a user-registered
        controller; numba not importable). A failed offset verification is
        found later, at install (:class:`NativeCallbacks` raises
        ``NativeError``); the engine then falls back too.
    """
    if callback_set is not None:
        return callback_set, None
    if getattr(assembly.sim, "callbacks", "native") != "native":
        return PythonCallbacks, None
    try:
        native = native_module()
    except ImportError as exc:  # numba missing or broken: the Python path still runs
        return PythonCallbacks, f"the native callbacks are unavailable ({type(exc).__name__}: {exc})"
    why = native.why_not(assembly.controller, assembly.disturbance)
    if why is not None:
        return PythonCallbacks, why
    why = sensor_why_not(assembly)
    if why is not None:
        return PythonCallbacks, why
    return NativeCallbacks, None


def sensor_why_not(assembly) -> str | None:
    """Why the run's sensor keeps it off the native callbacks (one line), or None.

    The kernels quantise the angles (encoders); measurement noise in
    continuous mode is applied by the Python callbacks only. In sampled mode
    the engine's loop measures at the sample instants, so every sensor runs
    on the native callbacks.
    """
    sensor = assembly.sensor
    if sensor is None or sensor.ideal or assembly.sim.control_mode == "sampled":
        return None
    if sensor.noisy:
        return "sensor.noise_std in continuous mode is applied by the Python callbacks (the kernels model encoders only)"
    return None
