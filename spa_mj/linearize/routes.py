"""The three continuous-time linearizations of the CMD (docs/linearize.md, "Routes").

Each route returns a python-control ``StateSpace`` in the paper's state order
``x = [θ2, θ2', θ1, θ1']`` (rad, rad/s), input ``u = Td`` (N m, drive torque)
and output ``y = θ2`` (rad):

``analytic``
    the closed form :func:`spa_mj.model.plant.state_matrices` (docs/equations.md §1);
``python_control``
    ``control.linearize`` of a ``control.nlsys`` whose update function is the
    nonlinear model :func:`spa_mj.model.plant.dynamics`, with the plant's backlash
    (Coulomb friction has no analytic model);
``mujoco``
    models/cmd.xml compiled with the plant and no controller state, ``A`` and
    ``B`` by central differences of ``d.qacc`` through ``mj_forward``, built in
    MuJoCo's ``[qpos, qvel]`` joint order and mapped to the paper's order.

The MuJoCo side goes through :func:`passive_model`, the one place that knows
the engine's model-building names.
"""

from __future__ import annotations

import control
import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.linearize.numerics import STATE_NAMES, mat

__all__ = [
    "analytic_system",
    "python_control_system",
    "mujoco_system",
    "passive_model",
    "load_state",
    "require_no_callbacks",
    "MujocoModel",
]


def _ss(A, B, C, D, name: str) -> control.StateSpace:
    return control.ss(A, B, C, D, inputs=["Td"], outputs=["theta2"], states=list(STATE_NAMES), name=name)


# ---------------------------------------------------------------- analytic


def analytic_system(p: _plant.CMDParams) -> control.StateSpace:
    """The closed form of docs/equations.md §1 as a python-control ``StateSpace``.

    Parameters
    ----------
    p : CMDParams
        Jd, Jl (kg m²), c11, c12 (N m s/rad), gr (-), k (N m/rad).
    """
    A, B, C, D = _plant.state_matrices(p)
    return _ss(A, B, C, D, "analytic")


# ----------------------------------------------------------- python-control


def python_control_system(p: _plant.CMDParams, backlash: float = 0.0, x0=None, u0: float = 0.0) -> control.StateSpace:
    """``control.linearize`` of a ``control.nlsys`` built on :func:`spa_mj.model.plant.dynamics`.

    Parameters
    ----------
    p : CMDParams
    backlash : float
        Dead-band width (rad) of the nonlinear model; at ``z = 0`` inside the band
        the linearization has no spring coupling.
    x0 : array_like, shape (4,), optional
        Operating point, paper order (default 0).
    u0 : float
        Operating drive torque, N m.
    """
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)

    def upd(t, x, u, params):
        return _plant.dynamics(p, x, float(u[0]), backlash=backlash)

    def out(t, x, u, params):
        return np.array([x[0]])

    nl = control.nlsys(upd, out, inputs=["Td"], states=list(STATE_NAMES), outputs=["theta2"], name="cmd_nonlinear")
    lin = control.linearize(nl, x0, [float(u0)])
    return _ss(lin.A, lin.B, lin.C, lin.D, "python_control")


# ------------------------------------------------------------------- MuJoCo


def _engine():
    """The MuJoCo engine's names this module uses (the one place that knows them).

    Returns a namespace with ``compile_passive(scenario) -> MjModel`` (the
    plant and sim settings of the scenario, no controller state: ``n_act = 0``),
    ``paper_indices``, ``state_from_data``, ``set_state`` and
    ``installed_hooks() -> list[str]`` (the MuJoCo global hooks currently set).
    """
    from types import SimpleNamespace

    from spa_mj.engines.mujoco import model as mjm
    from spa_mj.engines.mujoco.callbacks import installed_hooks

    def compile_passive(sc):
        return mjm.compile_model(sc.plant.model, sc.sim, n_act=0, disturbance_on=getattr(sc.disturbance, "on", "drive"))

    return SimpleNamespace(
        compile_passive=compile_passive,
        paper_indices=mjm.paper_indices,
        state_from_data=mjm.state_from_data,
        set_state=mjm.set_state,
        installed_hooks=installed_hooks,
    )


def require_no_callbacks() -> None:
    """Refuse to difference MuJoCo while any of its process-global hooks is set.

    An installed actuator or control callback (a simulation running in this
    process, or a foreign one) would put a controller inside the differences.

    Raises
    ------
    RuntimeError
        Naming the installed hooks.
    """
    busy = _engine().installed_hooks()
    if busy:
        raise RuntimeError(
            "MuJoCo callbacks are installed in this process (" + ", ".join(f"mjcb_{n}" for n in busy) + "): "
            "finite differences would include a controller; linearize outside a running simulation"
        )


class MujocoModel:
    """The passive compiled CMD and what the differences need of it.

    Attributes
    ----------
    m, d : mujoco.MjModel, mujoco.MjData
    T : ndarray, shape (4, 2 nv)
        ``x = T [qpos; qvel]``: MuJoCo's joint order to the paper's order.
    drive_dof : int
        dof address of the drive joint (where a torque in ``qfrc_applied`` is ``Td``).
    state_from_data, set_state : callable
        The engine's converters between ``(m, d)`` and the paper's ``x``.
    """

    def __init__(self, m, T, drive_dof, state_from_data, set_state):
        import mujoco

        self.m = m
        self.d = mujoco.MjData(m)
        self.T = T
        self.drive_dof = int(drive_dof)
        self.state_from_data = state_from_data
        self.set_state = set_state


def passive_model(scenario, timestep: float | None = None) -> MujocoModel:
    """models/cmd.xml compiled with the scenario's plant and sim, no controller state.

    Compiled without callbacks, the user actuators produce no force, so the
    model is the passive CMD with the plant's backlash and friction.

    Parameters
    ----------
    scenario : Scenario
    timestep : float, optional
        Overrides ``sim.timestep`` (s) after compiling.
    """
    mjm = _engine()
    require_no_callbacks()
    m = mjm.compile_passive(scenario)
    if timestep is not None:
        m.opt.timestep = float(timestep)
    if m.nq != m.nv or m.nv != 2:
        raise RuntimeError(f"models/cmd.xml: expected two hinge joints, found nq = {m.nq}, nv = {m.nv}")
    ql, vl, qd, vd = mjm.paper_indices(m)
    nv = m.nv
    T = np.zeros((4, 2 * nv))
    for row, col in enumerate((ql, nv + vl, qd, nv + vd)):
        T[row, col] = 1.0
    return MujocoModel(m, T, vd, mjm.state_from_data, mjm.set_state)


def load_state(mm: MujocoModel, x, tau: float) -> None:
    """Reset ``mm.d`` to the paper-order state ``x`` with drive torque ``tau`` (N m) applied."""
    import mujoco

    mujoco.mj_resetData(mm.m, mm.d)
    mm.set_state(mm.m, mm.d, x)
    mm.d.qfrc_applied[:] = 0.0
    mm.d.qfrc_applied[mm.drive_dof] = tau


def mujoco_system(scenario, x0=None, u0: float = 0.0, eps: float = 1e-6) -> tuple[control.StateSpace, dict]:
    """Continuous-time ``A``, ``B`` of models/cmd.xml by central differences of ``qacc``.

    ``A_mj = [[0, I], [∂qacc/∂qpos, ∂qacc/∂qvel]]`` and ``B_mj = [0; ∂qacc/∂τ]``
    (``τ`` a torque in ``d.qfrc_applied`` on the drive dof: the ``motor`` actuator
    is a user-callback actuator and produces nothing without callbacks), in
    MuJoCo's ``[qpos, qvel]`` order, then ``A = T A_mj Tᵀ``, ``B = T B_mj``.

    Parameters
    ----------
    scenario : Scenario
    x0 : array_like, shape (4,), optional
        Operating point, paper order (default 0).
    u0 : float
        Operating drive torque, N m.
    eps : float
        Central-difference step (rad, rad/s, N m).

    Returns
    -------
    sys : control.StateSpace
        Paper order.
    info : dict
        ``A_native``, ``B_native`` (MuJoCo order), ``native_order``,
        ``actuator_force_max`` (N m, must be 0), ``fd_step``.
    """
    import mujoco

    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    mm = passive_model(scenario)
    m, d, T = mm.m, mm.d, mm.T
    nv = m.nv
    q0 = T.T @ x0  # [qpos; qvel]
    act_max = 0.0

    def qacc(z, tau):
        nonlocal act_max
        load_state(mm, T @ z, tau)
        mujoco.mj_forward(m, d)
        if m.nu:
            act_max = max(act_max, float(np.max(np.abs(d.actuator_force))))
        return d.qacc.copy()

    J = np.zeros((nv, 2 * nv))
    for j in range(2 * nv):
        e = np.zeros(2 * nv)
        e[j] = eps
        J[:, j] = (qacc(q0 + e, u0) - qacc(q0 - e, u0)) / (2 * eps)
    b = (qacc(q0, u0 + eps) - qacc(q0, u0 - eps)) / (2 * eps)
    A_mj = np.zeros((2 * nv, 2 * nv))
    A_mj[:nv, nv:] = np.eye(nv)
    A_mj[nv:, :] = J
    B_mj = np.zeros((2 * nv, 1))
    B_mj[nv:, 0] = b
    sys_ = _ss(T @ A_mj @ T.T, T @ B_mj, np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 1)), "mujoco")
    jn = [m.joint(i).name for i in range(m.njnt)]
    info = {
        "A_native": mat(A_mj),
        "B_native": mat(B_mj),
        "native_order": [f"qpos[{n}]" for n in jn] + [f"qvel[{n}]" for n in jn],
        "actuator_force_max": act_max,
        "fd_step": eps,
    }
    return sys_, info
