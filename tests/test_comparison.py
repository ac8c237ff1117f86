"""The controller comparison's pieces: the effort objective and ``--seed`` of ``spa-mj tune``, the
``rms_u`` metric, the held-out score and plant sets, and the paired bootstrap (spa_mj.studies.comparison)."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.studies import comparison as cmp
from tests.test_tune import _rows, _write

REPO = Path(__file__).resolve().parents[1]

EFFORT = """
seed = 0
objective = {metric = "rms_error_ss", over = "max", effort = {metric = "rms_u", weight = 0.01}}
[set]
"sim.t_final" = 1.0
"sim.t_steady" = 0.5
"controller" = {kind = "lqr"}
[variants]
n = 2
seed = 5
"plant.k" = [7.0, 10.0]
[space]
"controller.lqr_r" = {low = 0.01, high = 1.0, log = true}
"""


# ------------------------------------------------------------------ rms_u


def test_rms_u_of_a_sine_torque_is_its_closed_form():
    """u = U sin t over one period: the trapezoid integral of u² on N + 1 points is exactly U² π
    (the cosines cancel over the period), so rms_u = sqrt(U² π / (2 π)) = U/√2."""
    from tests.test_results import _record
    from spa_mj.run.metrics import compute_metrics

    N, U = 1000, 3.0
    t = np.arange(N + 1) * (2 * np.pi / N)
    m = compute_metrics(_record(t, np.zeros_like(t), u=U * np.sin(t)), t_steady=0.0)
    assert m["control_energy"] == pytest.approx(U * U * np.pi, rel=1e-12)
    assert m["rms_u"] == pytest.approx(U / math.sqrt(2.0), rel=1e-12)


# --------------------------------------------------------- the effort objective and --seed


def test_effort_objective_scores_metric_plus_weighted_effort(tmp_path, capsys):
    """Each variant's score is rms_error_ss + w * rms_u of its own run (read back from the run's
    metrics.json), and the trial's value is the worst of them (over = "max")."""
    tune = _write(tmp_path, EFFORT)
    out = tmp_path / "s"
    assert cli.main(["tune", str(tune), "--trials", "2", "--out", str(out), "--executor", "serial",
                     "--quiet"]) == 0
    rows = _rows(out)
    assert "score[v0]" in rows[0] and "rms_error_ss[v0]" not in rows[0]
    for r in rows:
        assert r["status"] == "ok"
        from spa_mj.studies.tune.spec import load_tuning

        spec = load_tuning(tune)
        scores = []
        for i, v in enumerate(spec.variants):
            sc = spec.scenario({"controller.lqr_r": float(r["controller.lqr_r"])}, v, "x")
            from spa_mj.studies.sweep import point_id

            m = json.loads((out / "runs" / point_id(sc) / "metrics.json").read_text())
            scores.append(m["rms_error_ss"] + 0.01 * m["rms_u"])
            assert float(r[f"score[v{i}]"]) == scores[-1]
        assert float(r["value"]) == max(scores)
    assert "rms_error_ss + 0.01 * rms_u" in (out / "best.toml").read_text()


@pytest.mark.parametrize("effort,needle", [
    ('{metric = "rms_u"}', "effort.weight"),
    ('{metric = "rms_u", weight = -1.0}', "effort.weight"),
    ('{metric = "rms_u", weight = inf}', "effort.weight"),
    ('{metric = "nope", weight = 1.0}', "effort.metric"),
    ('{metric = "rms_u", weight = 1.0, x = 2}', "effort.x"),
    ('"rms_u"', "effort must be a table"),
])
def test_bad_effort_term_exit_2_with_one_line(tmp_path, capsys, effort, needle):
    text = EFFORT.replace('effort = {metric = "rms_u", weight = 0.01}', f"effort = {effort}")
    tune = _write(tmp_path, text)
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "s").exists()


def test_seed_option_replaces_the_files_seed(tmp_path):
    """--seed S gives the identity of the same file written with seed = S, and another seed another one."""
    from spa_mj.studies.tune.spec import load_tuning

    a = load_tuning(_write(tmp_path, EFFORT.replace("seed = 0\n", "seed = 7\n", 1), "a.toml"))
    b = load_tuning(_write(tmp_path, EFFORT, "b.toml"), 7)
    c = load_tuning(_write(tmp_path, EFFORT, "c.toml"), 8)
    assert b.seed == 7 and a.identity() == b.identity() != c.identity()


@pytest.mark.parametrize("seed", ["-1", str(2**64), "x", "1e3"])
def test_bad_seed_option_exit_2(tmp_path, capsys, seed):
    tune = _write(tmp_path, EFFORT)
    assert cli.main(["tune", str(tune), "--trials", "1", "--seed", seed, "--out", str(tmp_path / "s")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_comparison_tuning_files_load():
    """Every shipped setting and kind is a valid tuning file; the surface controllers tune c over
    Hurwitz choices only, and the effort setting's weight is the documented one."""
    from spa_mj.studies.tune.spec import load_tuning

    for setting in cmp.SETTINGS:
        for kind in cmp.KINDS:
            spec = load_tuning(REPO / "experiments" / "tune" / "comparison" / setting / f"{kind}.toml")
            keys = {p.key for p in spec.space}
            assert {"plant.k", "plant.Jl", "plant.backlash", "plant.drive_friction",
                    "plant.load_friction"} == set(spec.variants[0])
            if kind in ("spa", "full_rbf"):
                assert {"controller.rbf.width", "controller.rbf.input_scale", "controller.c"} <= keys
                for c1, c2, c3 in next(p for p in spec.space if p.key == "controller.c").choices:
                    assert c1 > 0 and c3 > 0 and c3 * c2 > c1  # Routh-Hurwitz of λ³ + c3 λ² + c2 λ + c1
            assert spec.effort == (("rms_u", cmp.EFFORT_WEIGHT) if setting == "effort" else None)


# ------------------------------------------------------------------ held-out runs


def test_heldout_score_by_status():
    assert cmp.score("limit10", {"status": "ok", "rms_error_ss": 0.02, "rms_u": 3.0}) == 0.02
    assert cmp.score("effort", {"status": "ok", "rms_error_ss": 0.02, "rms_u": 3.0}) == 0.02 + 3.0 * 1e-3
    for status in ("lost_track", "diverged", "failed"):
        assert cmp.score("sampled", {"status": status, "rms_error_ss": 5.0}) == cmp.LOST_SCORE
    assert cmp.score("limit10", {"status": "unresolved", "rms_error_ss": 0.02}) is None


def test_heldout_plants_are_not_tuning_plants_and_lie_in_their_boxes():
    from spa_mj.studies.tune.spec import load_tuning

    tuning = load_tuning(REPO / "experiments" / "tune" / "comparison" / "limit10" / "spa.toml").variants
    seen = {tuple(sorted(v.items())) for v in tuning}
    for box, spec in cmp.HELDOUT_BOXES.items():
        for v in cmp._variants(box, 8):
            assert tuple(sorted(v.items())) not in seen
            for k, x in v.items():
                assert spec[k][0] <= x <= spec[k][1]
    same, wide = cmp.HELDOUT_BOXES["same"], cmp.HELDOUT_BOXES["wide"]
    for k in same:
        if k != "seed":
            assert wide[k][0] <= same[k][0] and wide[k][1] >= same[k][1] and wide[k] != same[k]


# ------------------------------------------------------------------ bootstrap


def test_bootstrap_of_tables_constant_over_seeds_gives_exact_paired_differences():
    """With every seed equal, a seed resample changes nothing, so A = B + 0.01 on every plant gives a
    difference of exactly 0.01 in every resample: the interval is [0.01, 0.01] and excludes zero;
    identical tables give [0, 0], which does not."""
    v = np.linspace(0.01, 0.05, 8)
    b = np.tile(v, (3, 1))
    res = cmp.bootstrap({"A": b + 0.01, "B": b, "C": b.copy()}, n_boot=500, seed=1)
    ab = res["pairs"]["A-B"]
    assert ab["diff"] == pytest.approx(0.01) and ab["lo"] == pytest.approx(0.01) and ab["hi"] == pytest.approx(0.01)
    assert ab["excludes_zero"]
    bc = res["pairs"]["B-C"]
    assert bc["lo"] == bc["hi"] == 0.0 and not bc["excludes_zero"]
    k = res["kinds"]["B"]
    assert k["mean"] == pytest.approx(v.mean()) and v.min() <= k["lo"] <= k["mean"] <= k["hi"] <= v.max()


def test_bootstrap_interval_covers_the_spread_and_counts_unscored_runs():
    """Noisy seeds widen the interval; the mean lies inside it; a NaN (unresolved) run is counted and
    left out; a controller without any score is left out; the same seed gives the same intervals."""
    rng = np.random.default_rng(0)
    a = 0.03 + 0.01 * rng.standard_normal((3, 8))
    a[1, 2] = np.nan
    none = np.full((3, 8), np.nan)
    r1 = cmp.bootstrap({"A": a, "Z": none}, n_boot=2000, seed=4)
    assert "Z" not in r1["kinds"] and r1["pairs"] == {}
    k = r1["kinds"]["A"]
    assert k["n_scored"] == 23 and k["n_unscored"] == 1
    assert k["lo"] < k["mean"] < k["hi"] and k["hi"] - k["lo"] > 0.002
    assert cmp.bootstrap({"A": a}, n_boot=2000, seed=4)["kinds"]["A"] == k


# ------------------------------------------------------------------ comparison.json and its docs


def _fake_study(out: Path, setting: str, kind: str, seed: int, best: dict, values: dict) -> None:
    """A tuning folder with a two-trial trials.csv and one held-out metrics.json per (box, variant)."""
    folder = out / "tune" / f"{setting}-{kind}-s{seed}"
    folder.mkdir(parents=True)
    names = sorted(best)
    lines = ["number,state,value,status," + ",".join(names),
             "0,COMPLETE,inf,lost_track," + ",".join(str(best[n]) for n in names),
             "1,COMPLETE,0.5,ok," + ",".join(str(best[n]) for n in names)]
    (folder / "trials.csv").write_text("\n".join(lines) + "\n")
    (folder / "best.toml").write_text("# the best trial's scenario (not read by build)\n")
    for (box, i), (status, rms) in values.items():
        run = out / "heldout" / folder.name / f"{box}-{i}"
        run.mkdir(parents=True)
        (run / "metrics.json").write_text(json.dumps({"status": status, "rms_error_ss": rms, "rms_u": 2.0,
                                                      "max_loop_gain": None, "numerics": {}}))


def test_comparison_document_and_its_generated_docs(tmp_path):
    """build() reads the folders back: trial counts, the best value, a best on a bound, the held-out
    means (a lost run scoring the loss threshold), paired intervals, and the sentences written from them."""
    from spa_mj.studies import comparison_report as rep

    plan = cmp.Plan(settings=("limit10",), kinds=("lqr", "pid"), seeds=(0, 1), trials=2, heldout_n=2,
                    rate_settings=(), margin_settings=(), n_boot=300)
    lqr = {("same", 0): ("ok", 0.001), ("same", 1): ("ok", 0.002), ("wide", 0): ("ok", 0.003),
           ("wide", 1): ("lost_track", 7.0)}
    pid = {(b, i): ("ok", 0.1 + 0.01 * i) for b in ("same", "wide") for i in range(2)}
    for seed in (0, 1):
        _fake_study(tmp_path, "limit10", "lqr", seed, {"controller.lqr_r": 1e-6, "controller.lqr_q[0]": 1e4}, lqr)
        _fake_study(tmp_path, "limit10", "pid", seed, {"controller.kp": 30.0}, pid)
    doc = cmp.build(plan, tmp_path, {"tune": {"x": 2.0}}, "cmd")
    sd = doc["settings"]["limit10"]
    k = sd["kinds"]["lqr"]["seeds"]["0"]
    assert k["trials"] == 2 and k["finite"] == 1 and k["status"] == {"lost_track": 1, "ok": 1}
    assert k["best"]["value"] == 0.5 and any("lqr_r" in h and "low bound" in h for h in k["best"]["on_bounds"])
    assert sd["heldout"]["same"]["kinds"]["lqr"]["mean"] == pytest.approx(0.0015)
    assert sd["heldout"]["wide"]["kinds"]["lqr"]["mean"] == pytest.approx((0.003 + cmp.LOST_SCORE) / 2)
    pair = sd["heldout"]["same"]["pairs"]["lqr-pid"]
    assert pair["excludes_zero"] and pair["hi"] < 0
    assert not doc["standard_met"]
    # a seed whose tuning found no finite trial has no law: it scores the loss threshold on every plant
    (tmp_path / "tune" / "limit10-pid-s1" / "best.toml").unlink()
    pid_same = cmp.build(plan, tmp_path, {}, "cmd")["settings"]["limit10"]["heldout"]["same"]["kinds"]["pid"]
    assert pid_same["mean"] == pytest.approx((0.1 + 0.11 + 2 * cmp.LOST_SCORE) / 4)
    (tmp_path / "tune" / "limit10-pid-s1" / "best.toml").write_text("")
    text = rep.markdown(doc)
    assert "Pilot budget" in text and "lqr beats pid" in text and "| lqr | 2 / 4 |" in text
    assert "lqr beats pid" in rep.claim(doc) and "pilot" in rep.claim(doc)
    budget = sd["budget"]
    assert budget["complete"] and budget["studies_complete"] == 4 and budget["heldout_runs"] == 16
    # one study short of the budget: the setting is incomplete, said so, never ranked; the pilot shows it
    rows = (tmp_path / "tune" / "limit10-lqr-s1" / "trials.csv").read_text().splitlines()
    (tmp_path / "tune" / "limit10-lqr-s1" / "trials.csv").write_text("\n".join(rows[:-1]) + "\n")
    short = cmp.build(plan, tmp_path, {}, "cmd, resumed")
    b = short["settings"]["limit10"]["budget"]
    assert not b["complete"] and b["studies_complete"] == 3 and b["trials"]["lqr-s1"] == 1
    assert "Incomplete, not ranked:** 3 of 4 studies hold all 2 trials, 16 of 16" in rep.markdown(short)
    assert "limit10`: incomplete at this budget" in rep.claim(short) and "beats" not in rep.claim(short)
    assert "| lqr | 2 / 4 |" in rep.pilot_markdown(doc, short) and rep.PILOT in rep.pilot_markdown(doc, short)
    assert "the pilot itself" in rep.pilot_markdown(doc, doc)
    standard = dict(doc, command="standard", plan=dict(doc["plan"], trials=48, seeds=[0, 1, 2], heldout_n=8))
    assert "superseded" in rep.pilot_markdown(doc, standard)
    assert "pilot" not in rep.claim(standard) and "lqr beats pid" in rep.claim(standard)
    # a setting with rate runs planned but none run: said in one line, no table of dashes, no figure
    unrated = dict(doc, settings={"limit10": dict(sd, rate={"lqr": {"1e-05": {"values": [None, None]}}})})
    assert "rate runs have not run yet" in rep.markdown(unrated) and "T = 10 µs" not in rep.markdown(unrated)
    # a setting with no study at all: not run yet, no table, not in the standard's count
    both = cmp.build(dataclasses.replace(plan, settings=("limit10", "effort")), tmp_path, {}, "cmd")
    assert not both["settings"]["effort"]["budget"]["run"] and not both["standard_met"]
    effort_text = rep.markdown(both).split("Setting `effort`")[1]
    assert "**Not run yet**" in effort_text and "| lqr |" not in effort_text
    assert [p.name for p in rep.figures(both, tmp_path / "fig2")] == ["comparison_heldout.png"]  # no empty panel
    pngs = rep.figures(doc, tmp_path / "fig")
    assert [p.name for p in pngs] == ["comparison_heldout.png"] and pngs[0].stat().st_size > 1000


def test_rate_runs_are_ranked_per_control_period(tmp_path):
    """The rate runs read back: every controller bootstrapped together at each period, so that "A beats B"
    at a period is written only where the interval of the difference over the seeds excludes zero, a lost
    run scores the loss threshold, and the best at a period is named only when it beats every other one."""
    from spa_mj.studies import comparison_report as rep

    plan = cmp.Plan(settings=("limit10",), kinds=("lqr", "pid", "spa"), seeds=(0, 1), trials=2, heldout_n=2,
                    rate_settings=("limit10",), rate_periods=(1e-5, 1e-3), margin_settings=(), n_boot=400)
    held = {(b, i): ("ok", 0.01) for b in ("same", "wide") for i in range(2)}
    # T = 10 µs: lqr 0.001/0.002, pid 0.1/0.11, spa 0.0015/0.5 (one poor seed); T = 1 ms: lqr lost on both
    # seeds (each scores the loss threshold), pid 0.2/0.21, spa unresolved on both (no score)
    rate = {"lqr": [("ok", 0.001), ("ok", 0.002), ("lost_track", 9.0), ("lost_track", 9.0)],
            "pid": [("ok", 0.1), ("ok", 0.11), ("ok", 0.2), ("ok", 0.21)],
            "spa": [("ok", 0.0015), ("ok", 0.5), ("unresolved", 0.3), ("unresolved", 0.3)]}
    for kind, runs in rate.items():
        for seed in (0, 1):
            _fake_study(tmp_path, "limit10", kind, seed, {"controller.kp": 30.0}, held)
            for T, (status, rms) in zip((1e-5, 1e-3), runs[seed::2]):
                f = tmp_path / "rate" / f"limit10-{kind}-s{seed}" / f"T{T:.0e}"
                f.mkdir(parents=True)
                (f / "metrics.json").write_text(json.dumps({"status": status, "rms_error_ss": rms}))
    doc = cmp.build(plan, tmp_path, {}, "cmd")
    sd = doc["settings"]["limit10"]
    fast, slow = sd["rate_pairs"]["1e-05"], sd["rate_pairs"]["0.001"]
    assert fast["lqr-pid"]["excludes_zero"] and fast["lqr-pid"]["hi"] < 0
    assert not fast["lqr-spa"]["excludes_zero"] and not fast["pid-spa"]["excludes_zero"]
    assert sd["rate"]["lqr"]["0.001"]["mean"] == cmp.LOST_SCORE and "mean" not in sd["rate"]["spa"]["0.001"]
    assert slow["lqr-pid"]["excludes_zero"] and slow["lqr-pid"]["lo"] > 0 and set(slow) == {"lqr-pid"}
    lines = rep.rate_verdicts(sd)
    assert lines[0].startswith("T = 10 µs: no single best resolved (lowest mean: lqr); lqr beats pid")
    assert lines[0].endswith("2 of 3 pairs not resolved.")
    assert lines[1].startswith("T = 1000 µs: **pid is best**") and "pid beats lqr" in lines[1]
    assert "`limit10` 10 µs none resolved, 1000 µs pid." in rep.claim(doc)
    assert [p.name for p in rep.figures(doc, tmp_path / "fig")] == ["comparison_heldout.png", "comparison_rate.png"]
    assert f"- {lines[1]}" in rep.markdown(doc).split("Which controller is best at which control rate")[1]
    # a seed whose tuning found no law scores the loss threshold at every period, as on the held-out plants
    (tmp_path / "tune" / "limit10-spa-s1" / "best.toml").unlink()
    spa = cmp.build(plan, tmp_path, {}, "cmd")["settings"]["limit10"]["rate"]["spa"]
    assert spa["1e-05"]["values"] == [0.0015, cmp.LOST_SCORE] and spa["0.001"]["values"] == [None, cmp.LOST_SCORE]
    # a law lost at its own period (40 µs for a continuous setting) has no margin to find: said so, not "not run"
    own = tmp_path / "rate" / "limit10-lqr-s0" / "T4e-05"
    own.mkdir(parents=True)
    (own / "metrics.json").write_text(json.dumps({"status": "lost_track", "rms_error_ss": 3.0}))
    assert cmp.margin_problems(dataclasses.replace(plan, margin_settings=("limit10",)), tmp_path) == []
    doc = cmp.build(dataclasses.replace(plan, margin_settings=("limit10",)), tmp_path, {}, "cmd")
    mg = doc["settings"]["limit10"]["margin"]["lqr"]
    assert mg["own_status"] == "lost_track" and mg["margin"] is None
    assert "within 10 %: lqr (limit10) none: lost_track at its own period (40 µs)." in rep.claim(doc)
