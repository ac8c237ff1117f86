"""``spa-mj reproduce --quick``: the study folder and its report."""

from __future__ import annotations

import json

import pytest

from spa_mj import cli
from spa_mj.paper.reproduce import RUNS


@pytest.mark.slow
def test_reproduce_quick_writes_report(tmp_path, capsys):
    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--no-plots", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    rows = summary["runs"]
    assert [r["name"] for r in rows] == [r.name for r in RUNS]
    by = {r["name"]: r for r in rows}
    # the paper's literal settings never engage the network (docs/equations.md §5)
    assert by["run1_literal"]["max_hh"] < 1e-20 and by["run2_literal"]["max_hh"] < 1e-20
    assert by["run1_engaged"]["max_hh"] > 1e-3
    for r in rows:
        assert (out / r["name"] / "metrics.json").exists()
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "run1_engaged" in report and "Claims" in report
    # every claim names its preset and the command that produced it
    assert summary["claims"] and all(c["preset"] and c["command"].startswith("spa-mj ") for c in summary["claims"])
    assert all(c["command"] == "spa-mj reproduce --engine analytic --quick"
               for c in summary["claims"] if c["runs"])
    _check_fixed_scale(out, summary, by)


def _check_fixed_scale(out, summary, by):
    """The fixed scale is run 1's auto scale written out: σ5 = |s(0)|/b, σ6 = |s(0)|/(ε b)
    = 10 σ5 at ε = 0.1, σ1..4 = 1 (|x(0)| <= b); every fixed run's scenario.toml holds
    that list; with it run 1 is run1_engaged again, while ε, which the auto preset
    cancels, now changes the result."""
    from spa_mj.run.assemble import assemble
    from spa_mj.scenario import load_scenario

    sigma = summary["fixed_input_scale"]
    auto = assemble(load_scenario(out / "run1_engaged" / "scenario.toml")).controller.layer.input_scale
    assert sigma == [float(v) for v in auto]
    assert sigma[:4] == [1.0, 1.0, 1.0, 1.0] and sigma[5] == pytest.approx(10 * sigma[4], rel=1e-12)
    for name, r in by.items():
        if r["preset"] == "fixed":
            sc = load_scenario(out / name / "scenario.toml")
            assert list(sc.controller.rbf.input_scale) == sigma
            assert list(assemble(sc).controller.layer.input_scale) == sigma
    assert by["fixed_run1"]["rms_error_ss"] == by["run1_engaged"]["rms_error_ss"]
    # auto: ε cancels (to rounding); fixed: it does not
    a, b = by["eps_only"]["rms_error_ss"], by["run1_engaged"]["rms_error_ss"]
    assert abs(a - b) <= 1e-9 * b
    f, g = by["fixed_eps_only"]["rms_error_ss"], by["fixed_run1"]["rms_error_ss"]
    assert abs(f - g) > 1e-3 * g
    # small enough an ε pushes s/(ε σ6) hundreds of widths out: no hᵀh in steady state, no torque
    off = by["fixed_eps_0.001"]
    assert not off["engaged_ss"] and off["max_hh_ss"] < 1e-12
    assert off["rms_error_ss"] > 100 * g
    assert by["fixed_run1"]["engaged_ss"]
    eps_claim = [c for c in summary["claims"] if c["preset"] == "fixed" and c["claim"].startswith("smaller")]
    assert len(eps_claim) == 1 and "disengages" in eps_claim[0]["measured"] and "ε = 0.001" in eps_claim[0]["measured"]


@pytest.mark.slow
def test_reproduce_survives_a_diverged_run(tmp_path, monkeypatch, capsys):
    """A run that diverges (here at t = 0: x0 = 0.5 rad beyond a 0.1 bound) is a result:
    the folder is complete, the report marks it and says which claims it leaves
    unmeasured, summary.json holds nulls (never NaN), and the exit status is 1."""
    from spa_mj.paper import reproduce as rp

    runs = (rp.RUNS[2], rp.Run("blowup", "forced to diverge", 0.1, 10.0, 10.0, "auto",
                               extra=("sim.divergence_bound=0.1",)))
    monkeypatch.setattr(rp, "RUNS", runs)
    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--out", str(out)]) == 1
    assert "DIVERGED   blowup" in capsys.readouterr().out
    def no_nan(name):
        raise AssertionError(f"{name} in summary.json")

    rows = json.loads((out / "summary.json").read_text(encoding="utf-8"), parse_constant=no_nan)["runs"]
    by = {r["name"]: r for r in rows}
    assert by["blowup"]["diverged"] is True and by["blowup"]["rms_error_ss"] is None
    assert by["run1_engaged"]["diverged"] is False and by["run1_engaged"]["rms_error_ss"] > 0
    report = (out / "report.md").read_text(encoding="utf-8")
    assert "| blowup |" in report and "diverged (t = " in report and "Diverged: blowup at t = " in report
    assert "not measured (run2_engaged not run)" in report
    assert "not measured (run1_literal, run2_literal not run)" in report
    assert (out / "paper_figs_3_to_6.png").stat().st_size > 0 and (out / "blowup" / "metrics.json").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_reproduce_quiet_prints_nothing(tmp_path, monkeypatch, capsys):
    """``quiet=True``: neither the per-run lines nor a progress counter."""
    from spa_mj.paper import reproduce as rp

    monkeypatch.setattr(rp, "RUNS", (rp.RUNS[2],))  # run1_engaged
    lines = []
    rows = rp.reproduce(tmp_path / "rep", quick=True, plots=False, progress=lines.append, quiet=True)
    assert [r["name"] for r in rows] == ["run1_engaged"] and lines == []
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    rp.reproduce(tmp_path / "rep2", quick=True, plots=False, progress=lines.append)
    assert len(lines) == 1 and lines[0].startswith("run1_engaged")
