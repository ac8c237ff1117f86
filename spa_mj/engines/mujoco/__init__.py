"""The MuJoCo engine: models/cmd.xml with the controller in actuator callbacks.

Rooms:

* :mod:`.model` — cmd.xml (the resource package ``spa_mj.models``) with the
  plant and the sim settings applied by MjSpec edits; the paper's state order;
* :mod:`.callbacks` — MuJoCo's process-global hooks (:data:`HOOKS`), owned and
  always restored by :func:`callbacks`; MuJoCo's warnings captured instead of
  written to ``MUJOCO_LOG.TXT``;
* :mod:`.pycallbacks` — the Python callback set: one controller evaluation
  per integrator stage, the controller state in ``act`` (the readable reference);
* :mod:`.natcallbacks` — the native callback set (:mod:`spa_mj.native`'s
  compiled kernels, the default ``sim.callbacks = "native"``) and the choice
  between the two, with the fallback reason;
* :mod:`.loops` — the continuous and sampled run loops;
* :mod:`.engine` — :func:`simulate` (= :func:`build_point` + :func:`run_point`);
* :mod:`.batch` — :func:`run_batch`: many runs on threads in one process,
  each bit-identical to the run alone (native callbacks share one set of hooks).

docs/engines.md describes the engine.
"""

from __future__ import annotations

from spa_mj.engines.mujoco.batch import iter_batch, run_batch
from spa_mj.engines.mujoco.callbacks import (
    HOOKS,
    CallbacksBusyError,
    callbacks,
    captured_log,
    hold_callbacks,
    installed_hooks,
    running,
)
from spa_mj.engines.mujoco.engine import Point, build_point, run_point, simulate
from spa_mj.engines.mujoco.model import (
    INTEGRATORS,
    STICTION_SOLIMP,
    STICTION_TIMECONST_STEPS,
    build_spec,
    compile_model,
    model_text,
    paper_indices,
    set_state,
    state_from_data,
    stiction_solref,
)
from spa_mj.engines.mujoco.natcallbacks import NativeCallbacks, choose
from spa_mj.engines.mujoco.pycallbacks import PythonCallbacks

__all__ = [
    "simulate",
    "build_spec",
    "compile_model",
    "model_text",
    "paper_indices",
    "state_from_data",
    "set_state",
    "INTEGRATORS",
    "STICTION_TIMECONST_STEPS",
    "STICTION_SOLIMP",
    "stiction_solref",
    "HOOKS",
    "installed_hooks",
    "callbacks",
    "captured_log",
    "running",
    "CallbacksBusyError",
    "PythonCallbacks",
    "NativeCallbacks",
    "choose",
    "Point",
    "build_point",
    "run_point",
    "run_batch",
    "iter_batch",
    "hold_callbacks",
]
