"""``spa-mj report``: one self-contained page per results folder (docs/report.md).

The folders are written by the real commands on short runs (analytic engine,
0.5 s); the large study is synthetic, made of the files a sweep writes.
"""

from __future__ import annotations

import json
import re
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.report import REPORT, write_report

SHORT = ["--set", "sim.t_final=0.5", "--set", "sim.t_steady=0.1"]

SWEEP = """\
[set]
"sim.t_final" = 0.5
"sim.t_steady" = 0.1
[grid]
"plant.k" = [8.0, 9.0]
"sim.max_tracking_error" = [0.0, 1e-6]
"""

TUNE = """\
seed = 0
objective = {metric = "rms_error_ss", over = "cvar95"}
[set]
"controller" = { kind = "pid" }
"sim.t_final" = 0.5
"sim.t_steady" = 0.1
[variants]
n = 2
seed = 1
"plant.k" = [6.0, 11.0]
[space]
"controller.kp" = {low = 0.5, high = 200.0, log = true}
"controller.kd" = {low = 0.001, high = 5.0, log = true}
"""


# ------------------------------------------------------------------ folders


def make_run(base: Path, *extra: str, plots: bool = False) -> Path:
    out = base / "run"
    args = ["simulate", *SHORT, *extra, "--out", str(out)] + ([] if plots else ["--no-plots"])
    assert cli.main(args) == 0
    return out


def make_sweep(base: Path) -> Path:
    f = base / "small.toml"
    f.write_text(SWEEP, encoding="utf-8")
    out = base / "sweep"
    assert cli.main(["sweep", str(f), "--executor", "serial", "--plots", "--quiet", "--out", str(out)]) == 0
    return out


def make_tune(base: Path) -> Path:
    f = base / "tune.toml"
    f.write_text(TUNE, encoding="utf-8")
    out = base / "tune"
    assert cli.main(["tune", str(f), "--trials", "3", "--executor", "serial", "--quiet", "--out", str(out)]) in (0, 1)
    return out


def make_large_sweep(base: Path, real_sweep: Path, n: int = 1000) -> Path:
    """A study of ``n`` points written as a sweep writes it: summary.json, summary.csv,
    manifest.json and runs/<id>/{metrics.json, manifest.json}, the rows and metrics copied
    from the real small study ``real_sweep`` with their values varied."""
    summary = json.loads((real_sweep / "summary.json").read_text(encoding="utf-8"))
    template = summary["points"][0]
    metrics = json.loads((real_sweep / template["folder"] / "metrics.json").read_text(encoding="utf-8"))
    out = base / "large"
    (out / "runs").mkdir(parents=True)
    rng = np.random.default_rng(0)
    rows = []
    statuses = ["ok"] * 7 + ["diverged", "failed", "ok"]
    for i in range(n):
        pid = f"{i:016x}"
        status = statuses[i % len(statuses)]
        rms = float(rng.uniform(0.001, 0.3))
        row = {**template, "index": i, "plant.k": float(6 + 5 * rng.random()), "folder": f"runs/{pid}",
               "status": status, "rms_error_ss": None if status == "failed" else rms}
        if status == "failed":
            row["error"] = "synthetic failure"
        rows.append(row)
        d = out / "runs" / pid
        d.mkdir()
        (d / "metrics.json").write_text(json.dumps({**metrics, "rms_error_ss": row["rms_error_ss"]}), encoding="utf-8")
        (d / "manifest.json").write_text(json.dumps({"written_by": "test", "kind": "run", "files": ["metrics.json"]}),
                                         encoding="utf-8")
    doc = {"points": rows, "stats": summary["stats"], "design": summary.get("design", {"kind": "grid", "keys": ["plant.k"]})}
    (out / "summary.json").write_text(json.dumps(doc), encoding="utf-8")
    cols = list(rows[0])
    (out / "summary.csv").write_text(",".join(cols) + "\n" + "".join(",".join(str(r.get(c, "")) for c in cols) + "\n"
                                                                      for r in rows), encoding="utf-8")
    (out / "manifest.json").write_text(json.dumps({"written_by": "test", "kind": "sweep",
                                                   "files": ["summary.csv", "summary.json"]}), encoding="utf-8")
    return out


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    base = tmp_path_factory.mktemp("report")
    return {"run": make_run(base / "a"), "sweep": make_sweep(base), "tune": make_tune(base)}


def _page(path: Path) -> str:
    return path.read_text(encoding="utf-8")


def _manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text(encoding="utf-8"))


def _self_contained(text: str) -> None:
    """No address outside the page and its folder: no http(s), no external script, style or font."""
    assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", text, re.I)
    assert "<link" not in text and "@import" not in text and "url(" not in text
    for src in re.findall(r'src="([^"]*)"', text):
        assert src.startswith("data:image/png;base64,"), src[:60]
    assert len(re.findall(r"<script", text)) == 1  # the one inline script, no src


# --------------------------------------------------------------- a run


def test_run_report_lists_status_metrics_scenario_and_provenance(folders, capsys):
    run = folders["run"]
    assert cli.main(["report", str(run)]) == 0
    out = capsys.readouterr().out
    page = run / REPORT
    assert str(page) in out
    text = _page(page)
    _self_contained(text)
    assert REPORT in _manifest(run)["files"]
    metrics = json.loads((run / "metrics.json").read_text(encoding="utf-8"))
    assert f'status: <span class="badge s-ok">{metrics["status"]}</span>' in text and metrics["status"] == "ok"
    assert "refinements" in text and "timestep_used" in text  # the numerics block
    # every key metric with its value and unit
    for key, unit in (("rms_error_ss", "rad"), ("iae", "rad s"), ("max_abs_u", "N m"), ("peak_abs_u", "N m")):
        row = re.search(rf"<code>{key}</code></td><td>[^<]*</td><td[^>]*>([^<]*)</td><td>([^<]*)</td>", text)
        assert row, key
        assert float(row.group(1)) == pytest.approx(metrics[key], rel=1e-5) and row.group(2) == unit
    # four figures: tracking, control, adaptive state, hᵀh (the default SPA has a network)
    assert text.count("<figure>") == 4 and "peak_abs_u" in text
    # provenance: the versions metrics.json records
    for dist, ver in metrics["versions"].items():
        assert f"version: {dist}</td><td>{ver}</td>" in text
    assert "engine</td><td>analytic" in text


def test_run_report_status_and_numerics_when_metrics_have_them(tmp_path, folders):
    """The status fields are shown as metrics.json holds them (nothing derived)."""
    run = tmp_path / "run"
    shutil.copytree(folders["run"], run)
    (run / REPORT).unlink(missing_ok=True)
    m = json.loads((run / "metrics.json").read_text(encoding="utf-8"))
    m.update(status="unresolved", status_reason="the step check did not converge",
             numerics={"sentinel": "nan", "tripped": False, "timestep_used": 2.5e-6, "refinements": 3, "resolved": False})
    (run / "metrics.json").write_text(json.dumps(m), encoding="utf-8")
    text = _page(write_report(run))
    assert '<span class="badge s-bad">unresolved</span> — the step check did not converge' in text
    assert "timestep_used</td><td>2.5e-06 s</td>" in text and "refinements</td><td>3</td>" in text
    assert "resolved</td><td>no</td>" in text


def test_scenario_table_lists_every_key_and_marks_the_differences(tmp_path):
    from spa_mj.report.scenario_table import scenario_rows
    from spa_mj.scenario import load_scenario

    run = make_run(tmp_path, "--set", "controller.kind=pid", "--set", "controller.kp=7", "--set", "nominal.k=9")
    doc = tomllib.loads((run / "scenario.toml").read_text(encoding="utf-8"))

    def leaves(d, prefix=""):
        for k, v in d.items():
            yield from (leaves(v, f"{prefix}{k}.") if isinstance(v, dict) else [f"{prefix}{k}"])

    rows = scenario_rows(load_scenario(run / "scenario.toml"))
    assert [r[0] for r in rows] == list(leaves(doc))  # every key of the file, in its order
    differ = {k for k, v, _u, d in rows if v != d}
    assert differ == {"sim.t_final", "sim.t_steady", "controller.kind", "controller.kp", "nominal.k"}
    text = _page(write_report(run))
    marked = re.findall(r'<tr class="diff"><td><code>([^<]+)</code>', text)
    assert set(marked) == differ
    unit = re.search(r"<code>plant\.k</code></td><td>[^<]*</td><td>([^<]*)</td>", text).group(1)
    assert unit == "N m/rad"


def test_envelope_keeps_every_bucket_extreme():
    from spa_mj.report.figures import envelope

    rng = np.random.default_rng(1)
    t = np.linspace(0, 20, 20001)
    y = rng.standard_normal(t.size)
    y[12345] = 40.0
    y[777] = np.nan
    tt, yy = envelope(t, y, buckets=100)
    assert tt.size <= 200 and np.all(np.diff(tt) > 0)
    assert np.nanmax(yy) == 40.0 and np.nanmin(yy) == np.nanmin(y)
    edges = np.linspace(0, t.size, 101).astype(int)
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (tt >= t[a]) & (tt <= t[b - 1])
        assert yy[inside].max() == np.nanmax(y[a:b]) and yy[inside].min() == np.nanmin(y[a:b])
    short_t, short_y = envelope(t[:50], y[:50], buckets=100)
    assert short_t.size == 50


def test_simulate_with_plots_writes_the_report(tmp_path):
    run = make_run(tmp_path, plots=True)
    text = _page(run / REPORT)
    assert REPORT in _manifest(run)["files"]
    assert "<title>spa-mj run: run</title>" in text and ".spa-mj-tmp-" not in text
    assert cli.main(["simulate", *SHORT, "--out", str(run)]) == 0  # replaced like any file the tool wrote
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_report_that_fails_never_costs_the_run(tmp_path, monkeypatch, capsys):
    """simulate writes its results folder even when the page cannot be made: one warning line."""
    from spa_mj.report import run_page

    def broken(*_a, **_k):
        raise RuntimeError("figure backend exploded")

    monkeypatch.setattr(run_page, "run_figures", broken)
    run = make_run(tmp_path, plots=True)
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["spa-mj: warning: no report.html for run (RuntimeError: figure backend exploded)"]
    assert (run / "metrics.json").is_file() and not (run / REPORT).exists()
    assert REPORT not in _manifest(run)["files"]
    assert sorted(p.name for p in run.parent.iterdir()) == ["run"]


# ------------------------------------------------------------- a study


def test_sweep_report_points_statuses_and_statistics(folders):
    sweep = folders["sweep"]
    assert REPORT in _manifest(sweep)["files"]  # written by sweep --plots
    text = _page(sweep / REPORT)
    _self_contained(text)
    summary = json.loads((sweep / "summary.json").read_text(encoding="utf-8"))
    points = summary["points"]
    assert summary["design"]["kind"] == "grid" and summary["design"]["keys"] == ["plant.k", "sim.max_tracking_error"]
    for p in points:  # a table row links to the point's section, which links to its folder
        i = p["index"]
        assert f'<a href="#p-{i}">{i}</a>' in text and f'id="p-{i}"' in text
        assert f'<a href="{p["folder"]}/">' in text
    table = text.split('id="points-table"')[1].split("</table>")[0]
    rows = re.findall(r"<tr( class=\"bad\")?><td[^>]*><a href=\"#p-(\d+)\">", table)
    assert {int(i) for cls, i in rows if cls} == {p["index"] for p in points if p["status"] != "ok"} == {1, 3}
    assert len(rows) == len(points)
    cvar = summary["stats"]["rms_error_ss"]["cvar95"]
    assert re.search(r"<code>rms_error_ss</code></td><td>rad</td>(<td[^>]*>[^<]*</td>){5}"
                     rf'<td class="n" data-v="{re.escape(repr(float(cvar)))}">', text)
    assert "divergence_rate</td><td>0.5</td>" in text
    assert text.count("<figure>") == 1  # the study figure only, no per-point figures


def test_report_in_a_study_folder_survives_a_resumed_sweep(tmp_path, folders):
    sweep = tmp_path / "sweep"
    shutil.copytree(folders["sweep"], sweep)
    f = tmp_path / "small.toml"
    f.write_text(SWEEP, encoding="utf-8")
    assert cli.main(["sweep", str(f), "--executor", "serial", "--quiet", "--out", str(sweep)]) == 0
    assert REPORT in _manifest(sweep)["files"]
    assert cli.main(["report", str(sweep)]) == 0
    assert cli.main(["sweep", str(f), "--executor", "serial", "--quiet", "--out", str(sweep)]) == 0


def test_large_study_page_stays_light(tmp_path, folders):
    large = make_large_sweep(tmp_path, folders["sweep"])
    text = _page(write_report(large))
    assert len(text) < 2_500_000
    assert text.count('class="point"') == 1000 and "<figure>" not in text
    assert text.count('<tr class="bad">') >= 200  # every 8th and 9th of 10 points


# ------------------------------------------------------ the other kinds


def test_tune_report_history_best_and_trials(folders):
    tune = folders["tune"]
    assert cli.main(["report", str(tune)]) == 0
    text = _page(tune / REPORT)
    _self_contained(text)
    trials = (tune / "trials.csv").read_text(encoding="utf-8").splitlines()
    table = text.split('id="trials-table"')[1].split("</table>")[0]
    assert table.count("<tr") == len(trials)  # the head and one row per trial
    best = (tune / "best.toml").read_text(encoding="utf-8")
    number = re.search(r"= trial (\d+)", best).group(1)
    assert f"number</td><td>{number}</td>" in text
    assert best.splitlines()[0].replace("&", "&amp;") in text
    assert text.count("<figure>") == 2


def test_report_in_a_tuning_folder_survives_more_trials(tmp_path, folders, capsys):
    tune = tmp_path / "tune"
    shutil.copytree(folders["tune"], tune)
    assert cli.main(["report", str(tune)]) == 0
    f = tmp_path / "tune.toml"
    f.write_text(TUNE, encoding="utf-8")
    assert cli.main(["tune", str(f), "--trials", "1", "--executor", "serial", "--quiet", "--out", str(tune)]) in (0, 1)
    assert REPORT in _manifest(tune)["files"]
    assert cli.main(["report", str(tune)]) == 0
    assert "<p>4 trials</p>" in _page(tune / REPORT)
    capsys.readouterr()


def test_margin_report_lists_every_evaluation(tmp_path, capsys):
    out = tmp_path / "margin"
    assert cli.main(["margin", "--key", "plant.k", "--limit", "1.002x", "--range", "4,12", "--coarse", "3",
                     "--tol", "1", *SHORT, "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert cli.main(["report", str(out)]) == 0
    text = _page(out / REPORT)
    doc = json.loads((out / "margin.json").read_text(encoding="utf-8"))
    table = text.split('id="evaluations-table"')[1].split("</table>")[0]
    assert table.count("<tr") == len(doc["evaluations"]) + 1 and len(doc["evaluations"]) > 3
    assert table.count('<tr class="bad">') == sum(not e["pass"] for e in doc["evaluations"])
    assert "bisect" in table and text.count("<figure>") == 1


def test_reproduce_writes_the_claims_report(tmp_path, monkeypatch):
    from spa_mj.paper import reproduce as rp

    monkeypatch.setattr(rp, "RUNS", (rp.RUNS[2],))  # run1_engaged
    out = tmp_path / "rep"
    rp.reproduce(out, quick=True, plots=True, quiet=True)
    assert REPORT in _manifest(out)["files"]
    text = _page(out / REPORT)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    table = text.split('id="claims-table"')[1].split("</table>")[0]
    assert table.count("<tr") == len(summary["claims"]) + 1
    for c in summary["claims"]:
        assert f"<code>{c['command']}</code>" in table
    assert '<a href="#run-0">run1_engaged</a>' in table and 'id="run-0"' in text


def test_folder_of_run_folders(tmp_path, folders):
    """A kind this report does not know (the validation runs of spa-mj check): its table and its runs."""
    check = tmp_path / "check"
    shutil.copytree(folders["run"], check / "runs" / "first")
    (check / "results.csv").write_text("case,passed\nfirst,true\n", encoding="utf-8")
    (check / "manifest.json").write_text(json.dumps({"kind": "check", "files": ["results.csv"]}), encoding="utf-8")
    text = _page(write_report(check))
    assert "<h3>results.csv</h3>" in text and "<td>first</td>" in text
    assert '<a href="#r-0">runs/first</a>' in text and '<a href="runs/first/">' in text


def test_folder_of_nested_results_folders(tmp_path, folders):
    """A folder without a manifest holding results folders at any depth up to MAX_DEPTH (the root
    of spa-mj check's DIR/<file>/<case>/<engine>): its runs, and its other outputs linked."""
    root = tmp_path / "check"
    shutil.copytree(folders["run"], root / "validate_paper" / "run1" / "analytic")
    shutil.copytree(folders["sweep"], root / "validate_paper" / "margins" / "analytic" / "study")
    shutil.copytree(folders["run"], root / "a" / "b" / "c" / "d" / "too_deep")
    assert cli.main(["report", str(root)]) == 0
    text = _page(root / REPORT)
    assert not (root / "manifest.json").exists()
    assert '<a href="#r-0">validate_paper/run1/analytic</a>' in text and "too_deep" not in text
    assert text.count('class="point"') == 1  # the study's points stay on the study's page
    assert '<a href="validate_paper/margins/analytic/study/report.html">' in text
    assert "points 4, ok 2, lost_track 2, diverged 0, unresolved 0, failed 0" in text


# -------------------------------------------------------------- bad input


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("spa-mj: error: "), err
    return err[0]


def test_bad_input_is_one_line_and_exit_2(tmp_path, folders, capsys):
    run = tmp_path / "run"
    shutil.copytree(folders["run"], run)
    cases = [
        ([str(tmp_path / "missing")], "no such folder"),
        ([str(run / "metrics.json")], "not a folder"),
        ([str(tmp_path / "empty")], "holds no manifest.json and no results folder"),
        ([str(run), "--out", str(run / "other.html")], "must be"),
        ([str(run), "--out", str(run / "scenario.toml")], "must be"),
        ([str(run), "--out", str(tmp_path)], "is a folder"),
        ([str(run), "--out", str(tmp_path / "no" / "r.html")], "does not exist"),
    ]
    (tmp_path / "empty" / "a" / "b").mkdir(parents=True)
    user = tmp_path / "mine.html"
    user.write_text("<p>my notes</p>", encoding="utf-8")
    cases.append(([str(run), "--out", str(user)], "not a report spa-mj wrote"))
    (tmp_path / "link.html").symlink_to(user)
    cases.append(([str(run), "--out", str(tmp_path / "link.html")], "not a report spa-mj wrote"))
    shutil.copytree(folders["run"], tmp_path / "other")
    cases.append(([str(run), "--out", str(tmp_path / "other" / "x.html")], "inside another results folder"))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text("{", encoding="utf-8")
    cases.append(([str(tmp_path / "bad")], "not a spa-mj manifest"))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for args, words in cases:
        assert cli.main(["report", *args]) == 2, args
        assert words in _one_line(capsys), args
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert user.read_text(encoding="utf-8") == "<p>my notes</p>"


def test_report_elsewhere_and_again(tmp_path, folders, capsys):
    run = tmp_path / "run"
    shutil.copytree(folders["run"], run)
    (run / REPORT).unlink(missing_ok=True)
    man = _manifest(run)
    man["files"] = [f for f in man["files"] if f != REPORT]
    (run / "manifest.json").write_text(json.dumps(man), encoding="utf-8")
    other = tmp_path / "elsewhere.html"
    assert cli.main(["report", str(run), "--out", str(other)]) == 0
    assert REPORT not in _manifest(run)["files"] and not (run / REPORT).exists()
    assert '<a href="run/">run</a>' in _page(other)  # the folder's address from the page
    first = other.read_bytes()
    assert cli.main(["report", str(run), "--out", str(other)]) == 0  # its own report is replaced
    assert other.read_bytes() == first  # deterministic
    assert cli.main(["report", str(run)]) == 0 and cli.main(["report", str(run)]) == 0
    assert _manifest(run)["files"].count(REPORT) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere.html", "run"]  # no temporaries
    capsys.readouterr()
