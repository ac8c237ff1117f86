"""models/cmd.xml and the plant/sim -> MjSpec edits (spa_mj.engines.mujoco.model).

Physics checks of the compiled model against docs/equations.md §1: mass
matrix, tendon (gear + spring), damping, the continuous-time Jacobian,
energy, the backlash dead band and Coulomb friction. No controller callbacks
here except where the motor channel itself is checked.
"""

from __future__ import annotations

import dataclasses
import importlib.resources

import mujoco
import numpy as np
import pytest

from spa_mj.model import plant as P
from spa_mj.engines import mujoco as E
from spa_mj.model.plant import CMDParams, Plant
from spa_mj.scenario import SimConfig, load_scenario

#: Non-paper values as well, so that every edit is seen to take effect.
OTHER = Plant(CMDParams(Jd=0.0011, Jl=0.52, c11=0.007, c12=0.09, gr=3.0, k=12.5))
PAPER = Plant()


def fresh(plant=PAPER, n_act=0, **sim):
    m = E.compile_model(plant, SimConfig(**sim), n_act)
    return m, mujoco.MjData(m)


def test_model_is_a_resource_of_the_installed_package():
    """cmd.xml comes from the resource package spa_mj.models (also inside a wheel)."""
    res = importlib.resources.files("spa_mj.models").joinpath("cmd.xml")
    assert res.is_file() and E.model_text() == res.read_text(encoding="utf-8")
    m = mujoco.MjModel.from_xml_string(E.model_text())
    assert (m.nq, m.nv, m.nu, m.ntendon) == (2, 2, 2, 1)


@pytest.mark.parametrize("pl", [PAPER, OTHER], ids=["paper", "other"])
def test_mass_matrix_exact(pl):
    pc = pl.params
    m, d = fresh(pl)
    for x in ([0, 0, 0, 0], [0.7, 0.3, -2.1, 5.0]):  # hinges: independent of the angle
        E.set_state(m, d, x)
        mujoco.mj_forward(m, d)
        M = np.zeros((2, 2))
        mujoco.mj_fullM(m, d, M)
        jd, jl = m.joint("drive").dofadr[0], m.joint("load").dofadr[0]
        assert M[jd, jd] == pc.Jd
        assert M[jl, jl] == pc.Jl
        assert M[jd, jl] == 0.0 and M[jl, jd] == 0.0


@pytest.mark.parametrize("pl", [PAPER, OTHER], ids=["paper", "other"])
def test_tendon_damping_and_options(pl):
    pc = pl.params
    m, _ = fresh(pl, timestep=2e-5, integrator="RK4")
    t = m.tendon("shaft")
    adr, num = int(m.tendon_adr[t.id]), int(m.tendon_num[t.id])
    assert num == 2
    coef = {m.joint(int(m.wrap_objid[adr + i])).name: float(m.wrap_prm[adr + i]) for i in range(2)}
    assert coef == {"drive": 1.0 / pc.gr, "load": -1.0}
    assert m.tendon_stiffness[t.id] == pc.k
    assert list(m.tendon_lengthspring[t.id]) == [0.0, 0.0]
    assert m.tendon_damping[t.id] == 0.0
    assert m.dof_damping[m.joint("drive").dofadr[0]] == pc.c11
    assert m.dof_damping[m.joint("load").dofadr[0]] == pc.c12
    assert np.all(m.dof_armature == 0.0) and np.all(m.dof_frictionloss == 0.0)
    assert np.all(m.opt.gravity == 0.0)
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_AUTORESET
    assert m.opt.timestep == 2e-5
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    # the motor drives the drive joint with unit gear and produces only its bias
    motor = m.actuator("motor")
    assert m.joint(int(motor.trnid[0])).name == "drive" and motor.gear[0] == 1.0
    assert motor.gainprm[0] == 0.0 and motor.biastype[0] == mujoco.mjtBias.mjBIAS_USER


@pytest.mark.parametrize(
    "kind, n_z, dyn",
    [("spa", 1, "mjDYN_USER"), ("full_rbf", 9, "mjDYN_USER"), ("pid", 2, "mjDYN_USER"), ("ideal", 0, "mjDYN_NONE")],
)
def test_actuator_activation_follows_controller(kind, n_z, dyn):
    """The engine gives the motor actdim = controller.n_z in continuous mode, 0 in sampled
    mode (the model the run used is its extra["model_xml"]); compile_model takes n_act as given."""
    from spa_mj.run.assemble import assemble

    for mode, expect in (("continuous", n_z), ("sampled", 0)):
        sc = load_scenario(None, [f"controller.kind={kind}", "sim.engine=mujoco", f"sim.control_mode={mode}",
                                  "sim.t_final=0.002", "sim.t_steady=0.001", "disturbance.on=load"])
        a = assemble(sc)
        assert a.controller.n_z == n_z
        m = mujoco.MjModel.from_xml_string(E.simulate(a).extra["model_xml"])
        motor = m.actuator("motor")
        assert m.actuator_actnum[motor.id] == expect and m.na == expect
        want = dyn if mode == "continuous" else "mjDYN_NONE"
        assert m.actuator_dyntype[motor.id] == getattr(mujoco.mjtDyn, want)
        assert m.joint(int(m.actuator("disturbance").trnid[0])).name == "load"
    m = E.compile_model(PAPER, SimConfig(), n_act=n_z, disturbance_on="drive")
    assert m.na == n_z and m.joint(int(m.actuator("disturbance").trnid[0])).name == "drive"


def test_state_mapping_roundtrip():
    m, d = fresh()
    x = np.array([0.1, -0.2, 0.3, -0.4])
    E.set_state(m, d, x)
    # cmd.xml's joint order is drive, load: qpos = [θ1, θ2]
    assert list(d.qpos) == [0.3, 0.1] and list(d.qvel) == [-0.4, -0.2]
    assert np.array_equal(E.state_from_data(m, d), x)


def _jacobian(m, d, x0, eps=1e-6):
    """Continuous-time (A, B) in the paper's order by central differences of qacc."""
    ql, vl, qd, vd = E.paper_indices(m)
    torque = {"u": 0.0}

    def xdot(x, u):
        torque["u"] = u
        E.set_state(m, d, x)
        mujoco.mj_forward(m, d)
        return np.array([d.qvel[vl], d.qacc[vl], d.qvel[vd], d.qacc[vd]])

    def build():
        return None, {"act_bias": lambda m_, d_, i: torque["u"] if i == m.actuator("motor").id else 0.0}

    with E.callbacks(build):
        A = np.empty((4, 4))
        for j in range(4):
            dx = np.zeros(4)
            dx[j] = eps
            A[:, j] = (xdot(x0 + dx, 0.0) - xdot(x0 - dx, 0.0)) / (2 * eps)
        B = (xdot(x0, eps) - xdot(x0, -eps)) / (2 * eps)
    return A, B


@pytest.mark.parametrize("pl", [PAPER, OTHER], ids=["paper", "other"])
def test_continuous_jacobian_equals_analytic(pl):
    m, d = fresh(pl)
    A, B = _jacobian(m, d, np.array([0.05, -0.1, 0.2, 0.3]))
    A0, B0, _, _ = P.state_matrices(pl.params)
    B0 = np.asarray(B0).reshape(-1)
    # relative to each row's scale (the rows differ by 10^3 in magnitude)
    for i in range(4):
        scale = max(np.max(np.abs(A0[i])), 1.0)
        assert np.max(np.abs(A[i] - A0[i])) <= 1e-8 * scale, (i, A[i], A0[i])
    assert np.max(np.abs(B - B0)) <= 1e-8 * np.max(np.abs(B0))


def _energy(pc, m, d):
    x1, x2, x3, x4 = E.state_from_data(m, d)
    z = x3 / pc.gr - x1
    return 0.5 * pc.Jd * x4**2 + 0.5 * pc.Jl * x2**2 + 0.5 * pc.k * z**2


def test_energy_conserved_without_damping_rk4():
    pc = dataclasses.replace(P.PAPER, c11=0.0, c12=0.0)
    h = 1e-4  # torsional mode ω ≈ 35.6 rad/s: hω ≈ 3.6e-3, RK4 drift ~ t ω (hω)^4 ≈ 3e-8
    m, d = fresh(Plant(pc), timestep=h, integrator="RK4")
    m.opt.enableflags |= mujoco.mjtEnableBit.mjENBL_ENERGY
    E.set_state(m, d, [0.5, 0.0, 0.0, 3.0])
    mujoco.mj_forward(m, d)
    e0 = _energy(pc, m, d)
    assert np.isclose(d.energy.sum(), e0, rtol=1e-14)  # MuJoCo's own energy is the same sum
    worst = 0.0
    for _ in range(50):  # 5 s
        mujoco.mj_step(m, d, nstep=1000)
        worst = max(worst, abs(_energy(pc, m, d) / e0 - 1.0))
    assert worst < 1e-7


@pytest.mark.parametrize("integrator", ["RK4", "Euler", "implicitfast"])
def test_energy_never_increases_with_damping(integrator):
    pc = P.PAPER
    h = 1e-4
    m, d = fresh(PAPER, timestep=h, integrator=integrator)
    E.set_state(m, d, [0.5, 0.0, 0.0, 3.0])
    e = [_energy(pc, m, d)]
    for _ in range(20000):  # 2 s
        mujoco.mj_step(m, d)
        e.append(_energy(pc, m, d))
    e = np.array(e)
    if integrator == "RK4":
        # the physical energy: dE/dt = -c11 θ1'^2 - c12 θ2'^2 <= 0 at every step
        assert np.all(np.diff(e) <= 1e-15 * e[0])
    else:
        # semi-implicit Euler conserves a modified energy, not E itself: E may
        # oscillate by O(hω) within a period but never grows over a period
        period = int(round(2 * np.pi / 35.6 / h))
        peaks = np.maximum.reduceat(e, np.arange(0, e.size, period))
        assert np.all(np.diff(peaks) <= 0.0)
    assert e[-1] < 0.5 * e[0]


@pytest.mark.parametrize("b", [0.02, 0.3])
def test_dead_band_spring_torque_exact(b):
    pc = dataclasses.replace(P.PAPER, c11=0.0, c12=0.0)
    m, d = fresh(Plant(pc, backlash=b))
    assert list(m.tendon_lengthspring[0]) == [-b / 2, b / 2]
    jd, jl = m.joint("drive").dofadr[0], m.joint("load").dofadr[0]
    for zt in (0.0, 0.3 * b, -0.49 * b, 0.5 * b, -0.5 * b, 0.51 * b, -0.8 * b, 2.0 * b, -3.0 * b):
        theta2 = 0.123
        x = [theta2, 0.0, pc.gr * (zt + theta2), 0.0]
        E.set_state(m, d, x)
        mujoco.mj_forward(m, d)
        z = x[2] / pc.gr - x[0]
        assert d.ten_length[0] == pytest.approx(z, abs=1e-15)
        dz = 0.0 if abs(z) <= b / 2 else np.sign(z) * (abs(z) - b / 2)
        tau = pc.k * dz
        assert dz == P.deadzone(z, b)
        if abs(z) < b / 2:
            assert d.qfrc_spring[jd] == 0.0 and d.qfrc_spring[jl] == 0.0
        else:
            assert d.qfrc_spring[jl] == pytest.approx(tau, rel=1e-12, abs=1e-15)
            assert d.qfrc_spring[jd] == pytest.approx(-tau / pc.gr, rel=1e-12, abs=1e-15)
        assert np.all(d.qfrc_damper == 0.0)


def _friction_run(friction, torque, t=1.0, h=1e-5):
    m, d = fresh(Plant(drive_friction=friction), timestep=h)
    jd = m.joint("drive").dofadr[0]
    assert m.dof_frictionloss[jd] == friction
    assert list(m.dof_solref[jd]) == list(E.stiction_solref(h))
    assert np.allclose(m.dof_solimp[jd], E.STICTION_SOLIMP)
    d.qfrc_applied[jd] = torque
    return m, d, jd


def test_friction_sticks_below_breakaway():
    m, d, jd = _friction_run(0.1, 0.08)
    mujoco.mj_step(m, d, nstep=100000)  # 1 s
    assert abs(d.qpos[jd]) < 1e-6
    assert abs(d.qpos[m.joint("load").dofadr[0]]) < 1e-6


@pytest.mark.parametrize("torque", [0.15, -0.4])
def test_friction_slides_above_breakaway(torque):
    friction = 0.1
    m, d, jd = _friction_run(friction, torque)
    expected = (torque - np.sign(torque) * friction) / 0.000425
    mujoco.mj_forward(m, d)  # at rest, z = 0: no spring, no damping
    assert d.qacc[jd] == pytest.approx(expected, rel=1e-6)
    # and while sliding: after 1 ms the drive has moved ½ a t² (spring, damping
    # and velocity-dependent terms are O(t³) there: check to 1%)
    mujoco.mj_step(m, d, nstep=100)
    assert d.qpos[jd] == pytest.approx(0.5 * expected * 1e-3**2, rel=1e-2)
    assert d.qvel[jd] == pytest.approx(expected * 1e-3, rel=1e-2)
