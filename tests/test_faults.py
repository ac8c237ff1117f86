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
import time
from pathlib import Path

import pytest

from spa_mj import cli
from tests.conftest import REPO

SHORT = '[set]\n"sim.t_final" = 2.0\n"sim.t_steady" = 1.0\n'
TWENTY = '[set]\n"sim.t_final" = 20.0\n"sim.t_steady" = 10.0\n'
QUIET = {"quiet": True}

TUNE = """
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


# ------------------------------------------------------ 10. lines under the bar


def test_a_terminal_of_zero_columns_gets_plain_lines():
    import fcntl
    import pty
    import struct
    import termios

    from spa_mj.infra.progress import Progress

    master, slave = pty.openpty()
    try:
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 0, 0, 0))
        with open(slave, "w", closefd=False) as stream:
            with Progress(2, "sweep", stream=stream) as bar:
                bar.update("ok")
                assert bar._bar is None
            stream.flush()
        text = os.read(master, 65536).decode()
    finally:
        os.close(master)
        os.close(slave)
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
