"""Fault tolerance of studies: kills at any moment, damaged files, foreign folders, bad names.

The harness kills real ``spa-mj`` processes with SIGKILL (the main process
alone, or its whole process group) at chosen moments of a sweep or a tuning
study, damages point files on disk, and checks that the next invocation
resumes, reruns what is damaged, and leaves nothing behind. The end-to-end
kills take seconds and are marked slow.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from spa_mj import cli
from tests.conftest import REPO

SHORT = '[set]\n"sim.t_final" = 0.5\n"sim.t_steady" = 0.25\n'
TWENTY = '[set]\n"sim.t_final" = 20.0\n"sim.t_steady" = 10.0\n"controller.rbf.input_scale" = "auto"\n'
"""The paper's run 1 (engaged preset, which tracks): 20 s runs, for kills during a running study."""
QUIET = {"quiet": True}

TUNE = """
seed = 3
objective = "rms_error_ss"
[set]
"sim.t_final" = 0.5
"sim.t_steady" = 0.25
"sim.x0" = [0.0, 0.0, 0.0, 0.0]
"disturbance.kind" = "none"
"controller" = {kind = "pid", kp = 5.0, ki = 1.0}
[space]
"reference.amplitude" = {low = 0.2, high = 2.0}
"""


TUNE_2S = TUNE.replace('"sim.t_final" = 0.5', '"sim.t_final" = 2.0')
"""The tuning problem with 2 s runs, for the kills that need a study still running."""


def _write(folder: Path, body: str, name: str = "sw.toml") -> Path:
    p = folder / name
    p.write_text(body, encoding="utf-8")
    return p


def _env(**extra) -> dict:
    return {**os.environ, "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg", **extra}


def _spawn(args: list[str], cwd: Path, **env) -> subprocess.Popen:
    """``spa-mj ARGS`` in a new session (its process group is its pid)."""
    return subprocess.Popen([sys.executable, "-m", "spa_mj.cli", *args], cwd=cwd, env=_env(**env),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for(cond, proc: subprocess.Popen | None, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert proc is None or proc.poll() is None, (proc.returncode, proc.stderr.read().decode()[-2000:])
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _reap(proc: subprocess.Popen, others=()) -> None:
    """Kill what the test started and is still alive (its group, and the recorded workers)."""
    for pid in [proc.pid, *others]:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    proc.wait(timeout=60)
    if proc.stderr is not None:
        proc.stderr.close()


def _done_points(out: Path) -> list[str]:
    runs = out / "runs"
    return [q.name for q in runs.iterdir() if not q.name.startswith(".")] if runs.is_dir() else []


def _dot_files(*folders: Path) -> list[str]:
    return [q.name for d in folders if d.is_dir() for q in d.iterdir() if q.name.startswith(".")]


def _claimable_within(target: Path, seconds: float) -> float:
    """Seconds until the claim on ``target`` is free (raises when not within ``seconds``)."""
    from spa_mj.infra.folders import _try_claim

    t0 = time.monotonic()
    while True:
        claim = _try_claim(target)
        if claim is not None:
            claim.release()
            return time.monotonic() - t0
        assert time.monotonic() - t0 < seconds, f"{target} still claimed {seconds} s after the kill"
        time.sleep(0.05)


def _rows(folder: Path) -> list[dict]:
    with open(folder / "trials.csv", encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def _rewrite_manifest(folder: Path, keep) -> None:
    """The manifest as an invocation killed earlier would have left it: only ``keep`` listed."""
    man = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    man["files"] = [f for f in man["files"] if f in keep]
    (folder / "manifest.json").write_text(json.dumps(man), encoding="utf-8")


def _kill_the_parent_alone(argv, tmp_path, out) -> None:
    """Start ``spa-mj ARGV``; once two workers run and a point is done, kill -9 the main process alone:
    its workers must exit and the study's claim be free within 10 s."""
    import psutil

    p = _spawn(argv, tmp_path)
    workers = []
    try:
        _wait_for(lambda: len(psutil.Process(p.pid).children()) >= 2 and _done_points(out), p)
        workers = [c.pid for c in psutil.Process(p.pid).children(recursive=True)]
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
        took = _claimable_within(out, 10.0)
        _gone, alive = psutil.wait_procs([psutil.Process(w) for w in workers if psutil.pid_exists(w)], timeout=10)
        assert not alive, f"workers still alive after their parent died: {alive}"
    finally:
        _reap(p, workers)
    assert took < 10.0


# ------------------------------------------------- 1. the lock dies with its process


@pytest.mark.slow
@pytest.mark.parametrize("executor", ["process", "threads"])
def test_kill_9_of_the_main_process_alone_frees_the_study_within_10_s(tmp_path, executor):
    """kill -9 of the sweep's main process only (its pool workers are not signalled):
    the workers exit, the claim is free within 10 s and the resume completes the study.
    (Analytic points run in worker processes under ``threads`` too.)"""

    f = _write(tmp_path, TWENTY + '[grid]\n"plant.k" = [7.0, 7.5, 8.0, 8.5, 9.0, 9.5, 10.0, 10.5]\n')
    out = tmp_path / "S"
    _kill_the_parent_alone(["sweep", str(f), "--workers", "2", "--executor", executor, "--out", str(out), "--quiet"],
                           tmp_path, out)
    from spa_mj.studies.sweep import run_sweep

    rows = run_sweep(f, out, workers=2, executor=executor, **QUIET)
    assert [r["status"] for r in rows] == ["ok"] * 8 and any(r.get("resumed") for r in rows)
    assert _dot_files(tmp_path, out, out / "runs") == []


@pytest.mark.slow
def test_kill_9_of_tune_main_process_alone_frees_the_study_within_10_s(tmp_path):

    tune = _write(tmp_path, TUNE_2S, "t.toml")
    out = tmp_path / "T"
    _kill_the_parent_alone(["tune", str(tune), "--trials", "40", "--workers", "2", "--executor", "process", "--out",
                            str(out), "--quiet"], tmp_path, out)
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    rows = _rows(out)
    assert rows and all(r["state"] == "COMPLETE" for r in rows)


@pytest.mark.slow
def test_kill_9_of_the_process_group_resumes_and_cleans_up(tmp_path):
    f = _write(tmp_path, TWENTY + '[grid]\n"plant.k" = [7.0, 8.0, 9.0, 10.0, 11.0]\n')
    out = tmp_path / "S"
    p = _spawn(["sweep", str(f), "--workers", "2", "--out", str(out), "--quiet"], tmp_path)
    try:
        _wait_for(lambda: _done_points(out), p)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        _reap(p)
    done = _done_points(out)
    assert cli.main(["sweep", str(f), "--workers", "2", "--out", str(out), "--quiet"]) == 0
    rows = json.loads((out / "summary.json").read_text(encoding="utf-8"))["points"]
    assert [r["status"] for r in rows] == ["ok"] * 5
    assert sum(bool(r.get("resumed")) for r in rows) == len(done)
    assert _dot_files(tmp_path, out, out / "runs") == []


# --------------------------------------------- 2. the summary written, the manifest not yet


@pytest.mark.slow
def test_a_study_killed_after_its_summary_but_before_its_manifest_resumes(tmp_path):
    from spa_mj.studies.sweep import run_sweep

    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    out = tmp_path / "S"
    run_sweep(f, out, executor="serial", plots=True, **QUIET)
    assert (out / "study_rms_error_ss.png").is_file()
    _rewrite_manifest(out, keep=())  # what a kill between the summaries and the manifest update left
    rows = run_sweep(f, out, executor="serial", **QUIET)
    assert all(r["resumed"] for r in rows)


def test_the_manifest_lists_the_summary_as_soon_as_it_is_written(tmp_path, monkeypatch):
    """When the study figures start, the summaries are already in the manifest."""
    import spa_mj.studies.studyplots as studyplots
    from spa_mj.infra.folders import read_manifest
    from spa_mj.studies.sweep import run_sweep

    seen = []
    real = studyplots.write_study_figures

    def spy(study, *a, **k):
        seen.append(sorted(read_manifest(study)["files"]))
        return real(study, *a, **k)

    monkeypatch.setattr(studyplots, "write_study_figures", spy)
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n')
    run_sweep(f, tmp_path / "S", executor="serial", plots=True, **QUIET)
    assert seen and {"summary.json", "summary.csv"} <= set(seen[0])
    assert "study_rms_error_ss.png" in read_manifest(tmp_path / "S")["files"]


@pytest.mark.slow
def test_kill_9_during_summary_and_figure_writing_resumes(tmp_path):
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n"plant.Jl" = [0.3, 0.4]\n')
    out = tmp_path / "S"
    p = _spawn(["sweep", str(f), "--executor", "serial", "--out", str(out), "--plots", "--quiet"], tmp_path)
    try:
        _wait_for(lambda: (out / "summary.json").is_file(), p)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        _reap(p)
    assert not (out / "study_rms_error_ss.png").exists()  # killed before the figures were in place
    assert cli.main(["sweep", str(f), "--executor", "serial", "--out", str(out), "--plots", "--quiet"]) == 0
    rows = json.loads((out / "summary.json").read_text(encoding="utf-8"))["points"]
    assert len(rows) == 6 and all(r["resumed"] for r in rows)
    assert (out / "study_rms_error_ss.png").is_file()
    assert _dot_files(tmp_path, out, out / "runs") == []


# --------------------------------------------------- 3. tune killed in its first invocation


@pytest.mark.slow
def test_tune_resumes_a_first_invocation_killed_before_its_manifest_and_with_a_journal(tmp_path):
    tune = _write(tmp_path, TUNE, "t.toml")
    out = tmp_path / "T"
    args = ["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial", "--quiet"]
    assert cli.main(args) == 0
    _rewrite_manifest(out, keep=())  # the manifest as the first invocation wrote it on entering
    (out / "study.db-journal").write_bytes(b"")  # SQLite's journal, left by a kill during a write
    assert cli.main(args) == 0
    assert [r["state"] for r in _rows(out)] == ["COMPLETE"] * 2


def test_tune_resumes_a_database_killed_before_its_study_was_created(tmp_path):
    """A kill between SQLite creating study.db's tables and Optuna adding the study."""
    import optuna

    tune = _write(tmp_path, TUNE, "t.toml")
    out = tmp_path / "T"
    out.mkdir()
    (out / "manifest.json").write_text(json.dumps({"written_by": "spa-mj", "kind": "tune", "files": []}),
                                       encoding="utf-8")
    (out / "runs").mkdir()
    optuna.storages.RDBStorage(f"sqlite:///{out / 'study.db'}")
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    assert [r["state"] for r in _rows(out)] == ["COMPLETE"]


@pytest.mark.slow
@pytest.mark.parametrize("moment", ["db", "first run", "first trial"])
def test_kill_9_of_tune_in_its_first_invocation_resumes(tmp_path, moment):
    tune = _write(tmp_path, TUNE_2S, "t.toml")
    out = tmp_path / "T"
    p = _spawn(["tune", str(tune), "--trials", "6", "--executor", "serial", "--out", str(out), "--quiet"], tmp_path)
    when = {"db": lambda: (out / "study.db").is_file(),
            "first run": lambda: bool(_done_points(out)),
            "first trial": lambda: len(_done_points(out)) >= 2}[moment]
    try:
        _wait_for(when, p)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        _reap(p)
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    rows = _rows(out)
    assert rows and all(r["state"] == "COMPLETE" for r in rows)
    assert _dot_files(tmp_path, out, out / "runs") == []


# ------------------------------------------------------ 4. damaged points are rerun


def test_a_truncated_or_altered_point_file_is_rerun_on_resume(tmp_path):
    from spa_mj.infra.durable import file_record
    from spa_mj.infra.folders import read_manifest
    from spa_mj.studies.sweep import run_sweep

    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [7.0, 8.0, 9.0]\n')
    out = tmp_path / "S"
    rows = run_sweep(f, out, executor="serial", **QUIET)
    folders = [out / r["folder"] for r in rows]
    man = read_manifest(folders[0])
    assert set(man["records"]) == set(man["files"])
    for rel, rec in man["records"].items():  # the records are the files' sizes and hashes
        assert file_record(folders[0] / rel) == rec
    size = (folders[0] / "trajectory.npz").stat().st_size
    os.truncate(folders[0] / "trajectory.npz", 0)
    data = bytearray((folders[1] / "metrics.json").read_bytes())
    data[-2] = ord(" ") if data[-2] != ord(" ") else ord("\t")  # same size, other bytes
    (folders[1] / "metrics.json").write_bytes(bytes(data))
    again = run_sweep(f, out, executor="serial", **QUIET)
    assert [bool(r.get("resumed")) for r in again] == [False, False, True]
    assert (folders[0] / "trajectory.npz").stat().st_size == size
    assert [r["rms_error_ss"] for r in again] == [r["rms_error_ss"] for r in rows]


def test_points_and_study_files_are_fsynced_before_they_are_published(tmp_path, monkeypatch):
    """Every file of a point folder and the folder itself are fsynced before the rename
    that publishes it; the summaries are fsynced before their rename, and their folder after."""
    from spa_mj.studies.sweep import run_sweep

    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        return real(fd)

    renames = []
    real_rename, real_replace = os.rename, os.replace

    def rename(a, b, *args, **kw):
        renames.append((os.fspath(a), len(synced)))
        return real_rename(a, b, *args, **kw)

    def replace(a, b, *args, **kw):
        renames.append((os.fspath(a), len(synced)))
        return real_replace(a, b, *args, **kw)

    monkeypatch.setattr(os, "fsync", spy)
    monkeypatch.setattr(os, "rename", rename)
    monkeypatch.setattr(os, "replace", replace)
    f = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0]\n')
    out = tmp_path / "S"
    rows = run_sweep(f, out, executor="serial", **QUIET)
    pid = rows[0]["folder"][5:]
    tmp_name, n = next((a, n) for a, n in renames if Path(a).name.startswith(f".{pid}.spa-mj-tmp-"))
    before = synced[:n]
    for name in ("metrics.json", "trajectory.npz", "scenario.toml", "manifest.json"):
        assert os.path.join(tmp_name, name) in before, name
    assert tmp_name in before
    summary_tmp, m = next((a, m) for a, m in renames if Path(a).name.startswith(".summary.json.spa-mj-tmp-"))
    assert summary_tmp in synced[:m] and str(out.resolve()) in synced[m:]


# ---------------------------------------- 5. temporary folders outside the study


def test_a_killed_dask_workers_temporary_folder_is_removed_by_the_next_point(tmp_path, monkeypatch):
    """A dask task killed mid-point leaves its private folder in the temporary folder; the
    next point on that machine removes it (its owner is gone), not one of a living process."""
    from spa_mj import __version__
    from spa_mj.infra.durable import private_tempdir
    from spa_mj.scenario import load_scenario
    from spa_mj.studies.executors import _dask_point

    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    code = ("import sys; from spa_mj.studies.executors import _dask_point; from spa_mj.scenario import load_scenario;"
            "_dask_point(load_scenario(None, ['sim.t_final=400']), False, sys.argv[1])")
    p = subprocess.Popen([sys.executable, "-c", code, __version__], cwd=tmp_path, env=_env(TMPDIR=str(tmpdir)),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        _wait_for(lambda: any(q.name.startswith("spa-mj-point-") for q in tmpdir.iterdir()), p)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        _reap(p)
    stale = [q for q in tmpdir.iterdir() if q.name.startswith("spa-mj-point-")]
    assert len(stale) == 1
    monkeypatch.setattr(tempfile, "tempdir", str(tmpdir))
    with private_tempdir("spa-mj-margin-") as mine:
        res = _dask_point(load_scenario(None, ["sim.t_final=0.2", "sim.t_steady=0.1"]), False, __version__)
        assert "doc" in res
        assert list(tmpdir.iterdir()) == [mine]  # the stale one removed, the living one kept
    assert list(tmpdir.iterdir()) == []


@pytest.mark.slow
def test_a_killed_margin_without_out_leaves_nothing_after_the_next_run(tmp_path, monkeypatch, capsys):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    args = ["margin", "--key", "plant.backlash", "--limit", "1", "--range", "0,0.02", "--json", "--quiet"]
    p = _spawn(args, tmp_path, TMPDIR=str(tmpdir))
    try:
        _wait_for(lambda: any(q.name.startswith("spa-mj-margin-") and (q / "runs").is_dir() for q in tmpdir.iterdir()),
                  p)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        _reap(p)
    assert [q.name[:14] for q in tmpdir.iterdir()] == ["spa-mj-margin-"]
    monkeypatch.setattr(tempfile, "tempdir", str(tmpdir))
    assert cli.main([*args, "--set", "sim.t_final=0.4", "--set", "sim.t_steady=0.2", "--coarse", "3",
                     "--tol", "0.01"]) == 0
    assert list(tmpdir.iterdir()) == []


# ------------------------------------------------------------ 6. --out names


@pytest.mark.parametrize("out", ["", "a\nb", "res\x1bults", "x\x7f"])
@pytest.mark.parametrize("command", ["simulate", "sweep", "reproduce", "tune", "linearize", "margin"])
def test_an_empty_out_or_control_characters_are_refused(tmp_path, capsys, command, out):
    sweep = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0]\n')
    tune = _write(tmp_path, TUNE, "t.toml")
    argv = {"simulate": ["simulate", "--set", "sim.t_final=0.2", "--set", "sim.t_steady=0.1"],
            "sweep": ["sweep", str(sweep)], "reproduce": ["reproduce", "--quick"],
            "tune": ["tune", str(tune), "--trials", "1"], "linearize": ["linearize"],
            "margin": ["margin", "--key", "plant.backlash", "--limit", "1", "--range", "0,0.02"]}[command]
    before = sorted(os.listdir("."))
    assert cli.main([*argv, "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--out" in err and "Traceback" not in err, err
    assert sorted(os.listdir(".")) == before


def test_folder_api_refuses_an_empty_name(tmp_path):
    from spa_mj.infra.folders import OutFolderError, atomic_folder, study_folder

    for ctx in (lambda: atomic_folder("", "run"), lambda: study_folder(""), lambda: atomic_folder("a\tb", "run")):
        with pytest.raises(OutFolderError):
            with ctx():
                pass


# ------------------------------------------------------ 7. finishing stale trials only


@pytest.mark.slow
def test_tune_trials_0_finishes_the_stale_trials_only(tmp_path, capsys):
    from spa_mj.infra.folders import study_folder
    from spa_mj.studies.tune.output import FILES
    from spa_mj.studies.tune.spec import load_tuning
    from spa_mj.studies.tune.study import open_study

    tune = _write(tmp_path, TUNE, "t.toml")
    out = tmp_path / "T"
    assert cli.main(["tune", str(tune), "--trials", "1", "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    spec = load_tuning(tune)
    with study_folder(out, "tune", FILES) as folder:  # a kill left the last trial RUNNING
        study = open_study(folder / "study.db", spec.identity())
        left = study.ask({p.name: p.distribution() for p in spec.space}).params["reference.amplitude"]
    assert cli.main(["tune", str(tune), "--trials", "0", "--out", str(out), "--executor", "serial", "--quiet"]) == 0
    rows = _rows(out)
    assert [r["state"] for r in rows] == ["COMPLETE"] * 2 and float(rows[1]["reference.amplitude"]) == left
    assert cli.main(["tune", str(tune), "--trials", "0", "--out", str(out), "--quiet"]) == 0  # nothing stale
    assert len(_rows(out)) == 2
    capsys.readouterr()
    assert cli.main(["tune", str(tune), "--trials", "0", "--out", str(tmp_path / "new")]) == 2
    assert "--trials 0" in capsys.readouterr().err and not (tmp_path / "new").exists()


# ------------------------------------------------------ 8. another study's folder


def test_a_sweep_into_another_studys_folder_is_refused(tmp_path, capsys):
    from spa_mj.studies.sweep import run_sweep

    first = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0]\n', "first.toml")
    out = tmp_path / "X"
    run_sweep(first, out, executor="serial", **QUIET)
    summary = (out / "summary.json").read_bytes()
    capsys.readouterr()
    other = REPO / "experiments" / "robustness" / "backlash_friction.toml"
    assert cli.main(["sweep", str(other), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "another study" in err and "first.toml" in err, err
    assert (out / "summary.json").read_bytes() == summary
    second = _write(tmp_path, SHORT + '[grid]\n"plant.Jl" = [0.3]\n', "second.toml")
    assert cli.main(["sweep", str(second), "--out", str(out), "--quiet"]) == 2
    assert "first.toml" in capsys.readouterr().err
    extended = _write(tmp_path, SHORT + '[grid]\n"plant.k" = [8.0, 9.0, 10.0]\n', "renamed.toml")
    rows = run_sweep(extended, out, executor="serial", **QUIET)  # the same study, extended: resumed
    assert [bool(r.get("resumed")) for r in rows] == [True, True, False]


# ------------------------------------------------------ 9. reproduce's default folder


def test_reproduce_default_folder_names_the_engine(monkeypatch, capsys):
    import spa_mj.paper.reproduce as rp

    seen = []
    monkeypatch.setattr(rp, "reproduce", lambda out, **kw: seen.append((Path(out), kw["engine"])) or [])
    assert cli.main(["reproduce", "--engine", "mujoco"]) == 0
    assert cli.main(["reproduce"]) == 0
    assert seen == [(Path("results/reproduce-mujoco"), "mujoco"), (Path("results/reproduce-analytic"), "analytic")]
    assert "results/reproduce-mujoco/report.md" in capsys.readouterr().out


# ------------------------------------------------------ 10. lines under the bar


class _Tty:
    """A terminal-like text stream that records what is written."""

    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s
        return len(s)

    def flush(self):
        pass

    def isatty(self):
        return True


def _glued(text: str, word: str) -> bool:
    """Whether a line starting with ``word`` was written onto other text (no line start before it)."""
    i = text.find(word)
    while i != -1:
        if i > 0 and text[i - 1] not in "\r\n":
            return True
        i = text.find(word, i + 1)
    return False


def test_tune_trial_lines_go_through_the_progress_writer(tmp_path, monkeypatch, capsys):
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    tune = _write(tmp_path, TUNE, "t.toml")
    assert cli.main(["tune", str(tune), "--trials", "2", "--out", str(tmp_path / "T"), "--executor", "serial"]) == 0
    out = capsys.readouterr().out
    assert "trial    0:" not in out and "trial    1:" not in out and "study " in out
    assert tty.text.count("trial    0:") == 1 and tty.text.count("trial    1:") == 1
    assert not _glued(tty.text, "trial ")


def test_reproduce_run_lines_go_through_the_progress_writer(tmp_path, monkeypatch, capsys):
    from spa_mj.paper import reproduce as rp

    monkeypatch.setattr(rp, "RUNS", (rp.RUNS[2],))  # run1_engaged
    tty = _Tty()
    monkeypatch.setattr(sys, "stderr", tty)
    cli.main(["reproduce", "--quick", "--no-plots", "--out", str(tmp_path / "R")])
    out = capsys.readouterr().out
    assert "run1_engaged" not in out and "report " in out
    assert tty.text.count("run1_engaged ") == 1 and not _glued(tty.text, "run1_engaged ")


def test_a_terminal_of_zero_columns_gets_plain_lines():
    import fcntl
    import pty
    import struct
    import termios

    from spa_mj.infra.progress import Progress

    master, slave = pty.openpty()
    chunks = []
    try:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 0, 0, 0))
        with open(slave, "w") as stream:  # closes the slave: the master then reads to the end
            assert stream.isatty()
            with Progress(2, "sweep", stream=stream) as bar:
                bar.update("ok")
                assert bar._bar is None
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the slave is closed and everything was read
                break
            if not chunk:
                break
            chunks.append(chunk)
    finally:
        os.close(master)
    text = b"".join(chunks).decode()
    assert "sweep: 1/2 (ok 1" in text and "sweep: finished, 1/2 points" in text


# ------------------------------------------------------ 11. bad-input residue


def test_a_tiny_atol_is_refused_by_range(capsys):
    assert cli.main(["simulate", "--set", "sim.atol=1e-300", "--set", "sim.t_final=0.5", "--set",
                     "sim.t_steady=0.1", "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "sim.atol" in err and err.count("\n") == 1
    assert not os.path.exists("results")


def test_a_sweep_file_given_as_a_scenario_names_the_command(tmp_path, capsys):
    f = _write(tmp_path, 'base = "x.toml"\n[grid]\n"plant.k" = [8.0]\n')
    assert cli.main(["simulate", str(f)]) == 2
    err = capsys.readouterr().err
    assert "sweep file" in err and "spa-mj sweep" in err and err.count("\n") == 1


def test_a_missing_relative_base_names_the_sweep_file(tmp_path, capsys):
    f = _write(tmp_path, 'base = "nowhere.toml"\n[grid]\n"plant.k" = [8.0]\n', "study.toml")
    assert cli.main(["sweep", str(f), "--out", str(tmp_path / "S")]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "nowhere.toml" in err and err.count("\n") == 1
    assert not (tmp_path / "S").exists()


# ------------------------------------------------------ 12. the licence in the wheel


def test_the_licence_is_mit():
    text = (REPO / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License") and "WITHOUT WARRANTY OF ANY KIND" in text


@pytest.mark.slow
def test_the_built_wheel_carries_the_licence(tmp_path):
    import shutil
    import zipfile

    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True,
                           text=True, check=True).stdout.split("\n")
    src = tmp_path / "src"
    for rel in filter(None, files):
        if (REPO / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / rel, src / rel)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--wheel-dir",
                        str(tmp_path / "dist"), str(src)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    wheel = next((tmp_path / "dist").glob("spa_mj-*.whl"))
    with zipfile.ZipFile(wheel) as z:
        names = [n for n in z.namelist() if n.endswith("/LICENSE") and ".dist-info/" in n]
        assert names and z.read(names[0]).decode().startswith("MIT License")
