"""What both engines share: the support check and the outcome contract of every run.

Each outcome case runs on both engines and is checked against
``spa_mj.engines.outcome.violations`` (the tape is exactly the grid points
before ``diverged_at``, every kept point finite and within the bound) plus
the case's own expectation. Runs are short (at most 1 s of simulated time).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from spa_mj import engines
from spa_mj.run.assemble import assemble
from spa_mj.run.pipeline import validate
from spa_mj.controllers.base import Controller
from spa_mj.engines.outcome import Tape, exception_problem, state_problem, violations
from spa_mj.model.plant import Plant
from spa_mj.engines.record import record_grid
from spa_mj.scenario import ScenarioError, load_scenario

ENGINES = ["analytic", "mujoco"]


def sc_of(*overrides, engine="analytic"):
    return load_scenario(None, [*overrides, f"sim.engine={engine}"])


def with_sim(a, **changes):
    """The assembly with ``sim`` fields replaced (values the scenario checks would refuse)."""
    return dataclasses.replace(a, sim=dataclasses.replace(a.sim, **changes))


# ------------------------------------------------- what the engines support (pipeline.validate)


def _unsupported_cases():
    base = load_scenario(None, ["sim.t_final=1", "sim.t_steady=0.5"])
    sim = base.sim
    R = dataclasses.replace
    return [
        ("analytic sampled", base.replace(sim=R(sim, control_mode="sampled")), "sim.control_mode"),
        ("mujoco record_dt", base.replace(sim=R(sim, engine="mujoco", timestep=3e-5)), "sim.record_dt"),
        ("mujoco control_period", base.replace(sim=R(sim, engine="mujoco", control_mode="sampled",
                                                       control_period=1.5e-5)), "sim.control_period"),
        ("mujoco steps", base.replace(sim=R(sim, engine="mujoco", t_final=1e5, timestep=1e-5, t_steady=1.0)),
         "MuJoCo steps exceeds the limit"),
    ]


@pytest.mark.parametrize("name, sc, key", _unsupported_cases(), ids=[c[0] for c in _unsupported_cases()])
def test_validate_refuses_what_the_engine_cannot_run_in_one_line(name, sc, key):
    with pytest.raises(ScenarioError) as err:
        validate(sc)
    msg = str(err.value)
    assert key in msg and "\n" not in msg
    # simulate refuses the same way, before anything runs
    with pytest.raises(ScenarioError, match="sim.|plant."):
        engines.simulate(assemble(sc))


def test_validate_accepts_what_the_engines_run():
    base = load_scenario(None, [])
    R = dataclasses.replace
    validate(base)
    validate(base.replace(plant=R(base.plant, drive_friction=0.1), sim=R(base.sim, engine="mujoco")))
    # Coulomb friction runs on both engines (the analytic one with stick-slip events)
    validate(base.replace(plant=R(base.plant, drive_friction=0.1, load_friction=0.05)))
    validate(base.replace(sim=R(base.sim, engine="mujoco", control_mode="sampled",
                                               control_period=2e-3)))
    # the limit is inclusive and the scenario's own: exactly LIMITS["mujoco_steps"] steps pass
    n = engines.max_mujoco_steps()
    validate(base.replace(sim=R(base.sim, engine="mujoco", timestep=1e-5, t_final=n * 1e-5)))


# ------------------------------------------------------------------- the shared check


def test_state_problem_and_exception_problem():
    assert state_problem([0.0, 0.0, 0.0, 0.0], [0.0], 1.0) is None
    assert "divergence_bound" in state_problem([0.0, 0.0, -1.5, 0.0], [], 1.0)
    assert state_problem([0.0, math.nan, 0.0, 0.0], [], 1.0) == "non-finite state"
    assert state_problem([0.0, 0.0, 0.0, 0.0], [math.inf], 1.0) == "non-finite state"
    ok = [0.0, 0.0, 0.0, 0.0]
    assert "floating-point" in exception_problem(OverflowError("x"), ok, [], 1.0)
    assert "floating-point" in exception_problem(ZeroDivisionError("x"), ok, [], 1.0)
    assert exception_problem(KeyError("a bug"), ok, [], 1.0) is None  # a bug propagates
    assert "raised KeyError" in exception_problem(KeyError("x"), [2.0, 0, 0, 0], [], 1.0)
    assert exception_problem(KeyboardInterrupt(), [2.0, 0, 0, 0], [], 1.0) is None


def test_tape_keeps_until_the_first_bad_point():
    tape = Tape(np.arange(5) * 0.1, 1, bound=1.0, with_u=True)
    assert tape.keep([0, 0, 0, 0], [0.0], 0.5)
    assert not tape.keep([0, 0, 0, 0], [0.0], math.nan)
    assert tape.n == 1 and tape.stopped_at == 0.1 and tape.reason == "non-finite torque"
    tape.stop(0.3, "later")  # the first stop wins
    assert tape.stopped_at == 0.1


# ------------------------------------------------------------------ outcome, both engines


def _contract(r, sim):
    assert violations(r, sim) == []


@pytest.mark.parametrize("engine", ENGINES)
def test_initial_state_beyond_bound_diverges_at_zero(engine):
    """x0 = [0.5, 0, 0, 0] with bound 0.1: diverged at t = 0 on both engines, empty tape."""
    a = assemble(sc_of("sim.x0=[0.5, 0.0, 0.0, 0.0]", "sim.divergence_bound=0.1",
                       "sim.t_final=0.1", "sim.t_steady=0.05", engine=engine))
    r = engines.simulate(a)
    assert r.diverged and r.diverged_at == 0.0 and "divergence_bound = 0.1" in r.reason
    assert r.t.size == 0
    _contract(r, a.sim)


class _NaNAfter(Controller):
    """Zero torque until ``t_bad``, NaN after (n_z = 0)."""

    name = "nan_after"

    def __init__(self, surface, t_bad):
        super().__init__(surface)
        self.t_bad = t_bad

    def evaluate(self, t, x, z):
        return (math.nan if t > self.t_bad else 0.0), np.zeros(0)


@pytest.mark.parametrize("engine", ENGINES)
def test_nan_torque_keeps_the_tape_to_the_last_good_grid_point(engine):
    # Euler: every evaluation of a step from t_k lies at t_k, so the NaN after 0.5 s first
    # touches the step that starts at 0.5 s (under RK4 the stage at t_k + h already does)
    a = assemble(sc_of("controller.kind=ideal", "sim.t_final=1", "sim.t_steady=0.5", "sim.integrator=Euler",
                       "sim.timestep=1e-5", engine=engine))
    a = dataclasses.replace(a, controller=_NaNAfter(a.controller.surface, 0.5))
    r = engines.simulate(a)
    assert r.diverged and "non-finite" in r.reason
    # every grid point up to 0.5 s (where the torque is still 0) is on the tape
    assert r.t.size == 501 and r.t[-1] == 0.5
    assert 0.5 < r.diverged_at <= 0.501 + 1e-12
    assert np.all(r.u == 0.0)
    _contract(r, a.sim)


def _overflow_assembly(case, engine):
    """The overflow cases: values that pass validation, or an assembly built past it."""
    t = ["sim.t_final=0.2", "sim.t_steady=0.1"]
    if case == "disturbance 1e150":
        return assemble(sc_of("disturbance.amplitude=1e150", *t, engine=engine))
    if case == "reference 1e100":
        return assemble(sc_of("reference.amplitude=1e100", "controller.rbf.input_scale=auto", *t, engine=engine))
    a = assemble(sc_of(*t, engine=engine))
    if case == "atol 1e-200":  # refused by the scenario's range since; built past it, as a solver setting
        sim = copy.copy(a.sim)
        object.__setattr__(sim, "atol", 1e-200)
        return dataclasses.replace(a, sim=sim)
    if case == "Jd 1e-308":  # the simulated plant only; the controller keeps its nominal model
        return dataclasses.replace(a, plant=Plant(dataclasses.replace(a.plant.params, Jd=1e-308)))
    raise AssertionError(case)


@pytest.mark.parametrize("case", ["disturbance 1e150", "reference 1e100", "atol 1e-200", "Jd 1e-308"])
def test_analytic_overflow_is_a_diverged_run_not_a_traceback(case):
    a = _overflow_assembly(case, "analytic")
    with _no_runtime_warning():
        r = engines.simulate(a)
    assert r.diverged and r.reason
    assert r.t.size >= 1 and r.t[0] == 0.0  # x0 itself is fine: it is on the tape
    _contract(r, a.sim)


class _no_runtime_warning:
    """Fail on any RuntimeWarning (an overflow must be caught, not printed)."""

    def __enter__(self):
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("error", RuntimeWarning)
        return self

    def __exit__(self, *exc):
        return self._cm.__exit__(*exc)


@pytest.mark.parametrize("case", ["disturbance 1e150", "reference 1e100"])
def test_mujoco_overflow_is_a_diverged_run(case):
    a = _overflow_assembly(case, "mujoco")
    with _no_runtime_warning():
        r = engines.simulate(a)
    assert r.diverged and r.reason and r.t.size >= 1
    assert r.extra["mujoco_log"].startswith("WARNING: ")  # MuJoCo saw the blow-up too
    _contract(r, a.sim)


def test_mujoco_refuses_an_uncompilable_plant_in_one_line():
    a = _overflow_assembly("Jd 1e-308", "mujoco")
    with pytest.raises(engines.EngineError) as err:
        engines.simulate(a)
    assert "mjMINVAL" in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("engine", ENGINES)
def test_finished_runs_keep_the_contract(engine):
    a = assemble(sc_of("controller.rbf.input_scale=auto", "sim.t_final=0.2", "sim.t_steady=0.1", engine=engine))
    r = engines.simulate(a)
    assert not r.diverged and r.t.size == record_grid(0.2, a.sim.record_dt).size
    _contract(r, a.sim)


def test_finish_folds_the_grid_torque_into_the_peak():
    """``peak_abs_u`` below the kept grid's max |u| is raised to it; None (not measured) stays None."""
    from spa_mj.engines.outcome import finish

    a = assemble(sc_of("controller.kind=lqr", "sim.t_final=0.01", "sim.t_steady=0"))
    tape = Tape(record_grid(0.01, a.sim.record_dt), a.controller.n_z, a.sim.divergence_bound)
    z0 = a.controller.initial_state()
    for t in tape.t:
        assert tape.keep(a.x0 * (1 - 10 * t), z0)
    grid = finish(a, "analytic", tape, 0.0)
    top = float(np.max(np.abs(grid.u)))
    assert grid.peak_abs_u is None and top > 0
    assert finish(a, "analytic", tape, 0.0, peak_abs_u=0.0).peak_abs_u == top
    assert finish(a, "analytic", tape, 0.0, peak_abs_u=2 * top).peak_abs_u == 2 * top
    r = finish(a, "analytic", tape, 1.5, setup_time_s=0.25)
    assert (r.wall_time_s, r.setup_time_s) == (1.5, 0.25)
