"""The results folder of one run (INTERFACES.md), complete or absent.

Everything is written into a temporary sibling folder which is renamed into
place at the end; on any error the temporary folder is removed.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
from importlib import metadata
from pathlib import Path

import numpy as np

from .metrics import compute_metrics
from .scenario import to_toml

__all__ = ["versions", "metrics_document", "write_results", "atomic_folder", "check_replaceable",
           "write_text_atomic", "OutFolderError"]


def versions() -> dict[str, str]:
    """Versions of the project, Python and the numerical packages."""
    out = {"spa_mj": _version("spa_mj"), "python": platform.python_version()}
    for dist in ("numpy", "scipy", "mujoco", "control"):
        out[dist] = _version(dist)
    out["python-control"] = out.pop("control")
    return out


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def metrics_document(record, scenario) -> dict:
    """``metrics.json`` content: CONTROL.md §8 metrics plus run facts and versions."""
    doc = compute_metrics(record, scenario.sim.t_steady)
    doc.update(
        engine=record.engine,
        controller=record.controller,
        wall_time_s=float(record.wall_time_s),
        steps=int(record.steps),
        t_final=float(scenario.sim.t_final),
        versions=versions(),
    )
    if "mujoco_warnings" in record.extra:
        doc["mujoco_warnings"] = record.extra["mujoco_warnings"]
    return doc


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling renamed into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


class OutFolderError(ValueError):
    """``--out`` names something that must not be replaced (a bad input: exit 2)."""


def check_replaceable(target: str | Path, marker: str = "metrics.json") -> Path:
    """Return ``target`` resolved if an output may be written there: it does not
    exist, is an empty folder, or is a folder holding ``marker`` (an earlier
    output of the same kind). Anything else raises :class:`OutFolderError`."""
    t = Path(target).resolve()
    if t.exists() and not (t.is_dir() and (not any(t.iterdir()) or (t / marker).is_file())):
        raise OutFolderError(f"--out {t}: exists and is not an earlier output (no {marker}); refusing to replace it")
    return t


class atomic_folder:
    """Context manager: yields a temporary folder that becomes ``target`` on success.

    An existing ``target`` is replaced only after the new folder is complete,
    and only if it is empty or holds ``marker`` (i.e. it is an earlier output
    of the same kind): any other existing file or folder raises
    :class:`OutFolderError` before anything is written. On an exception the
    temporary folder is removed and ``target`` is untouched.
    """

    def __init__(self, target: str | Path, marker: str = "metrics.json"):
        self.target = Path(target)
        self.marker = marker

    def __enter__(self) -> Path:
        self.target = check_replaceable(self.target, self.marker)
        self.target.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.tmp-", dir=self.target.parent))
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return False
        old = None
        if self.target.exists():
            old = self.target.with_name(f".{self.target.name}.old-{os.getpid()}")
            os.replace(self.target, old)
        os.replace(self.tmp, self.target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return False


def write_results(record, scenario, out_dir: str | Path, plots: bool = True) -> dict:
    """Write ``metrics.json``, ``trajectory.npz``, ``scenario.toml`` (and ``model.xml``
    for MuJoCo runs, figures unless ``plots`` is False) into ``out_dir``.

    Returns
    -------
    dict
        The metrics document.
    """
    doc = metrics_document(record, scenario)
    with atomic_folder(out_dir) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
        with open(tmp / "trajectory.npz", "wb") as fh:
            np.savez(
                fh, t=record.t, x=record.x, xd=record.xd, u=record.u, s=record.s,
                e=record.e, adaptive=record.adaptive, hh=record.hh,
            )
        (tmp / "scenario.toml").write_text(to_toml(scenario))
        if "model_xml" in record.extra:
            (tmp / "model.xml").write_text(record.extra["model_xml"])
        if plots:
            from .plots import plot_run

            plot_run(record, tmp)
    return doc
