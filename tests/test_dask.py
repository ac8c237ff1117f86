"""``spa-mj sweep --executor dask``: a real scheduler and two workers on 127.0.0.1.

The cluster is started with the ``dask`` command line exactly as docs/studies.md
tells a user to (``dask scheduler`` + ``dask worker``, one thread per worker),
stopped by the pids of its process groups at the end; every wait is bounded.
The points are short (MuJoCo 0.05 s of simulated time; analytic 0.05 s, or 1 s
where a worker must be caught mid-point). MuJoCo runs on its Python callbacks
here: the native ones would be compiled again in every fresh worker process
(seconds each), and the executors, not the callbacks, are under test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import untimed

from spa_mj import cli
from spa_mj.studies.sweep import run_sweep

pytest.importorskip("distributed")

REPO = Path(__file__).resolve().parents[1]
START_TIMEOUT = 60.0  # s, for the scheduler file and the two workers to appear
STUDY = """[set]
"sim.max_tracking_error" = 0
"sim.t_final" = {t_final}
"sim.t_steady" = {t_steady}
"sim.callbacks" = "python"
[grid]
"sim.engine" = {engines}
"plant.k" = [8.0, 10.0]
"""
STUDY_DEFAULTS = {"t_final": 0.05, "t_steady": 0.02, "engines": '["analytic", "mujoco"]'}


def _dask_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dask"]


def _env(tmpdir: Path) -> dict:
    return {**os.environ, "MPLBACKEND": "Agg", "TMPDIR": str(tmpdir), "PYTHONPATH": str(REPO)}


def _stop(procs: list[subprocess.Popen]) -> None:
    """SIGKILL every process group we started (scheduler, each worker's nanny and worker)."""
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass


def _wait(cond, what: str, timeout: float = START_TIMEOUT, procs=()):
    deadline = time.monotonic() + timeout
    while True:
        value = cond()
        if value:
            return value
        for p in procs:
            assert p.poll() is None, f"{what}: a dask process exited with {p.returncode}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker --nthreads 1`` on 127.0.0.1: yields
    ``(address, tmpdir)``, ``tmpdir`` being the workers' TMPDIR."""
    from distributed import Client

    base = tmp_path_factory.mktemp("dask")
    tmpdir = base / "worker-tmp"
    tmpdir.mkdir()
    sched_file = base / "scheduler.json"
    env = _env(tmpdir)
    procs = []
    try:
        procs.append(subprocess.Popen(
            [*_dask_cmd(), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], cwd=base, env=env, start_new_session=True,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait(sched_file.exists, "the scheduler file", procs=procs)
        address = _wait(lambda: _address(sched_file), "the scheduler address", procs=procs)
        for i in range(2):
            procs.append(subprocess.Popen(
                [*_dask_cmd(), "worker", "--scheduler-file", str(sched_file), "--nthreads", "1", "--host",
                 "127.0.0.1", "--no-dashboard", "--local-directory", str(base / f"w{i}"), "--death-timeout", "60"],
                cwd=base, env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        with Client(address, timeout="20s", set_as_default=False) as c:
            c.wait_for_workers(2, timeout=START_TIMEOUT)
        yield address, tmpdir
    finally:
        _stop(procs)


def _address(sched_file: Path) -> str | None:
    try:
        return json.loads(sched_file.read_text(encoding="utf-8"))["address"]
    except (OSError, ValueError, KeyError):
        return None


def _study(tmp_path: Path, **kw) -> Path:
    f = tmp_path / "study.toml"
    f.write_text(STUDY.format(**{**STUDY_DEFAULTS, **kw}), encoding="utf-8")
    return f


def _rows(out: Path) -> list[dict]:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))["points"]


def _untimed(doc: dict) -> dict:
    """``doc`` without its clock readings (``wall_time_s``, ``setup_time_s``, ...) and
    the ``resumed`` mark."""
    return {k: v for k, v in untimed(doc).items() if k != "resumed"}


def _same_points(a: Path, b: Path) -> None:
    """Two study folders hold the same points: rows equal but for the wall time, every
    point's metrics.json likewise and every trajectory array bit-identical."""
    ra, rb = _rows(a), _rows(b)
    assert len(ra) == len(rb) > 0
    for x, y in zip(ra, rb, strict=True):
        assert x["status"] == y["status"] == "ok", (x, y)
        assert _untimed(x) == _untimed(y)
        ma, mb = (json.loads((d / x["folder"] / "metrics.json").read_text(encoding="utf-8")) for d in (a, b))
        assert _untimed(ma) == _untimed(mb) and len(_untimed(ma)) > 10
        with np.load(a / x["folder"] / "trajectory.npz") as ta, np.load(b / x["folder"] / "trajectory.npz") as tb:
            assert ta.files == tb.files
            for k in ta.files:
                assert np.array_equal(ta[k], tb[k], equal_nan=True), k
    assert ra[0]["iae"] != ra[1]["iae"]  # the points differ: the comparison can fail


def _no_temporaries(*folders: Path) -> None:
    left = [q.name for d in folders for q in d.iterdir() if q.name.startswith(".")]
    assert left == [], left


def test_dask_cluster_gives_the_process_executors_numbers(dask_cluster, tmp_path):
    """Analytic and MuJoCo points on an existing cluster (--scheduler): the client writes
    every folder, with the same metrics and trajectories as --executor process."""
    address, _tmpdir = dask_cluster
    f = _study(tmp_path)
    lines = []
    run_sweep(f, tmp_path / "d", executor="dask", scheduler=address, progress=lines.append)
    assert lines == ["sweep: 4 points (4 distinct), 0 already done, 4 to run (dask executor)",
                     f"sweep: dask scheduler {address}: 2 workers, 2 threads"]
    lines.clear()
    assert cli.main(["sweep", str(f), "--executor", "process", "--workers", "2", "--out", str(tmp_path / "p"),
                     "--quiet"]) == 0
    _same_points(tmp_path / "d", tmp_path / "p")
    assert {r["sim.engine"] for r in _rows(tmp_path / "d")} == {"analytic", "mujoco"}
    run_sweep(f, tmp_path / "d", executor="dask", scheduler=address, progress=lines.append)  # all resumed
    assert lines == ["sweep: 4 points (4 distinct), 4 already done, 0 to run (dask executor)"]
    _no_temporaries(tmp_path / "d", tmp_path / "d" / "runs")
    for r in _rows(tmp_path / "d"):
        man = json.loads((tmp_path / "d" / r["folder"] / "manifest.json").read_text(encoding="utf-8"))
        assert man["kind"] == "run" and "metrics.json" in man["files"]


@pytest.mark.slow
def test_a_killed_worker_has_its_point_run_again(dask_cluster, tmp_path):
    """kill -9 of the worker process running a point: the scheduler hands the point to
    a worker again, the study completes with the same numbers as the process executor."""
    from distributed import Client

    address, tmpdir = dask_cluster
    f = _study(tmp_path, t_final=1.0, t_steady=0.5, engines='["analytic"]')
    cmd = [sys.executable, "-m", "spa_mj.cli", "sweep", str(f), "--executor", "dask", "--scheduler", address,
           "--out", str(tmp_path / "d"), "--quiet"]
    before = set(os.listdir(tmpdir))
    with Client(address, timeout="20s", set_as_default=False) as c:
        sweep = subprocess.Popen(cmd, cwd=tmp_path, env=_env(tmp_path), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE)
        try:
            # a point is running when its worker's private temporary folder exists
            _wait(lambda: [n for n in os.listdir(tmpdir) if n.startswith("spa-mj-point-") and n not in before],
                  "a point to start", timeout=60, procs=[sweep])
            busy = _wait(lambda: [w for w, keys in c.processing().items() if keys], "a busy worker", timeout=20)
            pid = c.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            out, err = sweep.communicate(timeout=120)
        finally:
            if sweep.poll() is None:
                sweep.kill()
                sweep.wait()
        c.wait_for_workers(2, timeout=START_TIMEOUT)  # the nanny restarted it
    assert sweep.returncode == 0, err.decode()
    assert cli.main(["sweep", str(f), "--executor", "process", "--workers", "2", "--out", str(tmp_path / "p"),
                     "--quiet"]) == 0
    _same_points(tmp_path / "d", tmp_path / "p")
    _no_temporaries(tmp_path / "d", tmp_path / "d" / "runs")
    # the killed worker's private folder was removed by the next point on this machine
    assert [n for n in os.listdir(tmpdir) if n.startswith("spa-mj-point-")] == []


@pytest.mark.slow
def test_local_cluster_and_a_point_whose_worker_dies_for_good(tmp_path, monkeypatch):
    """Without --scheduler a LocalCluster of --workers processes runs the points; with
    no retry allowed, a point whose worker is killed is recorded as failed (its folder
    absent, never half-written), and the next invocation runs just that point."""
    f = _study(tmp_path, t_final=1.0, t_steady=0.5, engines='["analytic"]')
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir()
    env = {**_env(tmpdir), "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "spa_mj.cli", "sweep", str(f), "--executor", "dask", "--workers", "2",
           "--out", str(out)]
    sweep = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             start_new_session=True)
    try:
        _wait(lambda: [n for n in os.listdir(tmpdir) if n.startswith("spa-mj-point-")], "a point to start",
              timeout=60, procs=[sweep])
        workers = _wait(lambda: _spawned_children(sweep.pid), "the worker processes", timeout=20)
        os.kill(workers[0], signal.SIGKILL)
        stdout, err = sweep.communicate(timeout=120)
    finally:
        if sweep.poll() is None:
            os.killpg(sweep.pid, signal.SIGKILL)
            sweep.wait()
    assert sweep.returncode == 1, err.decode()
    rows = _rows(out)
    status = sorted(r["status"] for r in rows)
    assert status == ["failed", "ok"], rows
    dead = next(r for r in rows if r["status"] == "failed")
    assert "KilledWorker" in dead["error"] and not (out / dead["folder"]).exists()
    assert "failed" in stdout.decode()
    assert "sweep: finished, 2/2 points (ok 1, lost_track 0, diverged 0, unresolved 0, failed 1, resumed 0)" in err.decode()
    _no_temporaries(out, out / "runs")
    again = run_sweep(f, out, executor="dask", workers=1, quiet=True)
    assert [bool(r.get("resumed")) for r in again] == [r["status"] == "ok" for r in rows]
    assert all(r["status"] == "ok" for r in again)
    run_sweep(f, tmp_path / "p", executor="serial", quiet=True)
    _same_points(out, tmp_path / "p")


def _spawned_children(pid: int) -> list[int]:
    """Pids of the multiprocessing-spawned children of ``pid`` (a LocalCluster's workers)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text(encoding="utf-8")
            cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and b"spawn_main" in cmdline:
            found.append(int(entry))
    return sorted(found)


@pytest.mark.parametrize("args,word", [
    (["--executor", "dask", "--scheduler", "not-an-address"], "tcp://HOST:PORT"),
    (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:99999"], "port"),
    (["--executor", "process", "--scheduler", "tcp://127.0.0.1:8786"], "--executor dask"),
    (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1"], "cannot reach the dask scheduler"),
])
def test_bad_scheduler_exits_2_before_anything(tmp_path, capsys, monkeypatch, args, word):
    import spa_mj.studies.executors as executors

    monkeypatch.setattr(executors, "DASK_CONNECT_TIMEOUT", "1s")
    f = _study(tmp_path)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(f), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and word in err[0] and len(err[0]) < 400, err
    assert not out.exists()


def test_a_dask_task_runs_one_point_at_a_time_per_process(monkeypatch, tmp_path):
    """Two tasks on two threads of one worker process: the runs never overlap (MuJoCo's
    hooks are process-global), and each returns its folder's files."""
    import threading

    import spa_mj.studies.executors as executors
    from spa_mj import __version__

    active, peak = [0], [0]
    lock = threading.Lock()

    def fake_run(scenario, folder, plots):
        with lock:
            active[0] += 1
            peak[0] = max(peak[0], active[0])
        time.sleep(0.2)
        (folder / "metrics.json").write_text("{}", encoding="utf-8")
        (folder / "sub").mkdir()
        (folder / "sub" / "x.bin").write_bytes(b"\0\1")
        with lock:
            active[0] -= 1
        return {"diverged": False}

    import tempfile

    monkeypatch.setattr(executors, "_run_into", fake_run)
    private = tmp_path / "worker-tmp"
    private.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(private))
    results = []
    threads = [threading.Thread(target=lambda: results.append(executors._dask_point(None, False, __version__)))
               for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=10)
    assert peak[0] == 1 and len(results) == 2 and list(private.iterdir()) == []  # private folders removed
    assert all(r["files"] == {"metrics.json": b"{}", "sub/x.bin": b"\0\1"} for r in results)
    assert executors._dask_point(None, False, "0.0.0-other")["error"].startswith("the dask worker runs spa-mj")
    executors._write_files(tmp_path, results[0]["files"])
    assert (tmp_path / "sub" / "x.bin").read_bytes() == b"\0\1"
    for bad in ("../x", "/etc/x", ""):
        with pytest.raises(ValueError, match="unsafe"):
            executors._write_files(tmp_path, {bad: b""})
