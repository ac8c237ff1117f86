"""Batched MuJoCo runs in one process: threads, each stepping its own MjData.

:func:`run_batch` runs a list of assemblies on ``workers`` threads and
returns their records; :func:`iter_batch` yields them as they finish. Each
point is :func:`~spa_mj.engines.mujoco.engine.build_point` then
:func:`~spa_mj.engines.mujoco.engine.run_point`, the very functions
:func:`~spa_mj.engines.mujoco.simulate` calls, on that point's own model and
data: a point run in a batch is bit-identical to the point run alone by
construction (tests/test_batch.py checks ``t``, ``x``, ``u``, ``z``).

Why this works. MuJoCo's callbacks are process-global, but the native
callbacks (:mod:`spa_mj.native`) keep every per-run number (parameters and
scratch: the stage's ``u``, the peak, the counters) in each ``MjData``'s
``userdata``; the compiled code holds only per-process constants. So one pair
of hooks serves every ``MjData`` of the same kernel pair at once, and
``mujoco.mj_step`` releases the GIL while it steps. Points are grouped by the
hooks they need (controller kernel x disturbance kernel x whether the motor
has user dynamics, i.e. continuous mode with controller state); a group runs
in waves of :data:`WAVE_PER_WORKER` x ``workers`` points: the wave's models are
compiled with every hook cleared (compiling runs callbacks), the group's hooks
are installed once, the threads take points from the wave until it is empty,
and the hooks are restored. The whole batch holds the callbacks lock
(:func:`~.callbacks.hold_callbacks`): an unrelated run in the same process
is refused meanwhile. MuJoCo's warnings are routed to the run of the thread
that raised them (each run's ``mujoco_log`` is its own).

Points that cannot share hooks run one after the other through the normal
path (:func:`~spa_mj.engines.mujoco.simulate` under the batch's hold), which
records the fallback: Python callbacks (``sim.callbacks = "python"``, a
controller or disturbance without a kernel, offsets that do not verify: a
Python callback reads the one ``MjData`` it was built for, so such runs
cannot overlap), and analytic points (no hooks; threads would gain nothing
under the GIL).

Why not ``mujoco.rollout`` or ``mujoco.Batch``. Both step on C++ threads of
their own and accept C callbacks. ``rollout`` returns every step's state
(2e6 steps per paper run, where the record loop keeps one step in 100), and
each of its threads steps the elements given to it on one ``MjData``, so
points with different parameters in ``userdata`` cannot share a thread.
``Batch`` keeps one state row per simulation (``userdata`` included) and,
through ``set_models``, one model per simulation of a common layout; but the
record loop on it would be a second implementation: step the simulations
still running one record interval at a time (``step(ids, nstep=100)``),
read and check every grid point, stop a simulation at its first failure
(MuJoCo's warnings included) and, in sampled mode, evaluate every controller
in Python at each sample instant: the same Python work per point and
interval as here, without the bit-identity to a serial run by construction.
The measured throughput does not pay for that.

Measured on this project's 2-core machine, idle otherwise, 8 SPA points of
run 1 (different γ), h = 1e-5, native callbacks, wall time of the whole batch:

==========================  ==========  ===========  =======
                            1 thread    2 threads    ratio
==========================  ==========  ===========  =======
threads, Euler, 2 s each    4.76 s      2.92 s       1.63
threads, RK4, 1 s each      7.92 s      4.45 s       1.78
``Batch``, Euler, 2 s each  4.18 s      2.39 s       1.75
==========================  ==========  ===========  =======

``Batch`` there is driven one record interval at a time and only copies the
state out: no grid-point checks, no record (the Python work that a batch
with the record loop would add back, about the difference). The threads'
ratio is below 2 by the Python work between chunks, which holds the GIL
(largest under Euler, where a chunk of 100 steps is cheapest).
"""

from __future__ import annotations

import queue
import threading
import time
from contextlib import contextmanager

from .. import EngineError, require_supported
from .callbacks import callbacks, hold_callbacks
from .engine import build_point, run_point, simulate
from .natcallbacks import NativeCallbacks, choose, native_module

__all__ = ["run_batch", "iter_batch", "group_key", "WAVE_PER_WORKER"]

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


def iter_batch(assemblies, workers: int = 2):
    """Run ``assemblies``; yield ``(index, record, None)`` or ``(index, None, exception)`` as each ends.

    Parameters
    ----------
    assemblies : sequence of Assembly
    workers : int
        Threads stepping at once (>= 1).

    A point that raises (e.g. a model MuJoCo refuses) is yielded with its
    exception and the others go on; a diverged run is a record. Closing the
    generator early, or an interrupt in the consuming thread, stops the
    threads at their next grid point and restores the hooks.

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
                yield from _wave(assemblies, members[w0:w0 + size], workers, hold, refused)
                alone.extend(refused)
        for i in sorted(alone):
            try:
                a = assemblies[i]
                if a.sim.engine == "mujoco":
                    rec = simulate(a, hold=hold)
                else:
                    from .. import simulate as any_engine

                    rec = any_engine(a)
            except Exception as exc:
                yield i, None, exc
                continue
            yield i, rec, None


def _wave(assemblies, members, workers, hold, refused):
    """Compile the wave's points, install their shared hooks once, step them on threads."""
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
        yield from _threads(built, workers, router)


def _threads(built: dict, workers: int, router: _ThreadLog):
    """Step the built points on up to ``workers`` threads; yield their outcomes as they end."""
    if not built:
        return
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


def run_batch(assemblies, workers: int = 2) -> list:
    """Run every assembly (MuJoCo points on ``workers`` threads); return their records in order.

    Parameters
    ----------
    assemblies : sequence of Assembly
    workers : int
        Threads stepping at once (>= 1).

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
    for i, rec, exc in iter_batch(assemblies, workers):
        if exc is None:
            out[i] = rec
        else:
            errors[i] = exc
    if errors:
        raise errors[min(errors)]
    return out
