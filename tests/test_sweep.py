"""``spa-mj sweep``: grid and random points, validation, work limits, failure isolation, resume."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.run.results import study_folder
from spa_mj.scenario import ScenarioError
from spa_mj.studies.sweep import MAX_POINTS, load_sweep, point_id, run_sweep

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
    ('[set]\n"sim.engine" = "analytic"\n"sim.control_mode" = "sampled"\n[grid]\n"plant.k" = [8.0]\n', "mujoco"),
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


@pytest.mark.slow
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
    f = _write(tmp_path, SHORT.replace("[set]\n", '[set]\n"sim.max_tracking_error" = 0\n')
               + '[grid]\n"controller" = [{kind = "lqr", lqr_r = 2.0}, {kind = "pid", kp = 40.0}]\n')
    rows = run_sweep(f, tmp_path / "out", executor="serial", **QUIET)
    assert [r["status"] for r in rows] == ["ok", "ok"] and rows[0]["iae"] != rows[1]["iae"]
    assert rows[0]["controller"] == {"kind": "lqr", "lqr_r": 2.0}
    assert '"{""kind"": ""lqr"", ""lqr_r"": 2.0}"' in (tmp_path / "out" / "summary.csv").read_text(encoding="utf-8")
    bad = _write(tmp_path, SHORT + '[grid]\n"controller" = [{kind = "lqr", kp = 2.0}]\n', "bad.toml")
    with pytest.raises(ScenarioError, match="controller.kp"):
        load_sweep(bad)


@pytest.mark.slow
def test_a_sweep_killed_mid_study_resumes_and_cleans_up(tmp_path):
    """kill -9 of a sweep after its first point: the completed point is kept and
    resumed, the dead point's temporary and the claims are cleaned by the next run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    f = _write(tmp_path, '[set]\n"sim.max_tracking_error" = 0\n"sim.t_final" = 3.0\n"sim.t_steady" = 1.0\n'
                         '[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n')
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


# ------------------------------------------------------------ distributions

TINY = '[set]\n"sim.t_final" = 0.2\n"sim.t_steady" = 0.1\n'


def test_random_distributions_are_seeded_and_drawn_key_after_key(tmp_path):
    """uniform [lo, hi], normal {mean, std}, loguniform {low, high}: n values per key from
    numpy.random.default_rng(seed), in the order the keys are written."""
    body = TINY + ('[random]\nn = 4\nseed = 11\n"plant.k" = [7.0, 10.0]\n"plant.Jl" = {mean = 0.3575, std = 0.01}\n'
                    '"plant.backlash" = {low = 1e-4, high = 1e-2}\n')
    f = _write(tmp_path, body)
    pts = load_sweep(f)
    rng = np.random.default_rng(11)
    k, jl = rng.uniform(7.0, 10.0, 4), rng.normal(0.3575, 0.01, 4)
    b = np.exp(rng.uniform(np.log(1e-4), np.log(1e-2), 4))
    assert [p for p, _ in pts] == [{"plant.k": k[i], "plant.Jl": jl[i], "plant.backlash": pytest.approx(b[i], rel=1e-15)}
                                   for i in range(4)]
    assert all(sc.plant.Jl == p["plant.Jl"] and sc.plant.backlash == p["plant.backlash"] for p, sc in pts)
    assert [p for p, _ in load_sweep(f)] == [p for p, _ in pts]


def test_distribution_samples_have_their_moments():
    """4000 draws: the normal's mean and std, the loguniform's log-uniform spread, inside bounds."""
    from spa_mj.studies.design import random_points

    n = 4000
    pts, design = random_points(Path("x.toml"), {"n": n, "seed": 5, "a": {"mean": 2.0, "std": 0.5},
                                                 "b": {"low": 1e-3, "high": 1e1}, "c": [1.0, 3.0]})
    a = np.array([p["a"] for p in pts])
    lb = np.log10([p["b"] for p in pts])
    c = np.array([p["c"] for p in pts])
    se = 0.5 / np.sqrt(n)
    assert abs(a.mean() - 2.0) < 5 * se and abs(a.std() - 0.5) < 0.05
    assert lb.min() >= -3.0 and lb.max() <= 1.0 and abs(lb.mean() - (-1.0)) < 5 * 4 / np.sqrt(12 * n)
    assert np.histogram(lb, bins=4, range=(-3, 1))[0].min() > 0.2 * n  # each decade pair about a quarter
    assert c.min() >= 1.0 and c.max() <= 3.0 and abs(c.mean() - 2.0) < 5 * (2 / np.sqrt(12 * n))
    assert design["distributions"]["b"] == {"dist": "loguniform", "low": 1e-3, "high": 10.0}


@pytest.mark.parametrize("spec,word", [
    ("{mean = 1.0}", "(normal) or {low = .., high = ..} (loguniform), got a table with mean"),
    ("{mean = 8.0, std = -1.0}", "std >= 0"),
    ("{mean = 8.0, std = inf}", "std >= 0"),
    ("{mean = 8.0, std = true}", "std >= 0"),
    ("{low = 0.0, high = 1.0}", "0 < low <= high"),
    ("{low = 2.0, high = 1.0}", "0 < low <= high"),
    ("{low = 1.0, high = nan}", "0 < low <= high"),
    ("{lo = 1.0, hi = 2.0}", "got a table with hi, lo"),
    ("{}", "no keys"),
    ('"8.0"', "[lo, hi] (uniform)"),
    ("[1.0, 2.0, 3.0]", "[lo, hi], finite"),
    ("{mean = -5.0, std = 0.1}", "point 0"),  # drawn values the key refuses
])
def test_bad_distribution_exits_2(tmp_path, capsys, spec, word):
    f = _write(tmp_path, TINY + f'[random]\nn = 3\n"plant.k" = {spec}\n')
    out = tmp_path / "out"
    assert cli.main(["sweep", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and "plant.k" in err[0] and len(err[0]) < 400, err
    assert not out.exists()


# ------------------------------------------------------------ summary.json


def test_summary_holds_points_and_their_statistics(tmp_path):
    f = _write(tmp_path, TINY + '[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n"disturbance.kind" = ["none", "sine"]\n')
    rows = run_sweep(f, tmp_path / "out", executor="serial", **QUIET)
    doc = _json(tmp_path / "out" / "summary.json")
    assert set(doc) == {"points", "stats", "design"} and doc["points"] == rows
    st = doc["stats"]
    rms = np.array([r["rms_error_ss"] for r in rows])
    assert (st["points"], st["ok"], st["failure_rate"], st["divergence_rate"]) == (6, 6, 0.0, 0.0)
    s = st["rms_error_ss"]
    assert s["n"] == 6 and s["mean"] == pytest.approx(rms.mean(), rel=1e-14) and s["max"] == rms.max()
    assert s["median"] == pytest.approx(np.median(rms), rel=1e-14) and s["cvar95"] == rms.max()
    assert s["p95"] == pytest.approx(np.percentile(rms, 95), rel=1e-14)
    sine = [r["iae"] for r in rows if r["disturbance.kind"] == "sine"]
    assert st["marginals"]["disturbance.kind"]['"sine"']["iae"]["mean"] == pytest.approx(np.mean(sine), rel=1e-14)
    assert list(st["marginals"]["plant.k"]) == ["7.0", "8.0", "9.0"]
    assert st["saturated_fraction"]["max"] == max(r["saturated_fraction"] for r in rows)  # a metric of every run
    g = _write(tmp_path, TINY + '[random]\nn = 3\nseed = 2\n"plant.k" = {low = 7.0, high = 9.0}\n', "r.toml")
    rows = run_sweep(g, tmp_path / "rnd", executor="serial", **QUIET)
    doc = _json(tmp_path / "rnd" / "summary.json")
    assert "marginals" not in doc["stats"] and doc["stats"]["iae"]["n"] == 3
    lines = (tmp_path / "rnd" / "summary.csv").read_text(encoding="utf-8").splitlines()
    assert lines[0].split(",")[:2] == ["index", "plant.k"]
    assert [float(line.split(",")[1]) for line in lines[1:]] == [r["plant.k"] for r in rows]
    assert all(7.0 <= r["plant.k"] <= 9.0 for r in rows)


@pytest.mark.slow
def test_plots_write_the_study_figures_into_the_manifest(tmp_path):
    import spa_mj.studies.studyplots  # noqa: F401  (a plain import: this project's module must import)

    f = _write(tmp_path, TINY + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    out = tmp_path / "out"
    run_sweep(f, out, executor="serial", plots=True, **QUIET)
    assert (out / "study_rms_error_ss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "study_rms_error_ss.png" in _json(out / "manifest.json")["files"]
    again = run_sweep(f, out, executor="serial", plots=True, **QUIET)  # an earlier study, figures and all
    assert all(r["resumed"] for r in again)
    assert not [q.name for q in out.iterdir() if q.name.startswith(".")]


# ------------------------------------------------------------ resume, stale temporaries, lock, child process


def test_stale_temporaries_of_a_killed_run_are_removed_at_the_next_start(tmp_path):
    f = _write(tmp_path, TINY + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    out = tmp_path / "out"
    rows = run_sweep(f, out, executor="serial", **QUIET)
    pid = rows[0]["folder"][5:]
    stale = out / "runs" / f".{pid}.spa-mj-tmp-k1ll3d"  # what atomic_folder leaves when killed by -9
    stale.mkdir()
    (stale / "trajectory.npz").write_bytes(b"half")
    stale_old = out / "runs" / f".{rows[1]['folder'][5:]}.spa-mj-old-123-abcd"
    stale_old.mkdir()
    (out / ".summary.json.spa-mj-tmp-x1y2").write_text("{", encoding="utf-8")
    again = run_sweep(f, out, executor="serial", **QUIET)
    assert all(r["resumed"] for r in again)
    assert [q.name for d in (tmp_path, out, out / "runs") for q in d.iterdir() if q.name.startswith(".")] == []


@pytest.mark.slow
def test_a_second_sweep_into_the_same_study_at_once_is_refused(tmp_path):
    """Two processes: while one sweep runs, a second into the same folder exits 2 at
    once with one line; the first, stopped by SIGTERM, leaves no temporaries."""
    import subprocess
    import sys
    import time

    # long enough that the first sweep is still running when the second has started and been refused
    # (2 x 5 s points finished within that time on an idle machine, and SIGTERM then met the exiting process)
    f = _write(tmp_path, '[set]\n"sim.t_final" = 20.0\n"sim.t_steady" = 1.0\n[grid]\n"plant.k" = [7.0, 8.0, 9.0, 10.0]\n')
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "spa_mj.cli", "sweep", str(f), "--executor", "serial", "--out", str(out), "--quiet"]
    first = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while not (out / "manifest.json").is_file():  # written once the study is claimed
            assert first.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        second = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, timeout=60)
        assert first.poll() is None  # the first was still running: the refusal was the lock
        err = second.stderr.decode().strip().splitlines()
        assert second.returncode == 2 and err == [f"spa-mj: error: {out} is being written by another spa-mj process"]
        first.terminate()
        assert first.wait(timeout=60) == 128 + 15
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert [q.name for d in (tmp_path, out, out / "runs") for q in d.iterdir() if q.name.startswith(".")] == []


def _fork_workers(monkeypatch):
    """Make the process executor start its workers by fork, whatever the default start method.

    The tests below wrap the engine in this process (monkeypatch); only a forked worker
    inherits the wrapper (spawn and forkserver import the package afresh). Requesting fork
    explicitly keeps them meaningful where it is no longer the default (Python 3.14 on Linux).
    """
    import functools
    import multiprocessing

    import spa_mj.studies.executors as executors

    real = executors.ProcessPoolExecutor
    fork = multiprocessing.get_context("fork")
    monkeypatch.setattr(executors, "ProcessPoolExecutor", functools.partial(real, mp_context=fork))


def test_process_executor_with_one_worker_runs_points_in_a_child(tmp_path, monkeypatch):
    """--executor process --workers 1: the point's run happens in another process
    (its pid recorded by a wrapped engine); --executor serial runs it here."""
    _fork_workers(monkeypatch)
    import spa_mj.engines as engines

    real = engines.simulate
    log = tmp_path / "pids.txt"

    def recording(assembly):
        with open(log, "a", encoding="utf-8") as fh:
            fh.write(f"{os.getpid()}\n")
        return real(assembly)

    monkeypatch.setattr(engines, "simulate", recording)
    f = _write(tmp_path, TINY + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    run_sweep(f, tmp_path / "p", workers=1, executor="process", **QUIET)
    pids = {int(x) for x in log.read_text(encoding="utf-8").split()}
    assert len(pids) == 1 and os.getpid() not in pids
    log.unlink()
    run_sweep(f, tmp_path / "s", executor="serial", **QUIET)
    assert {int(x) for x in log.read_text(encoding="utf-8").split()} == {os.getpid()}


def test_a_process_worker_that_dies_fails_its_points_and_leaves_nothing(tmp_path, monkeypatch):
    """A worker process killed mid-point (os._exit inside the run): its points are
    failed (BrokenProcessPool), their folders absent, the dead worker's temporary
    removed when the study closes; the next invocation runs them."""
    _fork_workers(monkeypatch)
    import spa_mj.engines as engines

    real = engines.simulate
    parent = os.getpid()

    def dying(assembly):
        if os.getpid() != parent and assembly.scenario.plant.k == 8.0:
            os._exit(9)
        return real(assembly)

    monkeypatch.setattr(engines, "simulate", dying)
    f = _write(tmp_path, TINY + '[grid]\n"plant.k" = [8.0]\n')
    out = tmp_path / "out"
    rows = run_sweep(f, out, workers=1, executor="process", **QUIET)
    assert [r["status"] for r in rows] == ["failed"] and "BrokenProcessPool" in rows[0]["error"]
    assert list((out / "runs").iterdir()) == []
    assert [q.name for d in (tmp_path, out) for q in d.iterdir() if q.name.startswith(".")] == []
    monkeypatch.setattr(engines, "simulate", real)
    assert [r["status"] for r in run_sweep(f, out, workers=1, executor="process", **QUIET)] == ["ok"]
