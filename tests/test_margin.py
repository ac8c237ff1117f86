"""spa-mj margin: a closed-form threshold, the search logic, bad input, the output folder."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from spa_mj.studies import margin
from spa_mj.cli import main


def _lqr_disturbance_case():
    """LQR on the exact linear plant with d = A sin t on the drive, started on its reference.

    The error obeys (x - x_ref)' = (A - B K)(x - x_ref) + B d, so once the
    transient has decayed (slowest pole -15.1 1/s: e^-15 after 1 s) it is
    e(t) = A Im(G(j) e^{jt}) with G(s) = C (sI - A + B K)^-1 B; its rms over
    the record grid on [t_steady, t_final] is A r, with r computed here from
    the frequency response alone.
    """
    from spa_mj.model import plant as P
    from spa_mj.run.assemble import assemble
    from spa_mj.scenario import load_scenario

    sets = ['controller={kind = "lqr"}', "sim.t_final=3", "sim.t_steady=1"]
    sc = load_scenario(None, sets)
    x_ref, _ = P.flat_reference(sc.nominal, sc.reference.signal().derivatives(0.0))
    sets.append("sim.x0=[" + ", ".join(repr(float(v)) for v in x_ref) + "]")
    a = assemble(load_scenario(None, sets))
    A, B, C, _ = P.state_matrices(sc.nominal)
    Acl = A - B @ a.controller.K[None, :]
    assert np.max(np.linalg.eigvals(Acl).real) < -10.0  # the transient is gone by t_steady = 1 s
    w = sc.disturbance.frequency
    G = (C @ np.linalg.solve(1j * w * np.eye(4) - Acl, B))[0, 0]
    t = np.arange(0, round(sc.sim.t_final / sc.sim.record_dt) + 1) * sc.sim.record_dt
    t = t[t >= sc.sim.t_steady - 1e-12]
    r = float(np.sqrt(np.mean(np.imag(G * np.exp(1j * w * t)) ** 2)))
    return sets, r


def _sets(sets):
    return [a for s in sets for a in ("--set", s)]


def test_disturbance_amplitude_margin_matches_the_frequency_response(capsys):
    sets, r = _lqr_disturbance_case()
    threshold = 1.3  # N m: the amplitude at which the steady rms error reaches the limit
    limit = threshold * r
    tol = 0.01
    code = main(["margin", "--key", "disturbance.amplitude", "--metric", "rms_error_ss", "--limit", repr(limit),
                 "--range", "0.2,2.0", "--tol", str(tol), "--coarse", "5", "--json", "--quiet", *_sets(sets)])
    out = capsys.readouterr()
    assert code == 0, out.err
    doc = json.loads(out.out)
    assert doc["monotone"] is True and doc["metric_monotone"] is True and doc["all_pass"] is False
    a, b = doc["bracket"]
    assert doc["margin"] == a and a <= threshold < b and b - a <= tol
    assert doc["tolerance"] == tol and doc["limit"] == limit and doc["key"] == "disturbance.amplitude"
    assert doc["unit"] == "N m" and doc["metric_unit"] == "rad"
    evals = doc["evaluations"]
    assert [e["value"] for e in evals[:5]] == pytest.approx([0.2, 0.65, 1.1, 1.55, 2.0])
    assert len(evals) == 5 + margin.bisection_steps(0.2, 2.0, tol, 5)
    for e in evals:  # every run is on the frequency-response line, and passes exactly below the threshold
        assert e["status"] == "ok"
        assert e["metric"] == pytest.approx(e["value"] * r, rel=1e-6)
        assert e["pass"] is (e["metric"] <= limit)


def test_default_tolerance_is_one_percent_of_the_range(capsys, monkeypatch):
    rows = _fake_execute(monkeypatch, lambda v: v)
    code = main(["margin", "--key", "plant.backlash", "--limit", "0.0123", "--range", "0,0.02", "--json", "--quiet"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    assert doc["tolerance"] == pytest.approx(0.01 * 0.02)
    a, b = doc["bracket"]
    assert a <= 0.0123 < b and b - a <= doc["tolerance"]
    assert rows and all(set(r) == {"plant.backlash"} for r in rows)


def _fake_execute(monkeypatch, metric_of, status_of=lambda v: "ok"):
    """Replace the runs by ``metric_of(value)``; returns the points asked for."""
    import spa_mj.studies.sweep

    asked = []

    def fake(jobs, workers=1, executor="process", scheduler=None):
        for index, point, _sc, folder, _plots in jobs:
            asked.append(point)
            (v,) = point.values()
            st = status_of(v)
            yield {"index": index, **point, "folder": f"runs/{folder.name}", "status": st,
                   "rms_error_ss": metric_of(v) if st == "ok" else None, "diverged_at": 1.0 if st != "ok" else None,
                   "wall_time_s": 0.0, **({"error": "boom"} if st == "failed" else {})}

    monkeypatch.setattr(spa_mj.studies.sweep, "execute", fake)
    return asked


# ------------------------------------------------------------ the search logic


def _fake(pattern_of):
    calls = []

    def evaluate(v, stage):
        calls.append((v, stage))
        st, m = pattern_of(v)
        return {"status": st, "metric": m}

    return evaluate, calls


def test_bisection_converges_on_a_step_with_the_predicted_count():
    ev, calls = _fake(lambda v: ("ok", 0.0 if v <= 0.37 else 1.0))
    res = margin.search(ev, 0.0, 1.0, limit=0.5, tol=1e-3, coarse=7)
    a, b = res["bracket"]
    assert a <= 0.37 < b and b - a <= 1e-3 and res["margin"] == a
    assert res["monotone"] and not res["all_pass"]
    assert len(calls) == 7 + margin.bisection_steps(0.0, 1.0, 1e-3, 7)
    assert res["first_failure"] == pytest.approx(3 / 6)


def test_non_monotone_coarse_pattern_is_reported_and_the_last_passing_point_bisected():
    # coarse 0, .2, .4, .6, .8, 1: pass pass FAIL pass fail fail
    def pat(v):
        if 0.3 < v < 0.5:
            return "ok", 2.0
        return "ok", (0.0 if v <= 0.7 else 2.0)

    ev, calls = _fake(pat)
    res = margin.search(ev, 0.0, 1.0, limit=1.0, tol=0.01, coarse=6)
    assert res["monotone"] is False
    assert res["first_failure"] == pytest.approx(0.4)
    a, b = res["bracket"]
    assert 0.6 <= a <= 0.7 < b <= 0.8 and b - a <= 0.01
    assert all(0.6 < v < 0.8 for v, stage in calls if stage == "bisect")


def test_a_diverged_or_failed_run_does_not_pass_even_below_the_limit():
    ev, _ = _fake(lambda v: ("diverged", None) if v > 0.5 else ("ok", 0.0))
    res = margin.search(ev, 0.0, 1.0, limit=1.0, tol=0.01, coarse=5)
    assert 0.5 - 0.01 <= res["margin"] <= 0.5 and res["monotone"]
    ev, _ = _fake(lambda v: ("failed", None) if v > 0.25 else ("ok", 0.0))
    assert margin.search(ev, 0.0, 1.0, 1.0, 0.01, 5)["margin"] <= 0.25
    assert margin.passes({"status": "ok", "metric": float("nan")}, 1.0) is False
    assert margin.passes({"status": "ok", "metric": 1.0}, 1.0) is True


def test_lo_failing_gives_null_and_all_passing_gives_hi():
    ev, calls = _fake(lambda v: ("ok", 5.0))
    res = margin.search(ev, 1.0, 2.0, limit=1.0, tol=0.01, coarse=5)
    assert res["margin"] is None and res["bracket"] is None and len(calls) == 5
    ev, calls = _fake(lambda v: ("ok", 0.0))
    res = margin.search(ev, 1.0, 2.0, limit=1.0, tol=0.01, coarse=5)
    assert res["margin"] == 2.0 and res["all_pass"] and len(calls) == 5


def test_a_decreasing_metric_is_flagged_but_the_pass_pattern_decides():
    ev, _ = _fake(lambda v: ("ok", 1.0 - v))  # every value passes at limit 1, metric falling
    res = margin.search(ev, 0.0, 1.0, limit=1.0, tol=0.01, coarse=5)
    assert res["monotone"] is True and res["metric_monotone"] is False and res["margin"] == 1.0


def test_snapped_values_are_multiples_of_the_step():
    q = 2e-5
    ev, calls = _fake(lambda v: ("ok", 0.0 if v <= 1.234e-3 else 1.0))
    res = margin.search(ev, 1e-4, 4e-3, limit=0.5, tol=q, coarse=5, snap=q)
    for v, _stage in calls:
        n = round(v / q)
        assert abs(n * q - v) <= 1e-12
    a, b = res["bracket"]
    assert a <= 1.234e-3 < b and round((b - a) / q) == 1


def test_control_period_on_mujoco_is_snapped_to_the_timestep_by_default(capsys, monkeypatch):
    asked = _fake_execute(monkeypatch, lambda v: 0.0 if v <= 3.3e-3 else 1.0)
    code = main(["margin", "--key", "sim.control_period", "--limit", "0.5", "--range", "1e-4,1e-2", "--json",
                 "--quiet", "--engine", "mujoco", "--set", "sim.control_mode=sampled"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["snap"] == 2e-5 and doc["tolerance"] == pytest.approx(0.01 * (1e-2 - 1e-4))
    for p in asked:
        v = p["sim.control_period"]
        assert abs(round(v / 2e-5) * 2e-5 - v) <= 1e-12
    a, b = doc["bracket"]
    assert a <= 3.3e-3 < b


def test_relative_limit_uses_the_reference_run(capsys, monkeypatch):
    _fake_execute(monkeypatch, lambda v: 0.01 + v)  # backlash 0 (as given) -> 0.01
    code = main(["margin", "--key", "plant.backlash", "--limit", "3x", "--range", "0,0.05", "--json", "--quiet"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0
    assert doc["reference"]["value"] == 0.0 and doc["reference"]["metric"] == pytest.approx(0.01)
    assert doc["limit"] == pytest.approx(0.03)
    a, b = doc["bracket"]
    assert a <= 0.02 < b


def test_a_failed_evaluation_exits_1_and_is_listed(capsys, monkeypatch):
    _fake_execute(monkeypatch, lambda v: 0.0, status_of=lambda v: "failed" if v > 0.01 else "ok")
    code = main(["margin", "--key", "plant.backlash", "--limit", "1", "--range", "0,0.02", "--json", "--quiet"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 1
    assert any(e["status"] == "failed" and e["error"] == "boom" for e in doc["evaluations"])
    assert doc["margin"] <= 0.01


def test_text_report_says_when_not_monotone(capsys, monkeypatch):
    _fake_execute(monkeypatch, lambda v: 2.0 if 0.004 < v < 0.008 else (0.0 if v < 0.015 else 2.0))
    code = main(["margin", "--key", "plant.backlash", "--limit", "1", "--range", "0,0.02", "--quiet"])
    out = capsys.readouterr().out
    assert code == 0 and "NOT MONOTONE" in out and "margin" in out


# ------------------------------------------------------------ bad input


@pytest.mark.parametrize("argv, words", [
    (["--key", "plant.nope", "--limit", "1", "--range", "0,1"], "unknown key"),
    (["--key", "controller.c", "--limit", "1", "--range", "0,1"], "not a real-valued key"),
    (["--key", "sim.engine", "--limit", "1", "--range", "0,1"], "not a real-valued key"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "1,1"], "LO < HI"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0.2,0.1"], "LO < HI"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,nan"], "finite"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,inf"], "finite"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0"], "LO,HI"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,x"], "number"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--metric", "speed"], "unknown metric"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--tol", "0"], "--tol must be > 0"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--tol", "-1"], "--tol must be > 0"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--tol", "2"], "smaller than HI - LO"),
    (["--key", "plant.backlash", "--limit", "-1", "--range", "0,1"], "--limit must be >= 0"),
    (["--key", "plant.backlash", "--limit", "0x", "--range", "0,1"], "factor must be > 0"),
    (["--key", "plant.backlash", "--limit", "inf", "--range", "0,1"], "finite"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--coarse", "2"], "--coarse"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--workers", "0"], "--workers"),
    (["--key", "plant.backlash", "--limit", "1", "--range=-0.1,1"], "plant.backlash must be >= 0"),
    (["--key", "sim.t_steady", "--limit", "1", "--range", "1,30"], "sim.t_steady"),
    (["--key", "plant.drive_friction", "--limit", "1", "--range", "0,0.1", "--set", "sim.control_mode=sampled"],
     "mujoco"),
    (["--key", "sim.control_period", "--limit", "1", "--range", "1e-4,1e-2", "--engine", "mujoco",
      "--set", "sim.control_mode=sampled", "--snap", "3e-5"], "whole number of sim.timestep"),
    (["--key", "sim.control_period", "--limit", "1", "--range", "1e-4,1e-2", "--engine", "mujoco",
      "--tol", "1e-6"], "finer than the snap step"),
    (["--key", "plant.backlash", "--limit", "1", "--range", "0,1", "--set", "sim.nope=1"], "sim.nope"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_runs(argv, words, capsys, monkeypatch, tmp_path):
    import spa_mj.studies.sweep

    def no_run(*a, **k):
        raise AssertionError("a run started")

    monkeypatch.setattr(spa_mj.studies.sweep, "execute", no_run)
    out = tmp_path / "m"
    code = main(["margin", *argv, "--out", str(out)])
    cap = capsys.readouterr()
    assert code == 2
    assert cap.out == ""
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spa-mj: error: ") and words in lines[0], cap.err
    assert not out.exists()


def test_missing_required_option_is_one_line(capsys):
    assert main(["margin", "--limit", "1", "--range", "0,1"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


# ------------------------------------------------------------ the output folder


@pytest.mark.slow
def test_out_folder_holds_margin_json_and_complete_runs(tmp_path, capsys):
    sets, r = _lqr_disturbance_case()
    out = tmp_path / "m"
    code = main(["margin", "--key", "disturbance.amplitude", "--limit", repr(0.5 * r), "--range", "0.1,1",
                 "--tol", "0.1", "--coarse", "3", "--json", "--quiet", "--out", str(out), *_sets(sets)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    assert json.loads((out / "margin.json").read_text(encoding="utf-8")) == doc
    assert 0.5 - 0.1 <= doc["margin"] <= 0.5
    for e in doc["evaluations"]:
        folder = out / e["folder"]
        metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        assert metrics["rms_error_ss"] == e["metric"]
        assert (folder / "manifest.json").is_file() and (folder / "scenario.toml").is_file()
    man = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert man["kind"] == "margin" and "margin.json" in man["files"]
    assert not [p for p in out.rglob("*") if ".spa-mj-tmp-" in p.name]
    # a second search into the same folder replaces margin.json (the folder is ours)
    code = main(["margin", "--key", "disturbance.amplitude", "--limit", repr(0.5 * r), "--range", "0.1,1",
                 "--tol", "0.1", "--coarse", "3", "--json", "--quiet", "--out", str(out), *_sets(sets)])
    assert code == 0 and json.loads(capsys.readouterr().out)["margin"] == doc["margin"]


def test_a_foreign_out_folder_is_refused_before_running(tmp_path, capsys, monkeypatch):
    import spa_mj.studies.sweep

    monkeypatch.setattr(spa_mj.studies.sweep, "execute", lambda *a, **k: (_ for _ in ()).throw(AssertionError("ran")))
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("keep", encoding="utf-8")
    code = main(["margin", "--key", "plant.backlash", "--limit", "1", "--range", "0,0.01", "--out", str(out)])
    assert code == 2 and "refusing" in capsys.readouterr().err
    assert (out / "notes.txt").read_text(encoding="utf-8") == "keep"


def test_without_out_nothing_is_left_behind(tmp_path, capsys, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    _fake_execute(monkeypatch, lambda v: v)
    assert main(["margin", "--key", "plant.backlash", "--limit", "0.005", "--range", "0,0.01", "--quiet"]) == 0
    assert list(tmp_path.iterdir()) == []
    assert math.isfinite(0.0)


def test_direction_down_finds_the_smallest_passing_value():
    ev, calls = _fake(lambda v: ("ok", 0.0 if v >= 0.37 else 1.0))
    res = margin.search(ev, 0.0, 1.0, limit=0.5, tol=1e-3, coarse=5, direction="down")
    a, b = res["bracket"]
    assert b < 0.37 <= a and a - b <= 1e-3 and res["margin"] == a and res["monotone"]
    assert res["coarse"] == pytest.approx([1.0, 0.75, 0.5, 0.25, 0.0])
    assert [e["value"] for e in res["evaluations"]] == [v for v, _ in calls]
    assert res["first_failure"] == pytest.approx(0.25)
    ev, _ = _fake(lambda v: ("ok", 0.0))
    assert margin.search(ev, 2.0, 3.0, 1.0, 0.01, 5, direction="down")["margin"] == 2.0


def test_direction_down_on_the_command_line(capsys, monkeypatch):
    _fake_execute(monkeypatch, lambda v: abs(v - 8.45) / 8.45)  # relative stiffness error as the metric
    code = main(["margin", "--key", "plant.k", "--limit", "0.2", "--range", "1,8.45", "--direction", "down",
                 "--set", "nominal.k=8.45", "--json", "--quiet"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["direction"] == "down"
    a, b = doc["bracket"]
    assert b < 0.8 * 8.45 <= a and a - b <= doc["tolerance"]
