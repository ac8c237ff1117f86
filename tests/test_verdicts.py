"""Verdicts the numerics have earned: statuses, the sentinel, the refinement and the work bound.

The closed-form case is the ideal law: it makes the surface dynamics exactly
``s' = -s/ε`` (docs/equations.md §4), so its local loop gain is ``f4 K = 1/ε``
when the nominal model is the plant, and an explicit step ``h`` is stable on
it only while ``h/ε`` stays inside the method's stability interval. With
``ε = 5e-6`` RK4 at the default ``h = 2e-5`` is outside (``h/ε = 4 > 2.785``)
and at ``1e-5`` inside: the sentinel trips, the run is refined and resolves.
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.run import numerics, outputs, pipeline
from spa_mj.scenario import ScenarioError, load_scenario, tracking_bound
from spa_mj.studies.stats import study_stats

SHORT = ["sim.t_final=0.2", "sim.t_steady=0.1", "disturbance.kind=none"]
IDEAL = ["controller.kind=ideal", *SHORT]
ENGAGED = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml"


def _mujoco(*sets):
    return load_scenario(None, [*sets, "sim.engine=mujoco"])


# ----------------------------------------------------------------- the pieces


def test_stability_intervals_are_the_methods_own():
    """|R(-r)| = 1 at the end of the real stability interval, |R| < 1 just inside, > 1 just outside."""
    rk4 = np.polynomial.Polynomial([1, 1, 1 / 2, 1 / 6, 1 / 24])
    euler = np.polynomial.Polynomial([1, 1])
    for name, R in (("RK4", rk4), ("Euler", euler), ("implicitfast", euler)):
        r = numerics.STABILITY_INTERVAL[name]
        assert abs(abs(R(-r)) - 1.0) < 1e-12
        assert abs(R(-r * 0.999)) < 1.0 < abs(R(-r * 1.001))


def test_tracking_bound_rule():
    assert tracking_bound(load_scenario(None, [])) == 1.0  # |reference.amplitude| of the paper
    assert tracking_bound(load_scenario(None, ["reference.amplitude=-0.3"])) == 0.3
    assert tracking_bound(load_scenario(None, ["reference.amplitude=0", "sim.x0=[0.25, 0, 0, 0]"])) == 0.25
    assert tracking_bound(load_scenario(None, ["reference.amplitude=0", "sim.x0=[0, 0, 0, 0]"])) == 0.0
    assert tracking_bound(load_scenario(None, ["sim.max_tracking_error=0.02"])) == 0.02
    with pytest.raises(ScenarioError, match="sim.max_tracking_error"):
        load_scenario(None, ["sim.max_tracking_error='often'"])


def test_agreement_rule():
    a = {"rms_error_ss": 0.1, "max_error_ss": 0.2, "final_adaptive": 1.0}
    assert numerics.agree(a, dict(a, rms_error_ss=0.1009), "ok", "ok", 1e-3)[0]
    ok, why = numerics.agree(a, dict(a, rms_error_ss=0.102), "ok", "ok", 1e-3)
    assert not ok and "rms_error_ss" in why
    assert not numerics.agree(a, a, "ok", "lost_track", 1e-3)[0]
    assert not numerics.agree(a, dict(a, max_error_ss=None), "ok", "ok", 1e-3)[0]
    d = {"diverged_at": 1.0}
    assert numerics.agree(d, {"diverged_at": 1.001}, "diverged", "diverged", 1e-3)[0]
    assert not numerics.agree(d, {"diverged_at": 1.5}, "diverged", "diverged", 1e-3)[0]


def test_every_metrics_entry_is_declared_and_the_table_is_generated():
    sc = load_scenario(None, SHORT)
    doc = pipeline.run(sc).metrics
    assert set(doc) <= set(outputs.names()), set(doc) - set(outputs.names())
    assert doc["status"] == "ok" and doc["numerics"]["resolved"] and doc["status_reason"] is None
    from spa_mj import docgen  # the generated section of docs/results.md is the declarations' table

    assert "metrics" in docgen.GENERATORS and docgen.out_of_date(docgen.default_root()) == []


# ---------------------------------------------------- the loop gain, by hand


def test_ideal_loop_gain_is_one_over_eps_on_both_engines():
    """f4 K = 1/ε exactly (nominal = plant), so max_loop_gain = 1/ε and sentinel = (h/ε)/r(RK4)."""
    eps = 0.01
    for engine in ("analytic", "mujoco"):
        sc = load_scenario(None, [*IDEAL, f"controller.eps={eps}", f"sim.engine={engine}"])
        doc = pipeline.run(sc).metrics
        assert doc["max_loop_gain"] == pytest.approx(1 / eps, rel=1e-12)
        expected = 0.0 if engine == "analytic" else (2e-5 / eps) / numerics.STABILITY_INTERVAL["RK4"]
        assert doc["numerics"]["sentinel"] == pytest.approx(expected, rel=1e-12)
        assert doc["status"] == "ok" and not doc["numerics"]["tripped"]


def test_spa_loop_gain_from_the_recorded_state(tmp_path):
    """max_loop_gain = max over the record of f4 φ̂ hᵀh / (2a²), recomputed from trajectory.npz."""
    from spa_mj.model.plant import f4

    a = 0.7
    sc = load_scenario(None, ["sim.t_final=0.5", "sim.t_steady=0.25", f"controller.a={a}"])
    res = pipeline.run(sc, tmp_path / "run")
    tape = np.load(tmp_path / "run" / "trajectory.npz")
    by_hand = np.max(f4(sc.plant.model.params) * tape["adaptive"][:, 0] * tape["hh"] / (2 * a * a))
    assert res.metrics["max_loop_gain"] == pytest.approx(float(by_hand), rel=1e-12) and by_hand > 0
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["max_loop_gain"] == res.metrics["max_loop_gain"]


def test_lqr_has_no_loop_gain_and_a_quiet_sentinel():
    doc = pipeline.run(load_scenario(None, [*SHORT, "controller.kind=lqr", "sim.engine=mujoco"])).metrics
    assert doc["max_loop_gain"] is None and doc["numerics"]["sentinel"] == 0.0 and doc["status"] == "ok"


def test_sentinel_is_the_same_on_the_native_and_python_paths():
    docs = [pipeline.run(load_scenario(ENGAGED, ["sim.engine=mujoco", "sim.t_final=0.3", "sim.t_steady=0.1",
                                                 f"sim.callbacks={cb}"])).metrics for cb in ("native", "python")]
    assert docs[0]["callbacks"] == "native" and docs[1]["callbacks"] == "python"
    assert docs[0]["numerics"]["sentinel"] == docs[1]["numerics"]["sentinel"] > 0
    assert docs[0]["max_loop_gain"] == docs[1]["max_loop_gain"]


# ------------------------------------------------------- trip, refine, resolve


def test_a_run_that_trips_is_refined_and_resolves():
    res = pipeline.run(_mujoco(*IDEAL, "controller.eps=5e-6"))
    n = res.metrics["numerics"]
    steps = [a["timestep"] for a in n["attempts"]]
    assert steps == [2e-5, 1e-5, 5e-6]
    assert n["attempts"][0]["sentinel"] == pytest.approx((2e-5 / 5e-6) / numerics.STABILITY_INTERVAL["RK4"])
    assert n["attempts"][0]["status"] == "diverged"  # outside RK4's interval: the explicit step blows up
    assert res.status == "ok" and n["resolved"] and n["refinements"] == 2 and n["timestep_used"] == 5e-6
    assert not n["tripped"] and res.metrics["timestep"] == 5e-6 and res.exit_code == 0
    # the reported run is the finest, and it agrees with the closed form s(t) = s(0) exp(-t/ε): e is the
    # error of the surface's output filter only (docs/equations.md §4), the same at 1e-5 and 5e-6
    assert n["attempts"][1]["rms_error_ss"] == pytest.approx(n["attempts"][2]["rms_error_ss"], rel=1e-2)


def test_a_run_that_stays_unresolved_exits_3(tmp_path, capsys):
    out = tmp_path / "u"
    rc = cli.main(["simulate", "--engine", "mujoco", *[a for s in IDEAL for a in ("--set", s)],
                   "--set", "controller.eps=5e-6", "--set", "sim.max_refinements=1", "--out", str(out), "--no-plots"])
    text = capsys.readouterr().out
    assert rc == 3
    lines = [ln for ln in text.splitlines() if ln.startswith("UNRESOLVED")]
    assert len(lines) == 1 and "2e-05 s diverged" in lines[0]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert doc["status"] == "unresolved" and not doc["numerics"]["resolved"] and doc["numerics"]["refinements"] == 1


def test_refine_off_reports_a_tripped_sentinel_as_unresolved():
    res = pipeline.run(_mujoco(*IDEAL, "controller.eps=5e-6", "sim.refine=off"))
    assert res.status == "unresolved" and res.metrics["numerics"]["refinements"] == 0
    assert "sentinel tripped" in res.status_line and res.exit_code == 3


def test_out_of_reach_rule():
    """A sentinel is out of reach when, halved once per halving left, it is still OUT_OF_REACH trip levels."""
    edge = numerics.OUT_OF_REACH * numerics.TRIP
    for left in (0, 1, 3, 11):
        assert not numerics.out_of_reach(edge * 2 ** left, left)
        assert numerics.out_of_reach(edge * 2 ** left * (1 + 1e-12), left)
    assert numerics.out_of_reach(float("nan"), 3) and not numerics.out_of_reach(0.0, 0)


@pytest.mark.parametrize("h, runs", [(1e-3, 1), (2e-4, 3)])
def test_a_sentinel_out_of_reach_is_not_refined(h, runs):
    """The ideal law's loop gain is 1/ε (module docstring): with ε = 1e-6 s the sentinel is (h/ε)/2.785, 359 at
    h = 1e-3 s and 72 at 2e-4 s. With two halvings left the finest step would read a quarter of it: 90 is out of
    the ladder's reach (37 trip levels: unresolved at once), 18 is not, and the ladder is walked (and does not
    resolve: h/ε = 50 at its finest step)."""
    res = pipeline.run(_mujoco(*IDEAL, "controller.eps=1e-6", f"sim.timestep={h}", "sim.max_refinements=2"))
    n = res.metrics["numerics"]
    assert n["attempts"][0]["sentinel"] == pytest.approx(h / 1e-6 / numerics.STABILITY_INTERVAL["RK4"], rel=1e-9)
    assert res.status == "unresolved" and res.exit_code == 3 and len(n["attempts"]) == runs
    assert (f"finest step sim.max_refinements allows, {h / 4:g} s" in res.status_line) == (runs == 1)


def test_refinement_stops_at_the_step_limit():
    """At exactly LIMITS['mujoco_steps'] steps a run is valid, and the refinement's next halving is refused."""
    from spa_mj.scenario import LIMITS

    h = 1e-5
    t_final = LIMITS["mujoco_steps"] * h  # exactly at the limit: valid, but h/2 is not
    sc = _mujoco(*IDEAL, "controller.eps=5e-6", f"sim.timestep={h}", f"sim.t_final={t_final}", "sim.record_dt=1.0",
                 "sim.t_steady=1.0")
    a = pipeline.validate(sc)
    from spa_mj.engines.support import unsupported
    import dataclasses

    assert unsupported(a.plant, a.sim) is None
    assert "exceeds the limit" in unsupported(a.plant, dataclasses.replace(a.sim, timestep=h / 2))


# ------------------------------------------------------------ tracking loss


def test_literal_preset_drift_is_lost_track_by_default():
    """The literal preset never engages; by t = 5 s the load has drifted past |xd|max = 1 rad."""
    sc = load_scenario(ENGAGED.with_name("run1_literal.toml"), ["sim.t_final=6", "sim.t_steady=3"])
    res = pipeline.run(sc)
    assert res.status == "lost_track" and res.exit_code == 1
    assert res.status_line.startswith("LOST TRACK at t = ") and "sim.max_tracking_error = 1 rad" in res.status_line


@pytest.mark.slow
def test_sampled_at_1ms_is_lost_track_on_resolved_numerics():
    """f4 K T > 2: the sampled loop is lost; the refinement confirms it is the controller, not the step."""
    sc = load_scenario(ENGAGED,
                       ["sim.engine=mujoco", "sim.control_mode=sampled", "sim.control_period=1e-3",
                        "sim.t_final=4", "sim.t_steady=2"])
    res = pipeline.run(sc)
    n = res.metrics["numerics"]
    assert res.status == "lost_track" and n["resolved"] and n["refinements"] >= 1
    assert res.metrics["max_loop_gain"] * 1e-3 > 2  # the sampled-mode limit f4 K T < 2 is broken


# -------------------------------------------------------- the analytic bound


def test_a_stiff_plant_ends_unresolved_at_the_work_bound():
    from spa_mj.engines.analytic import work_bound

    sc = load_scenario(None, ["plant.k=1e9", "plant.Jd=1e-9", "sim.t_final=0.3", "sim.t_steady=0.1"])
    res = pipeline.run(sc)
    assert res.status == "unresolved" and "work bound" in res.status_line and res.exit_code == 3
    assert work_bound(sc.sim) < res.metrics["steps"] <= work_bound(sc.sim) + 100
    assert res.metrics["diverged"] is False and res.metrics["rms_error_ss"] is None


# ------------------------------------------------------------------ studies


def test_sweep_counts_unresolved_points_apart(tmp_path):
    from spa_mj.studies.sweep import run_sweep

    f = tmp_path / "s.toml"
    f.write_text('[set]\n"sim.engine" = "mujoco"\n"controller.kind" = "ideal"\n"sim.max_refinements" = 1\n'
                 '"sim.t_final" = 0.2\n"sim.t_steady" = 0.1\n"disturbance.kind" = "none"\n'
                 '[grid]\n"controller.eps" = [0.01, 5e-6]\n', encoding="utf-8")
    rows = run_sweep(f, tmp_path / "out", executor="serial", quiet=True)
    assert sorted(r["status"] for r in rows) == ["ok", "unresolved"]
    stats = json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8"))["stats"]
    assert stats["unresolved"] == 1 and stats["unresolved_rate"] == 0.5 and stats["ok_rate"] == 0.5
    assert stats["divergence_rate"] == 0 and stats["failure_rate"] == 0 and stats["rms_error_ss"]["n"] == 1
    assert sum(stats[f"{s}_rate"] for s in outputs.STATUSES) == 1
    csv_text = (tmp_path / "out" / "summary.csv").read_text(encoding="utf-8")
    assert csv_text.splitlines()[0].split(",").count("status") == 1 and "unresolved" in csv_text


def test_stats_rates_by_hand():
    rows = [{"status": s, "rms_error_ss": 0.1} for s in ("ok", "ok", "lost_track", "diverged", "unresolved")]
    st = study_stats(rows, ["rms_error_ss"])
    assert st["points"] == 5 and st["divergence_rate"] == 2 / 5 and st["unresolved_rate"] == 1 / 5
    assert st["rms_error_ss"]["n"] == 2


TUNE = """
seed = 1
objective = "rms_error_ss"
[set]
"sim.engine" = "mujoco"
"controller.kind" = "ideal"
"sim.t_final" = 0.2
"sim.t_steady" = 0.1
"disturbance.kind" = "none"
"sim.max_refinements" = {refinements}
[space]
"controller.eps" = {{low = 5e-6, high = 5.5e-6}}
"""


@pytest.mark.parametrize("refinements, state", [(3, "COMPLETE"), (1, "FAIL")])
def test_tune_trial_resolves_after_refinement_or_fails_unresolved(tmp_path, refinements, state):
    import csv

    f = tmp_path / "t.toml"
    f.write_text(TUNE.format(refinements=refinements), encoding="utf-8")
    rc = cli.main(["tune", str(f), "--trials", "1", "--out", str(tmp_path / "s")])
    assert rc == (0 if state == "COMPLETE" else 1)  # 1: no trial with a finite value, no best.toml
    with open(tmp_path / "s" / "trials.csv", encoding="utf-8", newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    assert row["state"] == state
    if state == "COMPLETE":  # refined to a finite objective, not +inf
        assert row["status"] == "ok" and math.isfinite(float(row["value"]))
    else:  # a failed trial in Optuna's sense, never scored +inf
        assert row["status"] == "unresolved" and row["value"] == ""


def test_margin_leaves_unresolved_values_out():
    from spa_mj.studies.margin import search

    def ev(v, stage="coarse"):
        if 0.55 < v < 0.75:
            return {"status": "unresolved", "metric": None}
        return {"status": "ok", "metric": v}

    res = search(ev, 0.0, 1.0, limit=0.8, tol=0.01, coarse=6)
    assert res["unresolved"] == [0.6] and all(e["pass"] is None for e in res["evaluations"] if e["value"] == 0.6)
    assert res["margin"] <= 0.8 < res["bracket"][1] and res["margin"] >= 0.8 - 0.01


#: Shipped scenarios on which the sentinel trips at the MuJoCo defaults, and why (measured).
TRIPS = {
    # the tuned SPA of the 10 N m round: a = 0.102 puts f4 K near 1e10 1/s, far outside RK4's interval at
    # any step the refinement may take (h <= 3e-10 s would be needed): the verdict must be unresolved
    "limit10/tuned/spa.toml": "unresolved",
    # the tuned SPA of round 1: grid sentinel 0.43 > 0.37 at 2e-5 s, a false alarm (its rms is 0.1 % from the
    # analytic engine's there); one refinement confirms it: ok
    "tune/tuned/spa.toml": "ok",
}


@pytest.mark.slow
def test_sentinel_quiet_on_the_shipped_scenarios():
    """Every shipped scenario file on MuJoCo at its defaults (first 1 s): the sentinel stays quiet, but on
    the two tuned SPA laws listed in TRIPS, whose verdict the refinement then earns."""
    root = pathlib.Path(__file__).resolve().parents[1] / "experiments"
    files = sorted(p for p in root.rglob("*.toml")
                   if not any(k in p.read_text(encoding="utf-8") for k in ("[grid]", "[random]", "[space]", "[[case]]")))
    assert len(files) >= 10
    seen = set()
    for p in files:
        sc = load_scenario(p, ["sim.engine=mujoco", "sim.t_final=1", "sim.t_steady=0.5"])
        doc = pipeline.run(sc).metrics
        first = doc["numerics"]["attempts"][0]
        known = next((v for k, v in TRIPS.items() if p.as_posix().endswith(k)), None)
        if known is None:
            assert first["sentinel"] <= numerics.TRIP, (p.name, doc["numerics"])
        else:
            seen.add(known)
            assert first["sentinel"] > numerics.TRIP and doc["status"] == known, (p.name, doc["numerics"])
    assert seen == set(TRIPS.values())


def test_the_default_ladder_reaches_the_a_gamma_studys_stiffest_loop():
    """docs/engines.md, "How deep the ladder goes": the default sim.max_refinements leaves one halving beyond
    the rung at which the stiffest loop of experiments/verdicts/spa_a_gamma.toml (its smallest a, largest γ) is
    quiet by its loop gain on the analytic engine (the implicit reference): f4 K h / 2.785 <= TRIP there."""
    from spa_mj.scenario import SimConfig
    from spa_mj.studies.sweep import load_sweep

    study = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "verdicts" / "spa_a_gamma.toml"
    points = load_sweep(study)
    stiff = max((p for p in points if p[0]["sim.engine"] == "analytic"),
                key=lambda p: (-p[0]["controller.a"], p[0]["controller.gamma"]))
    assert (stiff[0]["controller.a"], stiff[0]["controller.gamma"]) == (
        min(p[0]["controller.a"] for p in points), max(p[0]["controller.gamma"] for p in points))
    doc = pipeline.run(stiff[1]).metrics
    assert doc["status"] == "ok" and doc["max_loop_gain"] > 1e6
    default = SimConfig()
    r = numerics.STABILITY_INTERVAL[default.integrator]
    quiet_at = next(k for k in range(40) if default.timestep / 2 ** k * doc["max_loop_gain"] / r <= numerics.TRIP)
    assert default.max_refinements == quiet_at + 1, (quiet_at, doc["max_loop_gain"])
