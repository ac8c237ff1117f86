"""Batched MuJoCo runs in one process: Python threads, or ``mujoco.batch.Batch``.

:func:`run_batch` runs a list of assemblies and returns their records;
:func:`iter_batch` yields them as they finish. Each point is
:func:`~spa_mj.engines.mujoco.engine.build_point`, then its record loop, the
step plan of :func:`~spa_mj.engines.mujoco.engine.start_point` (a generator
doing all of the run's work but the stepping, on the point's own ``MjData``),
then :func:`~spa_mj.engines.mujoco.engine.end_point`: the very functions
:func:`~spa_mj.engines.mujoco.simulate` calls. Two drivers step the plans
(:data:`DRIVERS`):

* ``"threads"`` (``spa-mj sweep --executor threads``): ``workers`` Python
  threads, each driving one point's plan at a time with ``mujoco.mj_step``,
  which releases the GIL: exactly the run alone, on another thread.
* ``"batch"`` (``--executor batch``): every plan in the consuming thread; the
  points waiting for steps are saved into their rows of a
  ``mujoco.batch.Batch`` (``mjSTATE_INTEGRATION``: time, ``qpos``,
  ``qvel``, ``act``, the warm start, ``userdata`` with the native callbacks'
  parameters and scratch), stepped together by one ``Batch.step`` per
  distinct step count on ``workers`` C++ threads without the GIL, and loaded
  back (:class:`_Lockstep`). MuJoCo documents ``Batch.step`` bit-identical to
  a loop over one ``MjData`` per simulation at any thread count.

Either way a point run in a batch is bit-identical to the point run alone:
tests/test_batch.py checks ``t``, ``x``, ``u``, ``z``, the stage peak, the
step count and MuJoCo's log on both drivers.

Which is faster here. Measured on this project's 2-core machine, quiet (no
other process busy), SPA, RK4 at 2e-5 s, runs of 2 s, 4 rounds, median wall
time of the whole batch, 1 worker / 2 workers:

=========  ========  ==========  ==========  ==========
driver     points    1 worker    2 workers   ratio
=========  ========  ==========  ==========  ==========
threads    4         3.01 s      1.66 s      1.86
batch      4         3.20 s      1.89 s      1.65
threads    8         6.41 s      3.68 s      1.72
batch      8         6.58 s      3.84 s      1.62
=========  ========  ==========  ==========  ==========

``Batch`` synchronises its threads at every record interval (one call per
50 steps), and copies every state row in and out; the threads meet only at
the GIL for the Python work between chunks. So ``"threads"`` is the default.

Why this works. MuJoCo's callbacks are process-global, and ``Batch``
accepts only C ones (it raises ``ValueError`` on Python callbacks), while a
Python callback reads the one ``MjData`` it was built for. The
native callbacks (:mod:`spa_mj.native`) are C functions that keep every
per-run number (parameters and scratch: the stage's ``u``, the peak, the
counters) in each ``MjData``'s ``userdata``, which is part of the state row
``Batch`` saves and restores (``mjSTATE_INTEGRATION``); the compiled code
holds only per-process constants. So one pair of hooks serves every
simulation of the same kernel pair at once. Points are grouped by the hooks
they need (controller kernel x disturbance kernel x whether the motor has
user dynamics, i.e. continuous mode with controller state); a group runs in
waves of :data:`WAVE_PER_WORKER` x ``workers`` points: the wave's models are
compiled with every hook cleared (compiling runs callbacks), the group's
hooks are installed once, the wave's points step until each has ended
(with ``"batch"``, those whose ``MjData`` sizes agree, ``Batch.set_models``,
together), and the hooks are restored. The whole batch holds the callbacks lock
(:func:`~.callbacks.hold_callbacks`): an unrelated run in the same process
is refused meanwhile. MuJoCo's warnings go to the run that raised them
(``"threads"``: the warning handler runs in that run's thread;
``"batch"``: the runs whose warning counters rose in that call), so each
run's ``mujoco_log`` is its own.

Points that cannot share hooks run one after the other through the normal
path (:func:`~spa_mj.engines.mujoco.simulate` under the batch's hold), which
records the fallback: Python callbacks (``sim.callbacks = "python"``, a
controller or disturbance without a kernel, offsets that do not verify: a
Python callback reads the one ``MjData`` it was built for, and ``Batch``
refuses it), and analytic points (no hooks; threads would gain nothing
under the GIL).

Why not ``mujoco.rollout``. It returns every step's state (1e6 steps per
paper run at the default step, where the record loop keeps one step in 50),
and each of its threads steps the elements given to it on one ``MjData``;
driving it one record interval at a time is what ``Batch.step`` does
without the copies.
"""

from __future__ import annotations

import queue
import threading
import time
from contextlib import contextmanager

import mujoco
import numpy as np

from spa_mj.engines.support import EngineError, require_supported
from spa_mj.engines.outcome import FP_RAISE
from spa_mj.engines.mujoco.callbacks import callbacks, hold_callbacks
from spa_mj.engines.mujoco.engine import build_point, end_point, run_point, simulate, start_point
from spa_mj.engines.mujoco.natcallbacks import NativeCallbacks, choose, native_module

__all__ = ["run_batch", "iter_batch", "group_key", "DRIVERS", "WAVE_PER_WORKER"]

#: How a batch steps its points: ``"threads"``, each point's plan on its own Python thread with
#: ``mujoco.mj_step`` (which releases the GIL); ``"batch"``, every point's plan in the consuming
#: thread, the waiting points stepped together by ``mujoco.batch.Batch``.
DRIVERS = ("threads", "batch")

#: Points compiled per wave and worker thread (the wave's models and data are alive at once).
WAVE_PER_WORKER = 4


class _ThreadLog:
    """MuJoCo's warning messages, routed to the run of the thread that raised them.

    MuJoCo calls its warning handler synchronously, in the thread whose
    ``mj_step`` warns; ``append`` is what :func:`~.callbacks.callbacks`
    installs as the handler.
    """

    def __init__(self):
        self._local = threading.local()
        self.unrouted: list[str] = []

    def append(self, message: str) -> None:
        target = getattr(self._local, "target", None)
        (self.unrouted if target is None else target).append(message)

    @contextmanager
    def route(self, target: list):
        self._local.target = target
        try:
            yield
        finally:
            self._local.target = None


def group_key(assembly):
    """The native hooks a point needs (a hashable key), or None: it runs alone.

    None for analytic points and for points whose callbacks are Python
    (asked for, or a fallback that :func:`~.natcallbacks.choose` finds).
    """
    if assembly.sim.engine != "mujoco":
        return None
    factory, _ = choose(assembly)
    if factory is not NativeCallbacks:
        return None
    native = native_module()
    spec = native.native_for(assembly.controller)
    dspec = native.native_disturbance_for(assembly.disturbance)
    dyn = assembly.sim.control_mode != "sampled" and int(assembly.controller.n_z) > 0
    return (spec.kind, id(spec.kernel), dspec.kind, id(dspec.kernel), dyn)


def iter_batch(assemblies, workers: int = 2, driver: str = "threads"):
    """Run ``assemblies``; yield ``(index, record, None)`` or ``(index, None, exception)`` as each ends.

    Parameters
    ----------
    assemblies : sequence of Assembly
    workers : int
        Threads stepping at once (>= 1).
    driver : {"threads", "batch"}
        :data:`DRIVERS`: Python threads stepping with ``mj_step``, or
        ``mujoco.batch.Batch`` (the same record loop, the same bits).

    A point that raises (e.g. a model MuJoCo refuses) is yielded with its
    exception and the others go on; a diverged run is a record. Closing the
    generator early, or an interrupt in the consuming thread, abandons the
    runs at their next grid point and restores the hooks.

    Raises
    ------
    CallbacksBusyError
        Another MuJoCo run is active in this process (before anything runs).
    ValueError
        ``workers < 1``.
    """
    assemblies = list(assemblies)
    workers = int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if driver not in DRIVERS:
        raise ValueError(f"driver must be one of {', '.join(DRIVERS)}, got {driver!r}")
    groups: dict = {}
    alone: list[int] = []
    failed: list[tuple[int, Exception]] = []
    for i, a in enumerate(assemblies):
        try:
            key = group_key(a)
        except Exception as exc:  # e.g. a pack that fails: that point's error
            failed.append((i, exc))
            continue
        if key is None:
            alone.append(i)
        else:
            groups.setdefault(key, []).append(i)
    for i, exc in failed:
        yield i, None, exc
    with hold_callbacks() as hold:
        size = WAVE_PER_WORKER * workers
        for members in groups.values():
            for w0 in range(0, len(members), size):
                refused: list[int] = []
                yield from _wave(assemblies, members[w0:w0 + size], workers, hold, refused, driver)
                alone.extend(refused)
        for i in sorted(alone):
            try:
                a = assemblies[i]
                if a.sim.engine == "mujoco":
                    rec = simulate(a, hold=hold)
                else:
                    from spa_mj.engines.analytic import simulate as any_engine

                    rec = any_engine(a)
            except Exception as exc:
                yield i, None, exc
                continue
            yield i, rec, None


def _wave(assemblies, members, workers, hold, refused, driver):
    """Compile the wave's points, install their shared hooks once, step them together."""
    NativeError = native_module().NativeError
    built: dict = {}
    errors: list = []

    def build():
        hooks = None
        for i in members:
            a = assemblies[i]
            t0 = time.perf_counter()
            try:
                require_supported(a, "mujoco")
                point = build_point(a, NativeCallbacks, None, t0=t0, allow_fallback=False)
            except NativeError:
                refused.append(i)  # runs alone, through the fallback
                continue
            except Exception as exc:
                errors.append((i, exc))
                continue
            h = point.cbs.hooks()
            if hooks is None:
                hooks = h
            elif h != hooks:  # not the group's compiled pair: cannot share the hooks
                refused.append(i)
                continue
            built[i] = point
        return None, hooks or {}

    router = _ThreadLog()
    with callbacks(build, router, hold=hold):
        for i, exc in errors:
            yield i, None, exc
        if driver == "batch":
            yield from _step_wave(built, workers, router)
        else:
            yield from _thread_wave(built, workers, router)


_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)
_LAYOUT = ("nq", "nv", "nu", "na", "nbody", "njnt", "ngeom", "nsite", "ntendon", "nwrap", "nsensor",
           "nsensordata", "nuserdata", "nmocap", "neq", "nplugin", "nkey")


def _layout(m) -> tuple:
    """What must agree for models to share one ``Batch`` (MjData's sizes)."""
    return tuple(int(getattr(m, name, 0)) for name in _LAYOUT)


class _Lockstep:
    """The points of one wave, stepped together on a :class:`mujoco.batch.Batch`.

    Every point's record loop is its step plan (:func:`~.engine.start_point`:
    a generator that does all of the run's work but the stepping, on the
    point's own ``MjData``). :meth:`run` resumes each plan until it asks for
    ``n`` steps, saves the point's state (``mjSTATE_INTEGRATION``: time,
    ``qpos``, ``qvel``, ``act``, the warm start, ``userdata`` with the native
    callbacks' parameters and scratch, ...) into its row of the batch, steps
    every waiting point at once (one ``Batch.step`` per distinct ``n``, on
    the batch's C++ threads, without the GIL), loads each row back into its
    ``MjData`` with MuJoCo's warning counters, and resumes the plans. So the
    Python work is the serial run's, on the same ``MjData``, and the stepping
    is ``mj_step`` on the same state (MuJoCo documents ``Batch.step``
    bit-identical to a loop over one ``MjData`` per simulation at any thread
    count). MuJoCo's warning messages, raised on the batch's threads, are
    given to the points whose counters rose during that call.
    """

    def __init__(self, points: list, nthread: int, router: _ThreadLog):
        from mujoco.batch import Batch

        self.points, self.router = points, router
        models = [p.m for p in points]
        self.batch = Batch(models[0], nsim=len(points), nthread=max(1, min(nthread, len(points))))
        if len(points) > 1:
            self.batch.set_models(models)
        self.state, self.warning = self.batch.state, self.batch.warning
        self.logs: list[list[str]] = [[] for _ in points]
        self.pending: dict[int, int] = {}  # simulation -> the steps its plan asked for
        self.runs: list = [None] * len(points)
        self.plans: list = [None] * len(points)
        self.wall0 = [0.0] * len(points)

    def run(self):
        """Step every point to its end; yield ``(sim, record, None)`` or ``(sim, None, exception)``."""
        from mujoco.batch import SimulationError

        outer = np.geterr()
        with np.errstate(**FP_RAISE):
            for sim, point in enumerate(self.points):
                self.runs[sim], self.plans[sim] = start_point(point)
                self.wall0[sim] = time.perf_counter()
                yield from self._resume(sim, None, outer)
            while self.pending:
                groups: dict[int, list[int]] = {}
                for sim in sorted(self.pending):
                    groups.setdefault(self.pending.pop(sim), []).append(sim)
                for nstep, sims in groups.items():
                    ids = np.asarray(sims, dtype=np.int32)
                    before = self.warning[ids, :, 1].sum(axis=1)
                    seen = len(self.router.unrouted)
                    failed: dict[int, str] = {}
                    try:
                        self.batch.step(ids, nstep=nstep)
                    except SimulationError as exc:  # those simulations kept their state
                        failed = {int(i): self.batch.error(int(i)) or str(exc) for i in exc.ids}
                    except Exception as exc:  # the call itself failed: every point of it
                        failed = dict.fromkeys(sims, f"{type(exc).__name__}: {exc}")
                    self._route(sims, ids, before, seen)
                    for sim in sims:
                        if sim in failed:
                            error = EngineError(f"MuJoCo raised while stepping: {failed[sim]}")
                            yield from self._resume(sim, error, outer)
                            continue
                        point = self.points[sim]
                        mujoco.mj_setState(point.m, point.d, self.state[sim], _SPEC)
                        warning = self.warning[sim]
                        if warning.any():
                            for w, stat in enumerate(point.d.warning):
                                stat.lastinfo, stat.number = int(warning[w, 0]), int(warning[w, 1])
                        yield from self._resume(sim, None, outer)

    def _resume(self, sim: int, error, outer):
        """Run point ``sim``'s plan to its next request (``error``: thrown into it); at its end, its outcome."""
        plan = self.plans[sim]
        try:
            nstep = next(plan) if error is None else plan.throw(error)
        except StopIteration:
            wall = time.perf_counter() - self.wall0[sim]
            with np.errstate(**outer):
                try:
                    record = end_point(self.points[sim], self.runs[sim], self.logs[sim], wall)
                except Exception as exc:
                    yield sim, None, exc
                else:
                    yield sim, record, None
            self._free(sim)
            return
        except Exception as exc:
            self._free(sim)
            yield sim, None, exc
            return
        point = self.points[sim]
        mujoco.mj_getState(point.m, point.d, self.state[sim], _SPEC)
        self.pending[sim] = int(nstep)

    def _free(self, sim: int) -> None:
        self.runs[sim] = self.plans[sim] = None

    def _route(self, sims, ids, before, seen: int) -> None:
        messages = self.router.unrouted[seen:]
        if not messages:
            return
        del self.router.unrouted[seen:]
        rose = [sims[j] for j in np.flatnonzero(self.warning[ids, :, 1].sum(axis=1) > before)]
        for sim in rose:
            self.logs[sim].extend(messages)
        if not rose:
            self.router.unrouted.extend(messages)


def _thread_wave(built: dict, workers: int, router: _ThreadLog):
    """Step the built points on up to ``workers`` Python threads, each point's plan with
    ``mujoco.mj_step`` (:func:`~.engine.run_point`); yield their outcomes as they end."""
    todo: queue.SimpleQueue = queue.SimpleQueue()
    for i in built:
        todo.put(i)
    done: queue.SimpleQueue = queue.SimpleQueue()
    cancel = threading.Event()

    def work():
        while not cancel.is_set():
            try:
                i = todo.get_nowait()
            except queue.Empty:
                return
            log: list[str] = []
            try:
                with router.route(log):
                    done.put((i, run_point(built[i], log, cancel), None))
            except BaseException as exc:  # reported to the consuming thread
                done.put((i, None, exc))
            finally:
                built[i] = None  # free the model and data

    threads = [threading.Thread(target=work, name=f"spa-mj-batch-{k}", daemon=True)
               for k in range(min(workers, len(built)))]
    for t in threads:
        t.start()
    try:
        for _ in range(len(built)):
            while True:
                try:
                    item = done.get(timeout=0.25)
                    break
                except queue.Empty:
                    if not any(t.is_alive() for t in threads) and done.empty():
                        raise EngineError("the batch's worker threads ended before every point was run") from None
            yield item
    finally:
        cancel.set()
        for t in threads:
            t.join()


def _step_wave(built: dict, workers: int, router: _ThreadLog):
    """Step the built points together (:class:`_Lockstep`) on ``workers`` MuJoCo threads; yield
    their outcomes as they end. Points whose models cannot share a batch run one by one."""
    parts: dict = {}
    for i, point in built.items():
        parts.setdefault(_layout(point.m), []).append(i)
    for members in parts.values():
        try:
            lock = _Lockstep([built[i] for i in members], workers, router)
        except ValueError:  # models MuJoCo will not batch together: one after the other, with mj_step
            for i in members:
                log: list[str] = []
                try:
                    with router.route(log):
                        yield i, run_point(built[i], log), None
                except Exception as exc:
                    yield i, None, exc
                built[i] = None
            continue
        for sim, rec, exc in lock.run():
            built[members[sim]] = None  # free the model and data
            yield members[sim], rec, exc


def run_batch(assemblies, workers: int = 2, driver: str = "threads") -> list:
    """Run every assembly (MuJoCo points on ``workers`` threads); return their records in order.

    Parameters
    ----------
    assemblies : sequence of Assembly
    workers : int
        Threads stepping at once (>= 1).
    driver : {"threads", "batch"}
        See :func:`iter_batch`.

    Returns
    -------
    list of Record
        ``records[i]`` is ``assemblies[i]``'s, bit-identical to
        ``spa_mj.engines.simulate(assemblies[i])`` (timings apart).

    Raises
    ------
    Exception
        The first point's (in order) that raised, after every point has ended.
    CallbacksBusyError
        Another MuJoCo run is active in this process.
    """
    assemblies = list(assemblies)
    out: list = [None] * len(assemblies)
    errors: dict = {}
    for i, rec, exc in iter_batch(assemblies, workers, driver):
        if exc is None:
            out[i] = rec
        else:
            errors[i] = exc
    if errors:
        raise errors[min(errors)]
    return out
