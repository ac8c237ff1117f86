"""Scenario validation, ``spa-mj simulate`` and the results folder (docs/results.md)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from spa_mj import cli
from tests.conftest import untimed
from spa_mj.run import results
from spa_mj.scenario import load_scenario, to_toml

REPO = Path(__file__).resolve().parents[1]

BAD = [
    # (file body, key the message must name, a word it must contain)
    ("[plant]\nfoo = 1\n", "plant.foo", "unknown key"),
    ("[bogus]\nx = 1\n", "bogus", "unknown section"),
    ('[plant]\nJd = "heavy"\n', "plant.Jd", "number"),
    ("[plant]\nJd = 0.0\n", "plant.Jd", "> 0"),
    ("[plant]\nk = -8.45\n", "plant.k", "> 0"),
    ("[nominal]\nJl = 0\n", "nominal.Jl", "> 0"),
    ("[plant]\nbacklash = -0.1\n", "plant.backlash", ">= 0"),
    ("[controller]\neps = 0\n", "controller.eps", "> 0"),
    ("[controller]\ngamma = -1\n", "controller.gamma", "> 0"),
    ("[controller]\neta = 0\n", "controller.eta", "> 0"),
    ("[controller]\nc = [27, 1, 1]\n", "controller.c", "c3*c2 > c1"),
    ("[controller]\nc = [-27, 27, 9]\n", "controller.c", "c1 > 0"),
    ("[controller]\nc = [27, 27]\n", "controller.c", "3 entries"),
    ("[sim]\nx0 = [0.5, 0, 0]\n", "sim.x0", "4 entries"),
    ("[controller.rbf]\ninput_scale = [1, 1, 1]\n", "controller.rbf.input_scale", "7"),
    ('[controller]\nkind = "mpc"\n', "controller.kind", "one of"),
    ('[disturbance]\nkind = "gust"\n', "disturbance.kind", "one of"),
    ('[sim]\nengine = "bullet"\n', "sim.engine", "one of"),
    ("[sim]\nt_final = 5\nt_steady = 6\n", "sim.t_steady", "< sim.t_final"),
    ("[sim]\nrecord_dt = 0.0007\n", "sim.record_dt", "whole"),
    ('[sim]\ncontrol_mode = "sampled"\ncontrol_period = 1e-3\n', "sim.control_mode", "mujoco"),
    ("[controller]\nc = 27\n", "controller.c", "list"),
    ('[disturbance]\nkind = "noise"\nseed = 1.5\n', "disturbance.seed", "integer"),
    ('[disturbance]\nkind = "noise"\nseed = -1\n', "disturbance.seed", "0"),
    ('[controller]\nkind = "spa"\nkp = 1.0\n', "controller.kp", "unknown key"),
    ("[plant]\nk = 1" + "0" * 400 + "\n", "plant.k", "must be"),
    ("[plant\nJd = 1\n", "", "not valid TOML"),
]


@pytest.mark.parametrize("body,key,word", BAD)
def test_bad_input_exits_2_naming_the_key(tmp_path, capsys, body, key, word):
    f = tmp_path / "bad.toml"
    f.write_text(body, encoding="utf-8")
    out = tmp_path / "res"
    rc = cli.main(["simulate", str(f), "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(f) in lines[0] and key in lines[0] and word in lines[0], lines[0]
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [f]  # nothing half-written beside it either


@pytest.mark.parametrize("args,word", [
    (["--set", "sim.nope=1"], "sim.nope"),
    (["--set", "controller.c=[27,1,1]"], "c3*c2 > c1"),
    (["--set", "controller.gamma=0"], "controller.gamma"),
    (["--set", "novalue"], "KEY=VALUE"),
])
def test_bad_override_exits_2(tmp_path, capsys, args, word):
    out = tmp_path / "res"
    rc = cli.main(["simulate", *args, "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and word in err[0]
    assert not out.exists()


def test_missing_file_exits_2(tmp_path, capsys):
    rc = cli.main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "nope.toml" in err and "no such" in err


def test_subprocess_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[controller]\nc = [27, 1, 1]\n", encoding="utf-8")
    p = subprocess.run([sys.executable, "-m", "spa_mj.cli", "simulate", str(f), "--out", str(tmp_path / "r")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "controller.c" in p.stderr and str(f) in p.stderr
    assert not (tmp_path / "r").exists()


def test_override_sets_any_key_and_resolved_scenario_round_trips(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('[plant]\nk = 9.0\n[controller.rbf]\ninput_scale = "auto"\n', encoding="utf-8")
    sc = load_scenario(f, ["sim.t_final=2", "sim.t_steady=1", "controller.rbf.width=[5,5,5,5,5,5,5,5,4]",
                           "sim.engine=analytic", "disturbance.on=load"])
    assert sc.sim.t_final == 2.0 and sc.plant.k == 9.0 and sc.nominal.k == 9.0  # nominal defaults to plant
    assert sc.controller.rbf.width[-1] == 4.0 and sc.disturbance.on == "load"
    again = tmp_path / "again.toml"
    again.write_text(to_toml(sc), encoding="utf-8")
    sc2 = load_scenario(again)
    assert sc2.replace(source=sc.source) == sc


def test_nominal_is_separate_from_plant():
    sc = load_scenario(None, ["plant.Jl=0.5", "nominal.k=9"])
    assert sc.plant.Jl == 0.5 and sc.nominal.Jl == 0.5
    assert sc.nominal.k == 9 and sc.plant.k == 8.45


def test_simulate_writes_a_complete_results_folder(tmp_path, capsys):
    out = tmp_path / "run"
    rc = cli.main(["simulate", "--set", "controller.rbf.input_scale=auto", "--set", "sim.t_final=2",
                   "--set", "sim.t_steady=1", "--out", str(out)])
    assert rc == 0
    assert "rms e" in capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["adaptive.png", "control.png", "manifest.json", "metrics.json", "report.html", "scenario.toml",
                     "tracking.png", "trajectory.npz"]
    manifest = json.loads((out / "manifest.json").read_text(encoding="utf-8"))
    assert manifest["kind"] == "run" and manifest["files"] == [n for n in names if n != "manifest.json"]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    for key in ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy", "final_adaptive",
                "diverged", "diverged_at", "engine", "controller", "wall_time_s", "steps", "versions"):
        assert key in doc
    assert set(doc["versions"]) >= {"spa_mj", "python", "numpy", "scipy", "mujoco", "python-control"}
    tr = np.load(out / "trajectory.npz")
    n = tr["t"].size
    assert n == 2001 and tr["t"][0] == 0.0 and tr["t"][-1] == 2.0
    assert tr["x"].shape == (n, 4) and tr["xd"].shape == (n, 5) and tr["adaptive"].shape == (n, 1)
    for k in ("u", "s", "e", "hh"):
        assert tr[k].shape == (n,)
    np.testing.assert_allclose(tr["xd"][:, 0], np.sin(tr["t"]), atol=1e-15)
    np.testing.assert_array_equal(tr["e"], tr["x"][:, 0] - tr["xd"][:, 0])
    # the resolved scenario reproduces the run exactly
    out2 = tmp_path / "again"
    assert cli.main(["simulate", str(out / "scenario.toml"), "--out", str(out2), "--no-plots"]) == 0
    doc2 = json.loads((out2 / "metrics.json").read_text(encoding="utf-8"))
    for key in ("rms_error_ss", "iae", "max_abs_u", "control_energy", "final_adaptive"):
        assert doc2[key] == doc[key]
    assert tomllib.loads((out / "scenario.toml").read_text(encoding="utf-8"))["sim"]["t_final"] == 2.0


def test_results_without_network_have_nan_hh_and_no_adaptive(tmp_path):
    out = tmp_path / "lqr"
    assert cli.main(["simulate", "--set", "controller.kind=lqr", "--set", "sim.t_final=1", "--set",
                     "sim.t_steady=0.5", "--out", str(out), "--no-plots"]) == 0
    tr = np.load(out / "trajectory.npz")
    assert tr["adaptive"].shape == (tr["t"].size, 0) and np.all(np.isnan(tr["hh"]))
    assert json.loads((out / "metrics.json").read_text(encoding="utf-8"))["final_adaptive"] is None


def test_failed_write_leaves_nothing_and_keeps_old_folder(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    args = ["simulate", "--set", "sim.t_final=0.5", "--set", "sim.t_steady=0.2", "--out", str(out)]
    assert cli.main(args + ["--no-plots"]) == 0
    before = (out / "metrics.json").read_text(encoding="utf-8")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("spa_mj.run.plots.plot_run", boom)
    assert cli.main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["spa-mj: internal error: RuntimeError: disk full"]
    assert (out / "metrics.json").read_text(encoding="utf-8") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_diverged_simulate_exits_1_and_reports(tmp_path, capsys):
    out = tmp_path / "div"
    rc = cli.main(["simulate", "--set", "controller.kind=pid", "--set", "controller.kp=-50", "--set",
                   "sim.divergence_bound=100", "--set", "disturbance.kind=none", "--out", str(out), "--no-plots"])
    assert rc == 1
    assert "DIVERGED at t =" in capsys.readouterr().out
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert doc["diverged"] is True and doc["diverged_at"] > 0


def test_versions_are_the_installed_ones():
    import platform

    import control
    import mujoco
    import scipy

    import spa_mj

    v = results.versions()
    assert v == {"spa_mj": spa_mj.__version__, "python": platform.python_version(), "numpy": np.__version__,
                 "scipy": scipy.__version__, "mujoco": mujoco.__version__, "python-control": control.__version__}


@pytest.mark.parametrize("where", ["under_a_file", "proc", "file_itself"])
def test_unwritable_out_is_refused_before_the_run(tmp_path, capsys, monkeypatch, where):
    """An --out that cannot be written is one line and exit 2, found before anything runs."""
    blocker = tmp_path / "file"
    blocker.write_text("not a folder", encoding="utf-8")
    out = {"under_a_file": blocker / "sub" / "run", "proc": "/proc/spa-mj-test/run", "file_itself": blocker}[where]
    import spa_mj.engines as engines

    def never(*a, **k):
        raise AssertionError("the run started")

    monkeypatch.setattr(engines, "simulate", never)
    rc = cli.main(["simulate", "--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1",
                   "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert str(out) in err[0]
    assert blocker.read_text(encoding="utf-8") == "not a folder"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_out_never_replaces_a_foreign_folder(tmp_path, capsys):
    """--out on an existing folder that is not an earlier results folder is refused
    (exit 2, before running) and the folder is left as it was; an earlier results
    folder is replaced."""
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "chapter1.tex").write_text("precious", encoding="utf-8")
    args = ["--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1", "--no-plots"]
    assert cli.main(["simulate", *args, "--out", str(thesis)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "thesis" in err[0] and "manifest.json" in err[0]
    assert sorted(p.name for p in thesis.iterdir()) == ["chapter1.tex"]
    assert cli.main(["reproduce", "--quick", "--no-plots", "--out", str(thesis)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis"]
    run = tmp_path / "run"
    assert cli.main(["simulate", *args, "--out", str(run)]) == 0
    assert cli.main(["simulate", *args, "--set", "sim.t_final=0.3", "--out", str(run)]) == 0
    assert json.loads((run / "metrics.json").read_text(encoding="utf-8"))["t_final"] == 0.3
    # an output of another kind is not replaced either
    assert cli.main(["reproduce", "--quick", "--no-plots", "--out", str(run)]) == 2
    assert "'run' output, not a 'reproduce' one" in capsys.readouterr().err


def test_a_user_file_beside_results_is_never_replaced(tmp_path, capsys):
    """A folder holding metrics.json and a user's thesis.tex (an old-style results
    folder someone wrote into, or an earlier output with a file added) is refused
    with exit 2 and left exactly as it was."""
    args = ["--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1", "--no-plots"]
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    (legacy / "metrics.json").write_text("{}", encoding="utf-8")
    (legacy / "thesis.tex").write_text("precious", encoding="utf-8")
    assert cli.main(["simulate", *args, "--out", str(legacy)]) == 2
    assert sorted(p.name for p in legacy.iterdir()) == ["metrics.json", "thesis.tex"]
    run = tmp_path / "run"
    assert cli.main(["simulate", *args, "--out", str(run)]) == 0
    before = {p.name: p.read_bytes() for p in run.iterdir()}
    (run / "thesis.tex").write_text("precious", encoding="utf-8")
    capsys.readouterr()
    assert cli.main(["simulate", *args, "--out", str(run)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "thesis.tex" in err[0] and "did not write" in err[0]
    assert (run / "thesis.tex").read_text(encoding="utf-8") == "precious"
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.name != "thesis.tex"} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["legacy", "run"]


@pytest.mark.parametrize("argv,word", [
    (["sweep", "x.toml", "--workers", "0"], "--workers"),
    (["sweep", "x.toml", "--workers", "1" + "0" * 40], "--workers"),
    (["sweep", "x.toml", "--workers", "two"], "--workers"),
    (["sweep", "x.toml", "--workers", "9" * 5000], "--workers"),
    (["simulate", "--engine", "bullet"], "invalid choice"),
    (["simulate", "--frobnicate"], "unrecognized arguments"),
    (["launch"], "invalid choice"),
    ([], "required"),
])
def test_bad_command_line_is_one_line_exit_2(tmp_path, capsys, monkeypatch, argv, word):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and len(err[0]) < 300, err
    assert list(tmp_path.iterdir()) == []


def test_unexpected_exception_is_one_line_exit_1(tmp_path, capsys, monkeypatch):
    def broken(args):
        raise ZeroDivisionError("float division by zero\nsecond line")

    monkeypatch.setitem(cli.COMMANDS, "simulate", broken)
    assert cli.main(["simulate"]) == 1
    assert capsys.readouterr().err == "spa-mj: internal error: ZeroDivisionError: float division by zero\\nsecond line\n"

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setitem(cli.COMMANDS, "simulate", interrupted)
    assert cli.main(["simulate"]) == 130
    assert capsys.readouterr().err.strip() == "spa-mj: interrupted"


def test_reproduce_quiet_reaches_reproduce(tmp_path, monkeypatch, capsys):
    """--quiet is handed to spa_mj.paper.reproduce.reproduce (no progress), and left out without it."""
    import spa_mj.paper.reproduce as rep

    seen = []

    def fake(out, engine="analytic", quick=False, plots=True, progress=print, quiet=False):
        seen.append(quiet)
        return [{"name": "run1", "diverged": False, "status": "ok"}]

    monkeypatch.setattr(rep, "reproduce", fake)
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "r"), "--quiet"]) == 0
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "r")]) == 0
    assert seen == [True, False]


def test_blas_runs_on_one_thread_inside_a_command(monkeypatch):
    """Every command runs with BLAS on one thread (the same bits as every sweep executor)."""
    from threadpoolctl import threadpool_info

    seen = []
    monkeypatch.setitem(cli.COMMANDS, "simulate",
                        lambda args: seen.append([i["num_threads"] for i in threadpool_info()
                                                  if i["user_api"] == "blas"]) or 0)
    assert cli.main(["simulate"]) == 0
    assert seen and seen[0] and set(seen[0]) == {1}


def test_simulate_in_a_fresh_process_gives_the_sweeps_bits(tmp_path):
    """spa-mj simulate (a new process, BLAS not loaded before the command) and a sweep
    point of the same scenario: the same metrics and trajectory, bit for bit. (With
    OpenBLAS on two threads this scenario's rms error differs in its last digit.)"""
    from spa_mj.studies.sweep import run_sweep

    keys = {"sim.t_final": "0.3", "sim.t_steady": "0.1", "plant.k": "10.0"}
    env = {**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    sets = [a for k, v in keys.items() for a in ("--set", f"{k}={v}")]
    p = subprocess.run([sys.executable, "-m", "spa_mj.cli", "simulate", *sets, "--no-plots", "--out", "one"],
                       cwd=tmp_path, env=env, capture_output=True, timeout=120)
    assert p.returncode == 0, p.stderr.decode()
    f = tmp_path / "s.toml"
    f.write_text('[set]\n"sim.t_final" = 0.3\n"sim.t_steady" = 0.1\n[grid]\n"plant.k" = [10.0]\n', encoding="utf-8")
    row = run_sweep(f, tmp_path / "study", executor="serial", quiet=True)[0]
    one = json.loads((tmp_path / "one" / "metrics.json").read_text(encoding="utf-8"))
    pt = json.loads((tmp_path / "study" / row["folder"] / "metrics.json").read_text(encoding="utf-8"))
    assert untimed(one) == untimed(pt) and one["rms_error_ss"] is not None
    with np.load(tmp_path / "one" / "trajectory.npz") as a, np.load(tmp_path / "study" / row["folder"] /
                                                                     "trajectory.npz") as b:
        assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)
