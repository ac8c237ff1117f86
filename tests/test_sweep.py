"""``spa-mj sweep``: grid and random points, validation, work limits, failure isolation, resume."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spa_mj import cli
from spa_mj.results import study_folder
from spa_mj.scenario import ScenarioError
from spa_mj.sweep import MAX_POINTS, load_sweep, point_id, run_sweep

SHORT = '[set]\n"sim.t_final" = 0.5\n"sim.t_steady" = 0.25\n'
QUIET = {"quiet": True}


def _write(tmp_path, body, name="sw.toml"):
    f = tmp_path / name
    f.write_bytes(body.encode("utf-8") if isinstance(body, str) else body)
    return f


def _json(path):
    return json.loads(path.read_text(encoding="utf-8"))


def test_grid_is_full_factorial_and_random_is_seeded(tmp_path):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n"disturbance.kind" = ["none", "sine", "step"]\n')
    pts = load_sweep(f)
    assert len(pts) == 6
    assert [(p["plant.k"], p["disturbance.kind"]) for p, _ in pts] == [
        (k, d) for k in (8.0, 9.0) for d in ("none", "sine", "step")]
    assert all(sc.sim.t_final == 0.5 and sc.plant.k == p["plant.k"] and sc.disturbance.kind == p["disturbance.kind"]
               for p, sc in pts)
    assert len({point_id(sc) for _, sc in pts}) == 6
    g = _write(tmp_path, SHORT + '[random]\nn = 5\nseed = 7\n"plant.k" = [6.0, 11.0]\n', "r.toml")
    a, b = load_sweep(g), load_sweep(g)
    assert [p for p, _ in a] == [p for p, _ in b]
    assert all(6.0 <= p["plant.k"] <= 11.0 for p, _ in a)
    assert len({p["plant.k"] for p, _ in a}) == 5
    h = _write(tmp_path, SHORT + '[random]\nn = 5\nseed = 8\n"plant.k" = [6.0, 11.0]\n', "r8.toml")
    assert [p for p, _ in load_sweep(h)] != [p for p, _ in a]


DEEP = "[grid]\n\"plant.k\" = " + "[" * 200 + "]" * 200 + "\n"


@pytest.mark.parametrize("body,word", [
    (SHORT + '[grid]\n"plant.k" = [8.0, -1.0]\n', "point 1"),
    (SHORT + '[grid]\n"plant.nope" = [1]\n', "plant.nope"),
    ('[grid]\n"plant.k" = [1]\n[random]\nn = 2\n', "exactly one"),
    ('bogus = 1\n[grid]\n"plant.k" = [1]\n', "bogus"),
    ('[random]\nn = 0\n', "random.n"),
    ('[random]\nn = 1e12\n', "random.n"),
    ('[random]\nn = 1000000000000\n', "limit"),
    ('[random]\nn = 3\nseed = -1\n"plant.k" = [6, 7]\n', "random.seed"),
    ('[random]\nn = 3\n"plant.k" = [6, inf]\n', "random.plant.k"),
    ('[random]\nn = 3\n"plant.k" = [7, 6]\n', "random.plant.k"),
    ('[random]\nn = 3\n"plant.k" = [0, 1' + "0" * 400 + ']\n', "random.plant.k"),
    ('[random]\nn = 3\n"plant.k" = [0, 1' + "0" * 5000 + ']\n', "digits"),
    ('grid = [1, 2]\n', "grid must be a table"),
    ('random = 5\n', "random must be a table"),
    ('[grid.plant]\nk = [8.0, 9.0]\n', "quote dotted keys"),
    ('[grid]\n"plant.k" = []\n', "non-empty"),
    ('[grid]\n"plant.k" = 8.0\n', "non-empty list"),
    ("".join(f'[grid]\n"k{i}" = [' + ", ".join(["1"] * 100) + "]\n" if i == 0 else
             f'"k{i}" = [' + ", ".join(["1"] * 100) + "]\n" for i in range(5)), "limit"),
    (DEEP, "nested"),
    ('base = 7\n[grid]\n"plant.k" = [8.0]\n', "base"),
    ('base = "missing.toml"\n[grid]\n"plant.k" = [8.0]\n', "missing.toml"),
    ('[set]\n"sim.engine" = "analytic"\n"plant.drive_friction" = 0.1\n[grid]\n"plant.k" = [8.0]\n', "mujoco"),
    (b'[grid]\n"plant.k" = [8.0]\n# caf\xe9\n', "UTF-8"),
])
def test_bad_sweep_exits_2_before_running(tmp_path, capsys, body, word):
    f = _write(tmp_path, body)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and len(err[0]) < 400, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sw.toml"]
    with pytest.raises(ScenarioError):
        load_sweep(f)


def test_odd_sweep_paths_exit_2(tmp_path, capsys):
    for path in (tmp_path, tmp_path / "nope.toml", "/dev/zero"):
        assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and str(path) in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_grid_size_limit_is_checked_without_building_the_grid(tmp_path):
    """A grid of 100**10 = 1e20 points is refused at once (building it would never end)."""
    body = "[grid]\n" + "".join(f'"k{i}" = [' + ", ".join(map(str, range(100))) + "]\n" for i in range(10))
    f = _write(tmp_path, body)
    with pytest.raises(ScenarioError, match=f"100000000000000000000 points, more than the limit of {MAX_POINTS}"):
        load_sweep(f)


def test_a_bom_is_accepted(tmp_path):
    f = _write(tmp_path, b"\xef\xbb\xbf" + (SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n').encode("utf-8"))
    assert [p for p, _ in load_sweep(f)] == [{"plant.k": 8.0}, {"plant.k": 9.0}]


def test_failed_point_is_isolated_and_resume_skips_done_points(tmp_path, monkeypatch):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n')
    out = tmp_path / "out"
    import spa_mj.engines as engines

    real = engines.simulate

    def flaky(assembly):
        if assembly.scenario.plant.k == 8.0:
            raise RuntimeError("boom")
        return real(assembly)

    monkeypatch.setattr(engines, "simulate", flaky)
    rows = run_sweep(f, out, executor="serial", **QUIET)
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert "boom" in rows[1]["error"]
    ids = [point_id(sc) for _, sc in load_sweep(f)]
    assert [r["folder"] for r in rows] == [f"runs/{i}" for i in ids]
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted([ids[0], ids[2]])  # no temporaries either
    first = _json(out / rows[0]["folder"] / "metrics.json")

    monkeypatch.setattr(engines, "simulate", real)
    rows2 = run_sweep(f, out, executor="serial", **QUIET)
    assert [r["status"] for r in rows2] == ["ok", "ok", "ok"]
    assert [bool(r.get("resumed")) for r in rows2] == [True, False, True]
    assert _json(out / rows2[0]["folder"] / "metrics.json") == first
    assert (out / "summary.csv").read_text(encoding="utf-8").count("\n") == 4
    assert [r["index"] for r in _json(out / "summary.json")["points"]] == [0, 1, 2]


def test_resume_from_a_differently_spelled_path_and_an_extended_grid(tmp_path, monkeypatch):
    """Points are their resolved scenario's content: ./s.toml resumes what s.toml ran,
    and a grid with a value added runs only the new point."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    _write(tmp_path, SHORT + '[grid]\n"plant.k" = [7.0, 9.0]\n', "s.toml")
    rows = run_sweep("s.toml", "out", executor="serial", **QUIET)
    assert not any(r.get("resumed") for r in rows)
    import spa_mj.engines as engines

    def never(assembly):
        raise AssertionError("a done point was run again")

    monkeypatch.setattr(engines, "simulate", never)
    for spelling in ("./s.toml", "sub/../s.toml", str(tmp_path / "s.toml")):
        again = run_sweep(spelling, "./out", executor="serial", **QUIET)
        assert all(r["resumed"] for r in again) and [r["rms_error_ss"] for r in again] == [r["rms_error_ss"] for r in rows]
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    _write(tmp_path, SHORT + '[grid]\n"plant.k" = [9.0, 8.0, 7.0]\n', "s.toml")
    more = run_sweep("s.toml", "out", executor="serial", **QUIET)
    assert [bool(r.get("resumed")) for r in more] == [True, False, True]
    assert more[0]["rms_error_ss"] == rows[1]["rms_error_ss"] and more[2]["rms_error_ss"] == rows[0]["rms_error_ss"]


def test_equal_points_run_once(tmp_path, monkeypatch):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 8.0]\n"plant.Jl" = [0.3575]\n')
    import spa_mj.engines as engines

    calls = []
    real = engines.simulate
    monkeypatch.setattr(engines, "simulate", lambda a: calls.append(1) or real(a))
    rows = run_sweep(f, tmp_path / "out", executor="serial", **QUIET)
    assert len(calls) == 1 and len(rows) == 2
    assert rows[0]["folder"] == rows[1]["folder"] and rows[0]["iae"] == rows[1]["iae"]
    assert [r["index"] for r in rows] == [0, 1]


def test_process_executor_equals_serial(tmp_path):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    serial = run_sweep(f, tmp_path / "a", executor="serial", **QUIET)
    procs = run_sweep(f, tmp_path / "b", workers=2, executor="process", **QUIET)
    assert len(serial) == len(procs) == 2
    for r1, r2 in zip(serial, procs, strict=True):
        assert r1["folder"] == r2["folder"] and r1["status"] == r2["status"] == "ok"
        for k in ("rms_error_ss", "iae", "max_abs_u", "control_energy"):
            assert r1[k] == r2[k]
    assert serial[0]["iae"] != serial[1]["iae"]


def test_study_folder_is_protected_and_claimed(tmp_path, capsys):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0]\n')
    thesis = tmp_path / "thesis"
    thesis.mkdir()
    (thesis / "summary.csv").write_text("mine", encoding="utf-8")
    assert cli.main(["sweep", str(f), "--out", str(thesis)]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert [p.name for p in thesis.iterdir()] == ["summary.csv"]
    assert (thesis / "summary.csv").read_text(encoding="utf-8") == "mine"
    out = tmp_path / "out"
    with study_folder(out):
        assert cli.main(["sweep", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"spa-mj: error: {out} is being written by another spa-mj process"]
    assert cli.main(["sweep", str(f), "--out", str(out)]) == 0
    (out / "runs" / "notes.txt").write_text("mine", encoding="utf-8")
    capsys.readouterr()
    assert cli.main(["sweep", str(f), "--out", str(out)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert (out / "runs" / "notes.txt").read_text(encoding="utf-8") == "mine"


REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name,n", [("comparisons/controllers.toml", 10), ("robustness/mismatch.toml", 16),
                                    ("robustness/backlash_friction.toml", 9)])
def test_shipped_studies_load(name, n):
    """The studies in experiments/ resolve (from any working directory), every point valid."""
    pts = load_sweep(REPO / "experiments" / name)
    assert len(pts) == n and len({point_id(sc) for _, sc in pts}) == n


def test_whole_section_values_give_each_controller_its_own_keys(tmp_path):
    """A grid over whole [controller] tables: each point is exactly that table over the
    base, with the kind's defaults for the keys it leaves out."""
    pts = load_sweep(REPO / "experiments" / "comparisons" / "controllers.toml")
    kinds = [sc.controller.kind for _, sc in pts]
    assert kinds == [k for k in ("spa", "full_rbf", "ideal", "lqr", "pid") for _ in range(2)]
    spa, full = pts[0][1].controller, pts[2][1].controller
    for cfg in (spa, full):
        assert (cfg.eps, cfg.gamma, cfg.eta, cfg.rbf.input_scale) == (0.1, 10.0, 10.0, "auto")
    assert pts[4][1].controller.eps == 0.1 and not hasattr(pts[4][1].controller, "gamma")
    assert not hasattr(pts[6][1].controller, "eps")
    f = _write(tmp_path, SHORT + '[grid]\n"controller" = [{kind = "lqr", lqr_r = 2.0}, {kind = "pid", kp = 40.0}]\n')
    rows = run_sweep(f, tmp_path / "out", executor="serial", **QUIET)
    assert [r["status"] for r in rows] == ["ok", "ok"] and rows[0]["iae"] != rows[1]["iae"]
    assert rows[0]["controller"] == {"kind": "lqr", "lqr_r": 2.0}
    assert '"{""kind"": ""lqr"", ""lqr_r"": 2.0}"' in (tmp_path / "out" / "summary.csv").read_text(encoding="utf-8")
    bad = _write(tmp_path, SHORT + '[grid]\n"controller" = [{kind = "lqr", kp = 2.0}]\n', "bad.toml")
    with pytest.raises(ScenarioError, match="controller.kp"):
        load_sweep(bad)


def test_a_sweep_killed_mid_study_resumes_and_cleans_up(tmp_path):
    """kill -9 of a sweep after its first point: the completed point is kept and
    resumed, the dead point's temporary and the claims are cleaned by the next run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    f = _write(tmp_path, '[set]\n"sim.t_final" = 3.0\n"sim.t_steady" = 1.0\n[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n')
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    p = subprocess.Popen([sys.executable, "-m", "spa_mj.cli", "sweep", str(f), "--executor", "serial", "--out",
                          str(out)], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not (out / "runs").is_dir() or not any(not q.name.startswith(".") for q in (out / "runs").iterdir()):
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    done = [q.name for q in (out / "runs").iterdir() if not q.name.startswith(".")]
    assert len(done) >= 1
    rows = run_sweep(f, out, executor="serial", **QUIET)
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert sum(bool(r.get("resumed")) for r in rows) == len(done) < 3
    left = [q.name for d in (tmp_path, out, out / "runs") for q in d.iterdir() if q.name.startswith(".")]
    assert left == []
    assert sorted(q.name for q in (out / "runs").iterdir()) == sorted(r["folder"][5:] for r in rows)
