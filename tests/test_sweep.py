"""``spa-mj sweep``: grid and random points, validation, failure isolation, resume."""

from __future__ import annotations

import json

import pytest

from spa_mj import cli
from spa_mj.scenario import ScenarioError
from spa_mj.sweep import load_sweep, run_sweep

SHORT = '[set]\n"sim.t_final" = 0.5\n"sim.t_steady" = 0.25\n"controller.rbf.input_scale" = "auto"\n'


def _write(tmp_path, body, name="sw.toml"):
    f = tmp_path / name
    f.write_text(body)
    return f


def test_grid_is_full_factorial_and_random_is_seeded(tmp_path):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n"controller.kind" = ["spa", "ideal", "lqr"]\n')
    pts = load_sweep(f)
    assert len(pts) == 6
    assert {(p["plant.k"], p["controller.kind"]) for p, _ in pts} == {
        (k, c) for k in (8.0, 9.0) for c in ("spa", "ideal", "lqr")}
    assert all(sc.sim.t_final == 0.5 for _, sc in pts)
    g = _write(tmp_path, SHORT + '[random]\nn = 5\nseed = 7\n"plant.k" = [6.0, 11.0]\n', "r.toml")
    a, b = load_sweep(g), load_sweep(g)
    assert [p for p, _ in a] == [p for p, _ in b]
    assert all(6.0 <= p["plant.k"] <= 11.0 for p, _ in a)


@pytest.mark.parametrize("body,word", [
    (SHORT + '[grid]\n"plant.k" = [8.0, -1.0]\n', "point 1"),
    (SHORT + '[grid]\n"plant.nope" = [1]\n', "plant.nope"),
    ('[grid]\n"plant.k" = [1]\n[random]\nn = 2\n', "exactly one"),
    ('bogus = 1\n[grid]\n"plant.k" = [1]\n', "bogus"),
    ('[random]\nn = 0\n', "random.n"),
])
def test_bad_sweep_exits_2_before_running(tmp_path, capsys, body, word):
    f = _write(tmp_path, body)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0]
    assert not out.exists()
    with pytest.raises(ScenarioError):
        load_sweep(f)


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
    rows = run_sweep(f, out, executor="serial", progress=lambda *_: None)
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert "boom" in rows[1]["error"]
    assert not (out / "runs" / "0001").exists()
    first = json.loads((out / "runs" / "0000" / "metrics.json").read_text())

    monkeypatch.setattr(engines, "simulate", real)
    rows2 = run_sweep(f, out, executor="serial", progress=lambda *_: None)
    assert [r["status"] for r in rows2] == ["ok", "ok", "ok"]
    assert rows2[0].get("resumed") and rows2[2].get("resumed") and not rows2[1].get("resumed")
    assert json.loads((out / "runs" / "0000" / "metrics.json").read_text()) == first
    assert (out / "summary.csv").read_text().count("\n") == 4


def test_process_executor_equals_serial(tmp_path):
    f = _write(tmp_path, SHORT + '[grid]\n"controller.kind" = ["spa", "ideal"]\n')
    serial = run_sweep(f, tmp_path / "a", executor="serial", progress=lambda *_: None)
    procs = run_sweep(f, tmp_path / "b", workers=2, executor="process", progress=lambda *_: None)
    for r1, r2 in zip(serial, procs):
        for k in ("rms_error_ss", "iae", "max_abs_u", "control_energy"):
            assert r1[k] == r2[k]
