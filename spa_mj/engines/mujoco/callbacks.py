"""MuJoCo's process-global hooks: one list, saved, cleared, installed and always restored.

MuJoCo's callbacks (``mjcb_control``, ``mjcb_act_dyn``, ...) and its warning
handler are global to the process, not to a model or a data object. A run
therefore owns all of them for its duration: :func:`callbacks` clears every
hook in :data:`HOOKS` (a foreign one would fire inside the run, or break
compilation), compiles, installs the run's own hooks and restores every
previous one on any exit. :func:`captured_log` routes MuJoCo's warnings into a
list instead of the file ``MUJOCO_LOG.TXT`` in the current directory and the
console. :func:`installed_hooks` tells another user of MuJoCo (e.g. a
finite-difference linearization, which must see the passive model) whether
any hook is set.

One run at a time owns the hooks (a lock, never waited on: a second run is
refused). A batch of runs that share one set of native hooks
(:mod:`.batch`) takes the lock once for all of them with
:func:`hold_callbacks` and installs each group's hooks through
``callbacks(build, log, hold=...)``; an unrelated run is refused meanwhile.
"""

from __future__ import annotations

import threading
from contextlib import ExitStack, contextmanager

import mujoco

from spa_mj.engines.support import EngineError

__all__ = ["HOOKS", "CallbacksBusyError", "CallbacksHold", "installed_hooks", "callbacks", "hold_callbacks", "running",
           "captured_log", "log_text"]

_KNOWN = ("control", "passive", "act_dyn", "act_gain", "act_bias", "sensor", "time", "contactfilter")
_EXPOSED = sorted(n[len("set_mjcb_"):] for n in dir(mujoco)
                  if n.startswith("set_mjcb_") and hasattr(mujoco, "get_mjcb_" + n[len("set_mjcb_"):]))

#: Every process-global ``mjcb_*`` hook the bindings expose (a ``set_mjcb_<name>`` /
#: ``get_mjcb_<name>`` pair): for MuJoCo 4.0 control, passive, act_dyn, act_gain,
#: act_bias, sensor, time, contactfilter; any hook a newer MuJoCo adds comes after.
HOOKS: tuple[str, ...] = tuple([n for n in _KNOWN if n in _EXPOSED] + [n for n in _EXPOSED if n not in _KNOWN])

_BUSY = threading.Lock()


class CallbacksBusyError(EngineError):
    """A MuJoCo run is already using the process-global callbacks."""


def _get(name):
    return getattr(mujoco, f"get_mjcb_{name}")()


def _set(name, fn) -> None:
    getattr(mujoco, f"set_mjcb_{name}")(fn)


def installed_hooks() -> list[str]:
    """Names in :data:`HOOKS` whose callback is currently set (not ``None``).

    This is what the bindings report: after ``mujoco.mj_resetCallbacks()`` the
    C hooks are cleared but the getters still return the old objects.
    """
    return [name for name in HOOKS if _get(name) is not None]


def running() -> bool:
    """True while a run holds the callbacks (:func:`callbacks` or :func:`hold_callbacks`, any thread)."""
    return _BUSY.locked()


def _busy() -> CallbacksBusyError:
    return CallbacksBusyError(
        "a MuJoCo simulation is already running in this process: MuJoCo's callbacks are "
        "process-global, so runs cannot overlap (run parallel studies in separate processes, "
        "or as one batch: spa-mj sweep --executor threads)"
    )


class CallbacksHold:
    """The lock on MuJoCo's hooks, held across several installs (:func:`hold_callbacks`)."""

    def __init__(self):
        self.active = True
        self.installed = False


@contextmanager
def hold_callbacks():
    """Own MuJoCo's callbacks for a batch of runs: yields a :class:`CallbacksHold`.

    Pass it as ``hold`` to :func:`callbacks` for each set of hooks the batch
    installs (one at a time; each is restored on leaving its context).
    Another run (without this hold) is refused with
    :class:`CallbacksBusyError` until this context exits.

    Raises
    ------
    CallbacksBusyError
        A run holds the callbacks already.
    """
    if not _BUSY.acquire(blocking=False):
        raise _busy()
    token = CallbacksHold()
    try:
        yield token
    finally:
        token.active = False
        _BUSY.release()


@contextmanager
def callbacks(build, log: list | None = None, hold: CallbacksHold | None = None):
    """Own MuJoCo's global hooks for the duration of a run; always restore them.

    Parameters
    ----------
    build : callable () -> (value, hooks)
        Called with every hook of :data:`HOOKS` cleared. Compiles the model
        (and whatever must exist before the callbacks: compiling runs the
        control callback once, which fails for a Python callback) and returns
        ``value``, what the context yields, and ``hooks``, a dict from names
        in :data:`HOOKS` to the callbacks to install (Python callables or
        native ``ctypes`` function objects); the hooks not named stay ``None``
        for the duration of the context.
    log : list, optional
        When given, MuJoCo's warnings from ``build`` on are appended to it
        (:func:`captured_log`, under the same ownership: nothing goes to
        ``MUJOCO_LOG.TXT`` or the console). Any object with ``append(str)``
        will do (a batch routes each message to the run of the thread that
        raised it).
    hold : CallbacksHold, optional
        The batch's lock (:func:`hold_callbacks`), already held: this
        context then takes no lock of its own.

    Every hook in :data:`HOOKS` is saved on entry and restored on every exit:
    normal, an exception raised in ``build`` or inside a callback (it
    propagates out of ``mj_step`` unchanged), or KeyboardInterrupt.

    Raises
    ------
    CallbacksBusyError
        A run holds the callbacks already (this process, any thread), before
        anything is touched; with ``hold``: the hold has ended, or another
        install under it is still active.
    TypeError
        ``hooks`` names a hook not in :data:`HOOKS`.
    """
    if hold is not None:
        if not hold.active or hold.installed:
            raise _busy()
        hold.installed = True
        try:
            with _installed(build, log) as value:
                yield value
        finally:
            hold.installed = False
        return
    if not _BUSY.acquire(blocking=False):
        raise _busy()
    try:
        with _installed(build, log) as value:
            yield value
    finally:
        _BUSY.release()


@contextmanager
def _installed(build, log):
    """Save and clear every hook, ``build``, install its hooks, yield, restore (the lock is the caller's)."""
    with ExitStack() as stack:
        if log is not None:
            stack.enter_context(_capture(log))
        previous = {name: _get(name) for name in HOOKS}
        try:
            for name in HOOKS:
                _set(name, None)
            value, hooks = build()
            unknown = set(hooks) - set(HOOKS)
            if unknown:
                raise TypeError(f"unknown MuJoCo callbacks {sorted(unknown)}")
            for name in HOOKS:
                _set(name, hooks.get(name))
            yield value
        finally:
            for name in HOOKS:
                _set(name, previous[name])


@contextmanager
def captured_log():
    """Collect MuJoCo's warning messages; nothing goes to ``MUJOCO_LOG.TXT`` or the console.

    MuJoCo's default handler appends every warning (e.g. "Nan, Inf or huge
    value in QACC at DOF 0") to ``MUJOCO_LOG.TXT`` in the current directory
    and prints it. Inside this context the bindings' warning hook
    (``mujoco.set_mju_user_warning``) appends the message to the yielded
    list instead, and the default handler's file output is off
    (``MjLogConfig.logto_file``) for anything that would bypass the hook.
    The previous handler and configuration are restored on every exit.
    MuJoCo errors are unaffected: the bindings raise them as
    ``mujoco.FatalError``. A run captures its own warnings through
    ``callbacks(build, log)``; this context is for MuJoCo work outside a run
    (e.g. a finite-difference linearization).

    Yields
    ------
    list of str
        The messages, in order (MuJoCo reports the first occurrence of each
        warning kind per ``MjData``; ``d.warning`` counts them all).
    """
    messages: list[str] = []
    with _capture(messages):
        yield messages


@contextmanager
def _capture(messages: list):
    previous = mujoco.get_mju_user_warning()
    config = mujoco.MjLogConfig.get()
    to_file = config.logto_file
    try:
        config.logto_file = False
        config.set()
        mujoco.set_mju_user_warning(messages.append)
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
        config.logto_file = to_file
        config.set()


def log_text(messages) -> str:
    """``MUJOCO_LOG.TXT``-style text of captured messages (``WARNING: <message>`` lines, no dates)."""
    return "".join(f"WARNING: {m}\n" for m in messages)
