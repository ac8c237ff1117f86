"""``spa-mj tune``: the tuning file, the study folder, resume, determinism, bad input.

The runs are short analytic ones (2 s) of linear closed loops, so that what the
tuner finds can be checked against what the physics says.
"""

from __future__ import annotations

import csv
import math

import pytest

from spa_mj import cli

LINEAR = """
seed = 3
objective = "rms_error_ss"
[set]
"sim.t_final" = 2.0
"sim.t_steady" = 1.0
"sim.x0" = [0.0, 0.0, 0.0, 0.0]
"disturbance.kind" = "none"
"controller" = {kind = "pid", kp = 5.0, ki = 1.0}
[space]
"reference.amplitude" = {low = 0.2, high = 2.0}
"""

PID = """
seed = 0
objective = {metric = "rms_error_ss", over = "max"}
[set]
"sim.t_final" = 2.0
"sim.t_steady" = 1.0
"controller" = {kind = "pid"}
[variants]
n = 2
seed = 5
"plant.k" = [7.0, 10.0]
[space]
"controller.kp" = {low = 1.0, high = 20.0, log = true}
"controller.ki" = {low = 0, high = 10, step = 2}
"""


def _write(tmp_path, text, name="t.toml"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _rows(folder):
    with open(folder / "trials.csv", encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_linear_loop_optimum_and_best_toml_reproduces(tmp_path, capsys):
    """x0 = 0, d = 0, a linear plant and PID: e scales with the reference amplitude A, so
    rms(A)/A is the same for every trial and the best trial is the smallest A sampled.
    ``spa-mj simulate best.toml`` gives the best trial's value exactly."""
    tune = _write(tmp_path, LINEAR)
    out = tmp_path / "study"
    assert cli.main(["tune", str(tune), "--trials", "6", "--out", str(out), "--executor", "serial"]) == 0
    rows = _rows(out)
    assert [int(r["number"]) for r in rows] == list(range(6))
    amp = [float(r["reference.amplitude"]) for r in rows]
    val = [float(r["value"]) for r in rows]
    assert all(0.2 <= a <= 2.0 for a in amp) and len(set(amp)) == 6
    ratio = [v / a for v, a in zip(val, amp, strict=True)]
    assert max(ratio) - min(ratio) <= 1e-6 * max(ratio)  # linearity, to the solver's tolerance
    best = min(range(6), key=lambda i: val[i])
    assert amp[best] == min(amp)
    text = (out / "best.toml").read_text(encoding="utf-8")
    assert f"best of 6 trials = trial {best}" in text
    assert cli.main(["simulate", str(out / "best.toml"), "--out", str(tmp_path / "sim"), "--no-plots"]) == 0
    import json

    doc = json.loads((tmp_path / "sim" / "metrics.json").read_text(encoding="utf-8"))
    assert doc["rms_error_ss"] == val[best]
    for name in ("history.png", "importance.png", "study.db", "manifest.json"):
        assert (out / name).stat().st_size > 0


@pytest.mark.slow
def test_resume_adds_trials_and_equals_one_invocation(tmp_path, capsys):
    """3 trials then 3 more (workers 1) list the same trials.csv as 6 at once; the second
    invocation adds to the first (its rows unchanged)."""
    tune = _write(tmp_path, PID)
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli.main(["tune", str(tune), "--trials", "3", "--out", str(a), "--executor", "serial"]) == 0
    first = _rows(a)
    assert cli.main(["tune", str(tune), "--trials", "3", "--out", str(a), "--executor", "serial"]) == 0
    assert cli.main(["tune", str(tune), "--trials", "6", "--out", str(b), "--executor", "serial"]) == 0
    ra, rb = _rows(a), _rows(b)
    assert len(ra) == 6 and ra[:3] == first
    assert ra == rb
    for r in ra:  # integer parameter on its grid; the value is the worst of the two variants
        assert int(r["controller.ki"]) in (0, 2, 4, 6, 8, 10)
        if r["status"] == "ok":
            assert float(r["value"]) == max(float(r["rms_error_ss[v0]"]), float(r["rms_error_ss[v1]"]))
        else:
            assert r["value"] == "inf"


@pytest.mark.slow
def test_two_workers_deterministic(tmp_path, capsys):
    """A batch of 2 trials evaluated in 2 processes, told in trial order: the same trials.csv
    twice, and the same as the batches run serially in this process (one BLAS thread per run)."""
    tune = _write(tmp_path, PID)
    for name in ("a", "b"):
        assert cli.main(["tune", str(tune), "--trials", "4", "--out", str(tmp_path / name), "--workers", "2"]) == 0
    assert cli.main(["tune", str(tune), "--trials", "4", "--out", str(tmp_path / "c"), "--workers", "2",
                     "--executor", "serial"]) == 0
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b") == _rows(tmp_path / "c")


def test_failed_trial_scores_inf(tmp_path, capsys):
    """A PID gain that destabilises the loop diverges: the trial is told +inf, never the best."""
    text = LINEAR.replace('"reference.amplitude" = {low = 0.2, high = 2.0}',
                          '"controller.kp" = {choices = [5.0, 1e6]}').replace("seed = 3", "seed = 0")
    tune = _write(tmp_path, text.replace('"sim.x0" = [0.0, 0.0, 0.0, 0.0]', '"sim.divergence_bound" = 100.0'))
    out = tmp_path / "s"
    assert cli.main(["tune", str(tune), "--trials", "6", "--out", str(out), "--executor", "serial"]) == 0
    rows = _rows(out)
    hot = [r for r in rows if float(r["controller.kp"]) == 1e6]
    cold = [r for r in rows if float(r["controller.kp"]) == 5.0]
    assert hot and cold
    assert all(r["value"] == "inf" and r["status"] == "diverged" and ": at t = " in r["error"] for r in hot)
    assert all(math.isfinite(float(r["value"])) for r in cold)
    assert "controller.kp = 5.0" in (out / "best.toml").read_text(encoding="utf-8")


def test_folder_of_another_problem_and_concurrent_writer_refused(tmp_path, capsys):
    from spa_mj.infra.folders import study_folder
    from spa_mj.studies.tune.output import FILES

    tune = _write(tmp_path, LINEAR)
    out = tmp_path / "s"
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial"]) == 0
    other = _write(tmp_path, LINEAR.replace("seed = 3", "seed = 4"), "other.toml")
    capsys.readouterr()
    assert cli.main(["tune", str(other), "--trials", "1", "--out", str(out)]) == 2
    assert "another tuning problem" in capsys.readouterr().err
    with study_folder(out, "tune", FILES):
        assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "being written by another spa-mj process" in err and err.count("\n") == 1
    assert len(_rows(out)) == 1
    sweep_out = tmp_path / "sweep"
    sweep_out.mkdir()
    (sweep_out / "notes.txt").write_text("mine", encoding="utf-8")
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(sweep_out)]) == 2
    assert (sweep_out / "notes.txt").read_text(encoding="utf-8") == "mine"


BAD = [
    ('foo = 1\n', "unknown key 'foo'"),
    ('objective = "rms_error_ss"\n[space]\n', "space must be a non-empty table"),
    ('objective = "rms_error_ss"\n', "space must be a non-empty table"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gamma" = {low = 10.0, high = 10.0}\n',
     "must be less than high"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gamma" = {low = 0.0, high = 10.0, log = true}\n',
     "log scale needs low > 0"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gamma" = {low = 1.0, high = 10.0, lg = true}\n',
     "unknown key 'lg'"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gamma" = {choices = []}\n', "non-empty list"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gama" = {low = 1.0, high = 10.0}\n', "gama"),
    ('objective = "rms_error_ss"\n[space]\n"controller.kp" = {low = 1.0, high = 10.0}\n', "kp"),
    ('objective = "rms_error_ss"\n[space]\n"controller.gamma" = {low = -5.0, high = 10.0}\n', "gamma"),
    ('objective = "rms_errr"\n[space]\n"controller.gamma" = {low = 1.0, high = 10.0}\n', "objective metric"),
    ('objective = {metric = "iae", over = "median"}\n[space]\n"controller.gamma" = {low = 1.0, high = 10.0}\n',
     "objective.over"),
    ('direction = "maximize"\nobjective = "iae"\n[space]\n"controller.gamma" = {low = 1.0, high = 10.0}\n',
     "direction"),
    ('objective = "iae"\n[variants]\nn = 0\n[space]\n"controller.gamma" = {low = 1.0, high = 10.0}\n',
     "variants.n"),
    ('objective = "iae"\n[variants]\nn = 2\n"plant.k" = [5.0, 1.0]\n[space]\n"plant.k" = {low = 1.0, high = 10.0}\n',
     "variants.plant.k"),
    ('objective = "iae"\n[variants]\nn = 2\n"plant.k" = [1.0, 5.0]\n[space]\n"plant.k" = {low = 1.0, high = 10.0}\n',
     "set the same key"),
    ('objective = "iae"\n[space]\n"controller.c[3]" = {low = 1.0, high = 10.0}\n', "no element 3"),
    ('objective = "iae"\n[set]\n"sim.control_mode" = "sampled"\n[space]\n"controller.gamma" = {low = 1.0, high = 2.0}\n',
     "sim.control_mode"),
]


@pytest.mark.parametrize("text,needle", BAD, ids=[n for _, n in BAD])
def test_bad_tuning_files_exit_2_with_one_line(tmp_path, capsys, text, needle):
    tune = _write(tmp_path, text)
    assert cli.main(["tune", str(tune), "--trials", "2", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("argv", [["--trials", "0"], ["--trials", "1001"], ["--trials", "x"], [],
                                  ["--trials", "2", "--scheduler", "tcp://x:1"], ["--trials", "2", "--workers", "0"]])
def test_bad_options_exit_2(tmp_path, capsys, argv):
    tune = _write(tmp_path, LINEAR)
    assert cli.main(["tune", str(tune), "--out", str(tmp_path / "s"), *argv]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert not (tmp_path / "s").exists()


def test_element_parameter_and_runs_cap(tmp_path, capsys):
    """An element key sets one entry of a list key; trials x variants is capped per invocation."""
    from spa_mj.studies.tune import MAX_RUNS
    from spa_mj.studies.tune.spec import load_tuning

    text = ('objective = "iae"\n[set]\n"controller" = {kind = "lqr"}\n[variants]\nn = 20\n"plant.k" = [7.0, 9.0]\n'
            '[space]\n"controller.lqr_q[0]" = {low = 100.0, high = 1e5, log = true}\n')
    spec = load_tuning(_write(tmp_path, text))
    sc = spec.scenario({"controller.lqr_q[0]": 500.0}, spec.variants[3], "x")
    assert list(sc.controller.lqr_q) == [500.0, 1.0, 1.0, 0.001] and sc.plant.k == spec.variants[3]["plant.k"]
    n = MAX_RUNS // 20 + 1
    assert cli.main(["tune", str(tmp_path / "t.toml"), "--trials", str(n), "--out", str(tmp_path / "s")]) == 2
    assert "runs, more than the limit" in capsys.readouterr().err


@pytest.mark.slow
def test_trial_left_running_is_finished_next_time(tmp_path, capsys):
    """A trial asked but never told (an interrupted invocation) is evaluated with its recorded
    values at the start of the next invocation, and counts beside the new ones."""
    from spa_mj.infra.folders import study_folder
    from spa_mj.studies.tune.output import FILES
    from spa_mj.studies.tune.spec import load_tuning
    from spa_mj.studies.tune.study import open_study

    tune = _write(tmp_path, LINEAR)
    spec = load_tuning(tune)
    out = tmp_path / "s"
    with study_folder(out, "tune", FILES) as folder:
        study = open_study(folder / "study.db", spec.identity())
        study.ask({p.name: p.distribution() for p in spec.space})
        study.ask({p.name: p.distribution() for p in spec.space})
        left = [t.params["reference.amplitude"] for t in study.trials]
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial"]) == 0
    rows = _rows(out)
    assert [r["state"] for r in rows] == ["COMPLETE"] * 3
    assert [float(r["reference.amplitude"]) for r in rows[:2]] == left
    assert all(math.isfinite(float(r["value"])) for r in rows)


@pytest.mark.slow
def test_mujoco_variants_threads_and_best_variant_reruns_exactly(tmp_path, capsys):
    """MuJoCo with drive friction and backlash (what only that engine runs), two variants, the
    threads executor: a variant of best.toml simulated alone gives its in-study figure bit for bit."""
    import json

    text = """
seed = 0
objective = {metric = "rms_error_ss", over = "cvar95"}
[set]
"sim.engine" = "mujoco"
"sim.t_final" = 0.5
"sim.t_steady" = 0.25
"controller" = {kind = "lqr"}
[variants]
n = 2
seed = 1
"plant.backlash" = [0.0, 0.004]
"plant.drive_friction" = [0.0, 0.05]
[space]
"controller.lqr_r" = {low = 0.01, high = 10.0, log = true}
"""
    out = tmp_path / "s"
    assert cli.main(["tune", str(_write(tmp_path, text)), "--trials", "2", "--workers", "2", "--executor", "threads",
                     "--out", str(out)]) == 0
    rows = _rows(out)
    best = min(rows, key=lambda r: float(r["value"]))
    vals = [float(best["rms_error_ss[v0]"]), float(best["rms_error_ss[v1]"])]
    assert float(best["value"]) == max(vals)  # CVaR95 of 2 values is the worse one
    from spa_mj.studies.tune.spec import load_tuning

    var = load_tuning(tmp_path / "t.toml").variants[1]
    sets = [x for k, v in var.items() for x in ("--set", f"{k}={v!r}")]
    assert cli.main(["simulate", str(out / "best.toml"), *sets, "--out", str(tmp_path / "v1"), "--no-plots"]) == 0
    doc = json.loads((tmp_path / "v1" / "metrics.json").read_text(encoding="utf-8"))
    assert doc["rms_error_ss"] == vals[1] and doc["engine"] == "mujoco"
