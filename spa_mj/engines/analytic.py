"""The analytic engine: the closed loop of docs/equations.md §1 integrated by SciPy.

The state ``y = [x, z]`` (plant and controller) is integrated with a
stiff-capable implicit method (``sim.method``, default Radau): along an SPA
run the s-dynamics pole sits near ``-f4 K`` with ``f4 ≈ 1.4e4`` and ``K`` up
to a few (docs/equations.md §9), far faster than the plant's own modes. The
solver is stepped here (not through ``solve_ivp``) and sampled on the
uniform record grid through its dense output after every step, so that a
run that fails keeps every grid point it reached. Discontinuities of the
disturbance (a step) are integration breakpoints.

Stepping the solver here also gives the true peak torque: ``peak_abs_u`` is
the largest ``|u|`` at the end of every accepted step (where the step
control put the solution points, microseconds apart inside run 1's transient
spike that the 1 ms grid misses) and at the grid points; Newton iterates and
rejected trial points never enter. ``wall_time_s`` is the integration loop,
``setup_time_s`` the work from the assembly to the loop.

Backlash is the exact dead zone of docs/equations.md §1. Coulomb friction
with stick-slip (:mod:`spa_mj.engines.friction`) holds each shaft's friction
mode (slipping either way, or stuck) fixed over a solver run; after every
accepted step the dense output is searched for a mode change (a velocity
reaching 0, a stuck shaft's net torque passing its friction level), and the
solver is restarted from there with the new modes. Without friction none of
this runs and the engine is unchanged.

Outcome (:mod:`spa_mj.engines.outcome`): every grid point from ``t = 0`` is
checked; a non-finite or overflowing right-hand side (the whole solver runs
under ``np.errstate`` raising on overflow, invalid operations and division
by zero), or a failing solver, ends the run as diverged. When the failure
comes inside a long solver step, the engine goes back to the last accepted
step and integrates towards the failure one grid interval at a time, so
that the tape holds every grid point before it.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.integrate

from spa_mj.model import plant as _plant
from spa_mj.engines.record import Record, record_grid
from spa_mj.engines.friction import StickSlip
from spa_mj.engines.support import require_supported
from spa_mj.engines.outcome import FP_ERRORS, FP_RAISE, Tape, exception_problem, finish, state_problem

__all__ = ["simulate", "closed_loop_rhs"]


class _Stop(Exception):
    """The right-hand side cannot be evaluated: the run diverged at ``t``."""

    def __init__(self, t: float, reason: str):
        super().__init__(reason)
        self.t, self.reason = float(t), reason


class _WorkBound(Exception):
    """The solver's work passed :func:`work_bound`: the run stops, its numerics unresolved."""

    def __init__(self, t: float, evaluations: int, bound: int):
        super().__init__(f"the analytic solver passed its work bound of {bound} right-hand-side evaluations "
                         f"at t = {t:.6g} s ({evaluations} evaluations): the loop is too stiff or too fast for "
                         "sim.method at sim.rtol / sim.atol")
        self.t = float(t)


def work_bound(sim) -> int:
    """The most right-hand-side evaluations one analytic run may spend (docs/engines.md).

    ``LIMITS["analytic_evaluations"]`` plus ``LIMITS["analytic_evaluations_per_point"]``
    per record point at ``rtol >= 1e-8``, the allowance per point growing as
    ``(1e-8 / rtol) ** (1/5)`` for tighter tolerances (the step of a fifth-order
    method shrinks so). Measured: paper run 1 spends 1.3 evaluations per record
    point, the stiff full-weight run 1 42 (394 at rtol 1e-12), so the bound
    leaves an order of magnitude above the stiffest shipped loop; a run that
    needs more is stopped and reported ``unresolved`` instead of running
    without bound.
    """
    from spa_mj.scenario import LIMITS

    points = int(round(sim.t_final / sim.record_dt)) + 1
    per_point = LIMITS["analytic_evaluations_per_point"] * max(1.0, (1e-8 / sim.rtol) ** 0.2)
    return int(LIMITS["analytic_evaluations"] + per_point * points)


class _Failure(Exception):
    """A solver could not go on: at ``t`` for ``reason``; its last accepted ``(t_acc, y_acc)``."""

    def __init__(self, t: float, reason: str, t_acc: float, y_acc):
        super().__init__(reason)
        self.t, self.reason = float(t), reason
        self.t_acc, self.y_acc = float(t_acc), np.array(y_acc, dtype=float)


class _Rhs:
    """``f(t, y)`` of the closed loop, ``y = [x (4), z (n_z)]``.

    The controller is evaluated on the measured state ``sensor.measure(t, x)``
    (the true ``x`` for an ideal sensor) and the plant receives its torque
    through ``plant.saturate`` (the torque limit); ``u`` below is the
    commanded torque.

    Raises :class:`_Stop` when the result is not finite or the controller or
    the dynamics fail on a floating-point error (or on a state that already
    fails the divergence check); any other exception propagates. ``t`` is
    the time of the last evaluation, s; ``y`` (a copy) and ``u`` (N m) are
    its state and torque, so that the torque at an accepted step the solver
    evaluated last (Radau evaluates ``f(t_new, y_new)`` on acceptance) is
    read back instead of computed again (:meth:`_Run.peak_at`).
    """

    def __init__(self, assembly):
        self.params = assembly.plant.params
        self.backlash = assembly.plant.backlash
        self.evaluate = assembly.controller.evaluate
        self.saturate = assembly.plant.saturate
        sensor = assembly.sensor
        self.measure = None if sensor is None or sensor.ideal else sensor.measure
        self.noise_row = None  # the sensor's noise row of the segment being integrated
        self.split = assembly.disturbance.split
        self.bound = float(assembly.sim.divergence_bound)
        self.friction = StickSlip(assembly.plant) if assembly.plant.has_friction else None
        self.out = np.empty(4 + assembly.controller.n_z)
        self.t = 0.0
        self.y = np.full(4 + assembly.controller.n_z, np.nan)
        self.u = math.nan

    def __call__(self, t, y):
        self.t = t
        self.u = math.nan
        out = self.out
        try:
            x = y[:4]
            xm = x if self.measure is None else self.measure(t, x, self.noise_row)
            u, zdot = self.evaluate(t, xm, y[4:])
            self.y[:] = y
            self.u = u
            d_drive, d_load = self.split(t)
            out[:4] = _plant.dynamics(self.params, x, self.saturate(u), d_drive, d_load, self.backlash)
            if self.friction is not None:
                self.friction.apply(out)
            out[4:] = zdot
        except Exception as exc:
            why = exception_problem(exc, y[:4], y[4:], self.bound)
            if why is None:
                raise
            raise _Stop(t, why) from exc
        if not math.isfinite(out.sum()):
            raise _Stop(t, "non-finite state or torque")
        return out.copy()


def closed_loop_rhs(assembly):
    """Return ``f(t, y)`` of the closed loop, ``y = [x (4), z (n_z)]`` (see :class:`_Rhs`)."""
    return _Rhs(assembly)


def _non_finite_message(exc: Exception) -> bool:
    return "inf" in str(exc).lower() or "nan" in str(exc).lower()


class _Run:
    """One analytic run: the solver settings, the right-hand side and the tape."""

    def __init__(self, assembly, tape: Tape):
        sim = assembly.sim
        self.method = getattr(scipy.integrate, sim.method)  # an OdeSolver class: Radau, BDF, LSODA, RK45, ...
        self.rtol, self.atol = sim.rtol, sim.atol
        self.rhs = _Rhs(assembly)
        self.u = assembly.controller.u
        self.tape = tape
        self.bound = work_bound(sim)
        self.grid = tape.t
        self.peak = 0.0
        self.accepted = 0
        self.reused = 0

    def peak_at(self, t: float, y) -> None:
        """Fold ``|u|`` at the accepted step ``(t, y)`` into :attr:`peak` (N m).

        The torque is the right-hand side's own when its last evaluation was
        at exactly this ``(t, y)``, else ``controller.u(t, x, z)``; rejected
        trial points and Newton iterates never enter. A torque that cannot be
        evaluated here (a floating-point failure) is left out: the run fails
        at the next right-hand side evaluation.
        """
        self.accepted += 1
        rhs = self.rhs
        if rhs.t == t and math.isfinite(rhs.u) and np.array_equal(rhs.y, y):
            u = rhs.u
            self.reused += 1
        else:
            try:
                x = y[:4]
                xm = x if rhs.measure is None else rhs.measure(t, x, rhs.noise_row)
                u = self.u(t, xm, y[4:])
            except FP_ERRORS:
                return
        u = abs(float(u))
        if u > self.peak:
            self.peak = u

    def steps(self, ta: float, tb: float, y, t_eval, keep):
        """Drive one solver from ``(ta, y)`` to ``tb``.

        After every accepted step the dense output is evaluated at the new
        points of ``t_eval`` (all of them at once, as ``solve_ivp`` does) and
        ``keep(k, y_k)`` is called for each; it returns False when the tape
        stopped the run. Returns ``y(t_eval[-1])``, or None when stopped.

        Raises
        ------
        _Failure
            The rhs, the solver's own numerics or the solver failed.
        """
        solver = None
        fr = self.rhs.friction
        forced = None
        closed = 0  # evaluations of the solvers a friction event closed
        i = 0
        last = None
        try:
            while True:
                t_acc, y_acc = (ta, y) if solver is None else (solver.t, solver.y)
                try:
                    if solver is None:  # the constructor evaluates the rhs too
                        if fr is not None:  # the friction modes at (ta, y)
                            y = y_acc = fr.start(self.rhs, ta, y, forced)
                        solver = self.method(self.rhs, ta, y, tb, rtol=self.rtol, atol=self.atol)
                    message = solver.step()
                    event = None
                    if fr is not None and solver.status != "failed":
                        event = fr.check(self.rhs, solver.t_old, solver.t, solver.y, solver.dense_output())
                except _Stop as exc:
                    raise _Failure(exc.t, exc.reason, t_acc, y_acc) from exc
                except FP_ERRORS as exc:
                    raise _Failure(self.rhs.t, f"floating-point failure in the solver {type(exc).__name__}: {exc}",
                                   t_acc, y_acc) from exc
                except (ValueError, np.linalg.LinAlgError) as exc:
                    if not _non_finite_message(exc):
                        raise
                    raise _Failure(self.rhs.t, f"solver failed: {exc}", t_acc, y_acc) from exc
                if solver.status == "failed":
                    raise _Failure(solver.t, f"solver failed: {message}", solver.t, solver.y)
                spent = self.tape.steps + closed + solver.nfev + (0 if fr is None else fr.evaluations)
                if spent > self.bound:
                    raise _WorkBound(solver.t, spent, self.bound)
                if event is not None:
                    ta, stopped, forced = event
                    y, last, i = self._cut(solver, ta, fr, stopped, t_eval, i, keep)
                    if y is None:
                        return None
                    closed += int(solver.nfev)
                    solver = None
                    if i == t_eval.size:
                        return last
                    continue
                self.peak_at(solver.t, solver.y)
                j = int(np.searchsorted(t_eval, solver.t, side="right"))
                if j > i:
                    cols = solver.dense_output()(t_eval[i:j])
                    if fr is not None:
                        cols = fr.hold(cols)
                    for k in range(i, j):
                        if not keep(k, cols[:, k - i]):
                            return None
                    last = cols[:, -1]
                    i = j
                if solver.status == "finished":
                    return last
        finally:
            self.tape.steps += closed + (0 if solver is None else int(solver.nfev))

    def _cut(self, solver, t_e: float, fr, stopped, t_eval, i: int, keep):
        """End ``solver``'s step at the friction event ``t_e``: keep the grid points up to it.

        Returns ``(y(t_e), last kept column, next grid index)``, or
        ``(None, None, i)`` when the tape stopped the run. ``stopped`` is the
        velocity index of the slipping shaft whose velocity reached 0 (it
        restarts from exactly 0), or None (a release).
        """
        sol = solver.dense_output()
        y_e = fr.hold(np.array(sol(t_e), dtype=float))
        if stopped is not None:
            y_e[stopped] = 0.0
        last = None
        jn = int(np.searchsorted(t_eval, t_e, side="right"))
        if jn > i:
            cols = fr.hold(sol(t_eval[i:jn]))
            for k in range(i, jn):
                if not keep(k, cols[:, k - i]):
                    return None, None, i
            last = cols[:, -1]
            i = jn
        self.peak_at(t_e, y_e)
        return y_e, (y_e if i == t_eval.size else last), i

    def segment(self, ta: float, tb: float, y, last_segment: bool):
        """Integrate ``[ta, tb]`` (between disturbance breakpoints) from ``y``; return ``y(tb)`` or None."""
        grid, tape = self.grid, self.tape
        from_start = True
        while True:
            inside = (grid >= ta) if from_start else (grid > ta)
            t_eval = np.append(grid[inside & (grid < tb)], tb)
            end = t_eval.size - 1

            def keep(k, col, end=end):
                if k == end and not last_segment:
                    return True  # tb: the next segment's start (kept there if on the grid)
                return tape.keep(col[:4], col[4:])

            try:
                return self.steps(ta, tb, y, t_eval, keep)
            except _Failure as failure:
                resumed = self.rescue(failure, tb, last_segment)
            if resumed is None or resumed[0] >= tb:
                return None if resumed is None else resumed[1]
            ta, y = resumed
            from_start = False

    def rescue(self, failure: _Failure, tb: float, last_segment: bool):
        """After ``failure``: from its last accepted state, one grid interval per solver.

        Returns None when the run stopped (the tape holds every grid point
        before the failure), or ``(t, y)`` past the failure time to resume
        normal stepping from (the failure came from a step too long for the
        trajectory, not from the trajectory).
        """
        grid, tape = self.grid, self.tape
        t, y = failure.t_acc, failure.y_acc
        if tape.n < grid.size and tape.next_t == t and (t < tb or last_segment):
            # the failure came in the first step from a grid point not yet kept
            if not tape.keep(y[:4], y[4:]):
                return None
        targets = grid[tape.n:]
        targets = targets[(targets > t) & (targets <= tb)]
        if targets.size == 0 or targets[-1] < tb:
            targets = np.append(targets, tb)
        for g in targets:
            on_grid = tape.n < grid.size and g == tape.next_t

            def keep(k, col, g=g, on_grid=on_grid):
                if not on_grid or (g == tb and not last_segment):
                    return True
                return tape.keep(col[:4], col[4:])

            try:
                y = self.steps(t, float(g), y, np.array([g]), keep)
            except _Failure as again:
                tape.stop(again.t, again.reason)
                return None
            if y is None:
                return None
            t = float(g)
            if t > failure.t:
                return t, y
        return t, y


def simulate(assembly) -> Record:
    """Integrate ``assembly`` from ``assembly.x0`` to ``sim.t_final``.

    Returns
    -------
    Record
        On the grid of ``sim.record_dt``, under the outcome contract of
        :mod:`spa_mj.engines.outcome`: a run whose state or torque becomes
        non-finite, whose ``|x_i|`` exceeds ``sim.divergence_bound`` at a grid
        point (``t = 0`` included), whose right-hand side overflows or whose
        solver fails is returned with ``diverged = True``, the time, the
        reason and the grid points before it. ``steps`` counts right-hand-side
        evaluations, ``extra["accepted_steps"]`` the solver's accepted steps;
        ``peak_abs_u`` (N m) is the largest ``|u|`` over the accepted steps
        and the grid (:meth:`_Run.peak_at`).

    Raises
    ------
    ScenarioError
        Sampled control (:func:`spa_mj.engines.support.unsupported`).
    """
    require_supported(assembly, "analytic")
    setup0 = time.perf_counter()
    sim = assembly.sim
    ctrl = assembly.controller
    grid = record_grid(sim.t_final, sim.record_dt)
    tape = Tape(grid, ctrl.n_z, sim.divergence_bound)
    run = _Run(assembly, tape)
    y = np.concatenate([np.asarray(assembly.x0, dtype=float), np.asarray(ctrl.initial_state(), dtype=float)])
    breaks = list(assembly.disturbance.breakpoints)
    sensor = assembly.sensor
    noisy = sensor is not None and sensor.noisy
    if noisy:  # the held measurement noise jumps at every noise interval: integrate one interval at a time
        P = sensor.period
        breaks += [k * P for k in range(1, int(math.floor(sim.t_final / P + 1e-7)) + 1)]
    cuts = [0.0]
    for b in sorted(b for b in breaks if 0.0 < b < sim.t_final):
        if b - cuts[-1] > 1e-9 * sim.t_final and sim.t_final - b > 1e-9 * sim.t_final:
            cuts.append(b)
    cuts.append(sim.t_final)
    wall0 = time.perf_counter()
    setup = wall0 - setup0
    extra = {"accepted_steps": 0, "work_bound": run.bound}
    why = state_problem(y[:4], y[4:], tape.bound)
    if why is not None:
        tape.stop(0.0, why)
    else:
        with np.errstate(**FP_RAISE):
            try:
                for k in range(len(cuts) - 1):
                    if noisy:
                        run.rhs.noise_row = sensor.index(cuts[k])
                    y = run.segment(cuts[k], cuts[k + 1], y, k == len(cuts) - 2)
                    if y is None or tape.stopped_at is not None:
                        break
            except _WorkBound as exc:  # not a divergence: the numerics are unresolved (spa_mj.run.numerics)
                tape.stop(exc.t, str(exc))
                extra["unresolved"] = str(exc)
    wall = time.perf_counter() - wall0
    extra["accepted_steps"] = run.accepted
    if run.rhs.friction is not None:
        tape.steps += run.rhs.friction.evaluations
        extra["friction_events"] = run.rhs.friction.events
    return finish(assembly, "analytic", tape, wall, extra, setup_time_s=setup,
                  peak_abs_u=run.peak if run.accepted else None)
