"""The Python callback set: the controller and the disturbance in MuJoCo's actuator callbacks.

A *callback set* is what the run loops (:mod:`.loops`) plug into MuJoCo. It
is built once per run, after compiling, by a factory
``factory(m, d, assembly, sampled)`` (the factory may also have
``prepare_spec(spec, assembly, sampled)``, called on the MjSpec before
compiling), and provides:

``hooks() -> dict``
    The callbacks to install, by name in
    :data:`~spa_mj.engines.mujoco.callbacks.HOOKS` (Python callables, or
    native ``ctypes`` function objects).
``hold(u)``
    Sampled mode: the torque (N m) the motor applies until the next call.
``error``
    ``(exception, x)`` of a controller evaluation that raised inside a
    callback (``x`` the stage's plant state), else None.
``kind``
    What ``record.extra["callbacks"]`` reports (``"python"``, ``"native"``).
``peak_abs_u`` (optional)
    The largest ``|u|`` the motor received over every integrator stage so
    far, N m (NaN once a non-finite torque was applied).
``nonfinite`` (optional)
    ``(count, first time)`` of evaluations that gave a non-finite ``u`` or
    ``z'`` without raising (a compiled set); a nonzero count ends the run as
    diverged.
``evaluate(t, x, z)`` (optional)
    What sampled mode calls at the sample instants (default: the controller's).

The callbacks read ``x`` from ``qpos``/``qvel`` and, in continuous mode,
the controller state ``z`` from the motor's ``act``; the loops own both.
:class:`PythonCallbacks` is this set in Python; the native (compiled) set
:class:`~spa_mj.engines.mujoco.natcallbacks.NativeCallbacks` has the same
semantics, and any other factory can be slotted in through
:func:`~spa_mj.engines.mujoco.simulate`'s ``callback_set`` argument.
"""

from __future__ import annotations

import numpy as np

from spa_mj.engines.mujoco.model import paper_indices

__all__ = ["PythonCallbacks"]


class PythonCallbacks:
    """Per-run state shared by the callbacks: one controller evaluation per stage.

    Continuous mode. At every integrator stage (once per step under Euler and
    implicitfast, four times under RK4 at t, t+h/2, t+h/2, t+h, each with
    that stage's qpos, qvel and act) ``mj_fwdActuation`` first computes the
    activation derivatives of all actuators, then their forces. So:

    * n_z > 0: ``act_dyn`` of ``motor`` (the first actuator callback of the
      stage) reads the stage's ``x`` (qpos, qvel), ``z`` (``act``) and time
      ``d.time``, evaluates ``u, z' = controller.evaluate(t, x, z)`` once,
      keeps ``u`` and hands ``z'`` to MuJoCo as ``act_dot`` (the return value
      when n_z = 1; written into ``d.act_dot`` when n_z > 1, where MuJoCo
      ignores the return value); ``act_bias`` of ``motor`` returns the kept ``u``;
    * n_z = 0 (``motor`` has ``dyntype none``): ``act_bias`` of ``motor``
      evaluates and returns ``u``;
    * ``act_bias`` of ``disturbance`` returns ``d(t)`` at the same stage time.

    Sampled mode: ``act_bias`` of ``motor`` returns the held ``u``
    (:meth:`hold`), ``disturbance`` as above.

    The controller is evaluated on the measured state ``sensor.measure(t, x)``
    of the stage (continuous mode; the true ``x`` for an ideal sensor). The
    bias callback returns the *commanded* torque; with a torque limit MuJoCo
    clips it to the motor's ``forcerange`` where it applies the force.

    Every ``u`` the motor's ``act_bias`` returns updates :attr:`peak_abs_u`
    (the same commanded values the native set's peak sees).
    """

    kind = "python"

    def __init__(self, m, d, assembly, sampled: bool):
        ctrl = assembly.controller
        self.evaluate = ctrl.evaluate
        sensor = assembly.sensor
        # continuous mode: the controller sees sensor.measure(t, x); sampled mode measures in the loop
        self.measure = None if (sampled or sensor is None or sensor.ideal) else sensor.measure
        self.dist_value = assembly.disturbance.value
        self.motor = int(m.actuator("motor").id)
        self.n_z = int(ctrl.n_z)
        self.sampled = bool(sampled)
        self.ql, self.vl, self.qd, self.vd = paper_indices(m)
        self.qpos, self.qvel = d.qpos, d.qvel  # views, stable for the life of d
        self.x = np.zeros(4)
        if not self.sampled and self.n_z:
            adr = int(m.actuator_actadr[self.motor])
            self.z = d.act[adr : adr + self.n_z]
            self.act_dot = d.act_dot[adr : adr + self.n_z]
        else:
            self.z = np.zeros(self.n_z)
            self.act_dot = None
        self.u = 0.0
        self.peak = 0.0  # max |u| returned by the motor's act_bias; NaN sticks
        self.error = None  # (exception, x at the failing stage)

    @property
    def peak_abs_u(self) -> float:
        """Largest ``|u|`` over every stage so far (sampled: every applied held value), N m."""
        return self.peak

    def hold(self, u: float) -> None:
        """Sampled mode: apply ``u`` (N m) until the next call."""
        self.u = float(u)

    # -- the hot path ---------------------------------------------------------
    def _stage(self, t):
        """Evaluate the controller at this stage; return ``(u, z')``."""
        x = self.x
        qpos, qvel = self.qpos, self.qvel
        x[0] = qpos[self.ql]
        x[1] = qvel[self.vl]
        x[2] = qpos[self.qd]
        x[3] = qvel[self.vd]
        try:
            if self.measure is not None:
                return self.evaluate(t, self.measure(t, x), self.z)
            return self.evaluate(t, x, self.z)
        except BaseException as exc:
            self.error = (exc, x.copy())
            raise

    def act_dyn_scalar(self, m, d, i):
        self.u, zdot = self._stage(d.time)
        return zdot[0]

    def act_dyn_vector(self, m, d, i):
        self.u, zdot = self._stage(d.time)
        self.act_dot[:] = zdot
        return 0.0

    def _note(self, u) -> None:
        a = abs(u)
        if not a <= self.peak and self.peak == self.peak:  # a larger |u|, or the first NaN
            self.peak = a

    def act_bias_held(self, m, d, i):
        if i == self.motor:
            u = self.u
            self._note(u)
            return u
        return self.dist_value(d.time)

    def act_bias_eval(self, m, d, i):
        if i == self.motor:
            u = self._stage(d.time)[0]
            self._note(u)
            return u
        return self.dist_value(d.time)

    def hooks(self) -> dict:
        """The callbacks to install for this run's mode and ``n_z``."""
        if self.sampled:
            return {"act_bias": self.act_bias_held}
        if self.n_z == 1:
            return {"act_dyn": self.act_dyn_scalar, "act_bias": self.act_bias_held}
        if self.n_z > 1:
            return {"act_dyn": self.act_dyn_vector, "act_bias": self.act_bias_held}
        return {"act_bias": self.act_bias_eval}
