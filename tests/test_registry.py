"""The kind registries dispatch: a toy controller added through the public API runs on both engines."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.linalg import expm

from spa_mj.model import plant
from spa_mj.run.assemble import assemble, make_controller, make_disturbance
from spa_mj.controllers import CONTROLLERS, Controller, ControllerConfig
from spa_mj.infra.registry import Registry, UnknownKind
from spa_mj.scenario import ScenarioError, load_scenario
from spa_mj.infra.schema import Real, key, keys_of, kind_key
from spa_mj.model.signals import DISTURBANCES, Disturbance, DisturbanceConfig
from spa_mj.model.surface import ErrorSurface

# ------------------------------------------------------------------ the toy kinds


class ToyPD(Controller):
    """``u = -(kp e0 + kd e1)`` on the load-angle error and its rate."""

    name = "toy_pd"

    def __init__(self, surface, kp, kd):
        super().__init__(surface)
        self.kp, self.kd = kp, kd

    def evaluate(self, t, x, z):
        r = self.surface.reference.derivatives(t)
        return -(self.kp * (float(x[0]) - r[0]) + self.kd * (float(x[1]) - r[1])), np.zeros(0)


@dataclass(frozen=True)
class ToyPDConfig(ControllerConfig):
    kind: str = kind_key("toy_pd", "a PD on e0 (test)")
    kp: float = key(1.0, Real(0.0, 1e3), unit="N m/rad", doc="proportional gain")
    kd: float = key(0.1, Real(0.0, 1e3), unit="N m s/rad", doc="derivative gain")


def make_toy_pd(sc, reference):
    cfg = sc.controller
    return ToyPD(ErrorSurface(sc.nominal, cfg.c, reference), cfg.kp, cfg.kd)


class ToyConstant(Disturbance):
    kind = "toy_const"

    def __init__(self, level, on):
        super().__init__(on)
        self.level = level

    def value(self, t):
        return self.level


@dataclass(frozen=True)
class ToyConstantConfig(DisturbanceConfig):
    kind: str = kind_key("toy_const", "a constant torque (test)")
    level: float = key(0.25, Real(-10.0, 10.0), unit="N m", doc="the torque")


@pytest.fixture
def toy_kinds():
    CONTROLLERS.register("toy_pd", ToyPDConfig, make_toy_pd)
    DISTURBANCES.register("toy_const", ToyConstantConfig, lambda sc: ToyConstant(sc.disturbance.level, sc.disturbance.on))
    try:
        yield
    finally:
        CONTROLLERS.unregister("toy_pd")
        DISTURBANCES.unregister("toy_const")


TOY_FILE = """
[reference]
amplitude = 0.0
[disturbance]
kind = "none"
[controller]
kind = "toy_pd"
kp = 1.0
kd = 0.1
[sim]
t_final = 0.2
t_steady = 0.1
record_dt = 0.001
"""


def closed_form(t, kp, kd, x0):
    """x(t) = expm((A - B K) t) x0 with K = [kp, kd, 0, 0], xd = 0, d = 0."""
    A, B, _, _ = plant.state_matrices(plant.PAPER)
    Acl = A - B @ np.array([[kp, kd, 0.0, 0.0]])
    return np.array([expm(Acl * ti) @ x0 for ti in t])


def rel_error(x, ref):
    """Per state: max |x - ref| over the run, relative to max |ref|."""
    return np.abs(x - ref).max(axis=0) / np.abs(ref).max(axis=0)


# ------------------------------------------------------------------ the registry


def test_registry_basics():
    reg = Registry("thing.kind")
    reg.register("toy_pd", ToyPDConfig, make_toy_pd)
    assert reg.kinds() == ("toy_pd",) and "toy_pd" in reg
    cfg_cls, factory = reg.get("toy_pd")
    assert cfg_cls is ToyPDConfig and factory is make_toy_pd
    assert reg.config("toy_pd", kp=3).kp == 3.0
    with pytest.raises(ValueError, match="already registered"):
        reg.register("toy_pd", ToyPDConfig, make_toy_pd)
    with pytest.raises(ValueError, match="not 'other'"):
        reg.register("other", ToyPDConfig, make_toy_pd)  # the config's kind must match
    with pytest.raises(UnknownKind, match=r"thing.kind must be one of 'toy_pd', got 'nope'"):
        reg.get("nope")
    reg.unregister("toy_pd")
    assert reg.kinds() == ()
    with pytest.raises(UnknownKind):
        reg.unregister("toy_pd")


def test_builtin_kinds_and_unknown_kinds_raise():
    """The kinds are whatever the registries hold (a new kind needs no edit here): each is
    unique, registered under its config's own default kind, and the scenario's defaults
    (the paper's SPA controller and sine disturbance) are among them, the default listed first."""
    sc = load_scenario(None)
    for registry, default in ((CONTROLLERS, sc.controller.kind), (DISTURBANCES, sc.disturbance.kind)):
        kinds = registry.kinds()
        assert len(set(kinds)) == len(kinds) and default in kinds
        for kind in kinds:
            assert registry.get(kind).config().kind == kind
    assert CONTROLLERS.kinds()[0] == sc.controller.kind == "spa"
    assert "toy_pd" not in CONTROLLERS.kinds() and "toy_const" not in DISTURBANCES.kinds()
    # a scenario whose kind is not registered: assembly refuses instead of guessing
    bogus_ctrl = sc.replace(controller=ToyPDConfig())
    with pytest.raises(UnknownKind, match="controller.kind must be one of .*'toy_pd'"):
        make_controller(bogus_ctrl)
    bogus_dist = sc.replace(disturbance=ToyConstantConfig())
    with pytest.raises(UnknownKind, match="disturbance.kind must be one of .*'toy_const'"):
        make_disturbance(bogus_dist)
    for kind in CONTROLLERS.kinds():
        assert make_controller(load_scenario(None, [f"controller.kind={kind}"])).name == kind


def test_toy_kinds_load_with_their_own_keys(toy_kinds, tmp_path):
    f = tmp_path / "toy.toml"
    f.write_text(TOY_FILE, encoding="utf-8")
    sc = load_scenario(f, ['disturbance={kind = "toy_const", level = -0.5, on = "load"}'])
    assert isinstance(sc.controller, ToyPDConfig) and (sc.controller.kp, sc.controller.kd) == (1.0, 0.1)
    d = make_disturbance(sc)
    assert isinstance(d, ToyConstant) and d.split(3.0) == (0.0, -0.5)
    assert "toy_pd" in CONTROLLERS.kinds()
    # the toy's keys belong to it only, and other kinds' keys are foreign to it
    with pytest.raises(ScenarioError, match=r"unknown key 'controller.eps' for controller.kind = 'toy_pd'"):
        load_scenario(f, ["controller.eps=0.1"])
    # the message names every kind that has the key, in registration order (toy_pd the last)
    owners = [k for k in CONTROLLERS.kinds() if "kd" in {f.name for f in keys_of(CONTROLLERS.get(k).config)}]
    assert owners[-1] == "toy_pd" and len(owners) >= 2  # pid has kd too
    listed = re.escape(", ".join(f"'{k}'" for k in owners))
    with pytest.raises(ScenarioError, match=rf"'controller.kd' for controller.kind = 'spa'.* {listed}; see spa-mj keys controller\)$"):
        load_scenario(None, ["controller.kd=0.1"])
    with pytest.raises(ScenarioError, match=r"controller.kp must be in \[0, 1000\], got 1001"):
        load_scenario(f, ["controller.kp=1001"])
    with pytest.raises(ScenarioError, match="level must be in"):
        load_scenario(None, ['disturbance={kind = "toy_const", level = 11}'])


def test_unregistered_kind_is_refused_again(tmp_path):
    f = tmp_path / "toy.toml"
    f.write_text(TOY_FILE, encoding="utf-8")
    with pytest.raises(ScenarioError, match=r"controller.kind must be one of 'spa', .*got 'toy_pd'"):
        load_scenario(f)


def test_toy_controller_on_the_analytic_engine_matches_the_closed_form(toy_kinds, tmp_path):
    from spa_mj.engines import simulate

    f = tmp_path / "toy.toml"
    f.write_text(TOY_FILE, encoding="utf-8")
    rec = simulate(assemble(load_scenario(f)))
    assert rec.controller == "toy_pd" and not rec.diverged
    x = closed_form(rec.t, 1.0, 0.1, np.array([0.5, 0.0, 0.0, 0.0]))
    assert rel_error(rec.x, x).max() < 1e-7, rel_error(rec.x, x)  # measured 1.7e-9 (rtol 1e-8)
    np.testing.assert_allclose(rec.u, -(1.0 * x[:, 0] + 0.1 * x[:, 1]), atol=1e-7)


def test_toy_controller_on_the_mujoco_engine_matches_the_closed_form(toy_kinds, tmp_path):
    from spa_mj.engines import simulate

    f = tmp_path / "toy.toml"
    f.write_text(TOY_FILE, encoding="utf-8")
    sc = load_scenario(f, ["sim.engine=mujoco", "sim.integrator=RK4", "sim.timestep=1e-4"])
    rec = simulate(assemble(sc))
    assert rec.controller == "toy_pd" and rec.engine == "mujoco" and not rec.diverged
    x = closed_form(rec.t, 1.0, 0.1, np.array([0.5, 0.0, 0.0, 0.0]))
    assert rel_error(rec.x, x).max() < 1e-9, rel_error(rec.x, x)  # RK4 at 1e-4 s: measured 4.5e-12
