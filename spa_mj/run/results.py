"""The results folder of one run (docs/results.md): what it holds and how it is written.

:func:`write_results` writes a run's files into an open output folder; the
folders themselves (complete or absent, a manifest of what the tool wrote, a
claim against concurrent writers) are :mod:`spa_mj.infra.folders`, whose names are
re-exported here.
"""

from __future__ import annotations

import json
import math
import platform
from importlib import metadata
from pathlib import Path

import numpy as np

from spa_mj.infra.folders import (
    KINDS,
    MANIFEST,
    OutFolderError,
    atomic_folder,
    read_manifest,
    study_folder,
    write_text_atomic,
)
from spa_mj.run.metrics import compute_metrics

__all__ = ["MANIFEST", "KINDS", "OutFolderError", "atomic_folder", "study_folder", "write_results",
           "metrics_document", "versions", "write_text_atomic", "read_manifest"]


# ------------------------------------------------------------------ versions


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


# ---------------------------------------------------------- one run's files


def metrics_document(record, scenario, extra_metrics: dict | None = None) -> dict:
    """``metrics.json`` content: the metrics of docs/equations.md §8 plus run facts and versions.

    ``extra_metrics`` (e.g. ``step_check``) is merged in last.
    """
    doc = compute_metrics(record, scenario.sim.t_steady)
    peak = record.peak_abs_u
    peak_cmd = getattr(record, "peak_abs_u_cmd", None)
    doc.update(
        peak_abs_u=None if peak is None or not math.isfinite(peak) else float(peak),
        peak_abs_u_cmd=None if peak_cmd is None or not math.isfinite(peak_cmd) else float(peak_cmd),
        torque_limit=float(record.torque_limit) or None,
        engine=record.engine,
        controller=record.controller,
        wall_time_s=float(record.wall_time_s),
        setup_time_s=float(record.setup_time_s),
        steps=int(record.steps),
        t_final=float(scenario.sim.t_final),
        versions=versions(),
    )
    for name in ("callbacks", "callbacks_fallback", "integrator", "timestep", "mujoco_warnings"):
        if name in record.extra:
            doc[name] = record.extra[name]
    doc.update(extra_metrics or {})
    return doc


def write_results(record, scenario, folder: str | Path, plots: bool = True, extra_metrics: dict | None = None,
                  doc: dict | None = None) -> dict:
    """Write one run's results INTO ``folder`` (created if missing; normally the
    folder an :class:`atomic_folder` yields).

    Files: ``metrics.json``, ``trajectory.npz`` (``u`` the applied torque,
    ``u_cmd`` the commanded one, ``x`` the true state, ``x_measured`` what the
    controller measured), ``scenario.toml``; ``model.xml``
    for MuJoCo runs; ``MUJOCO_LOG.TXT`` when MuJoCo wrote warnings; the
    figures unless ``plots`` is False, for MuJoCo runs with the drive's still
    ``model.png`` (:func:`spa_mj.view.render.write_still`; when it cannot be drawn,
    e.g. without a GL backend, ``metrics.json`` says why in ``model_png_skipped``).

    ``doc``, when given, is the metrics document already made of this record
    (:func:`spa_mj.run.pipeline.evaluate`); ``extra_metrics`` is then unused.

    Returns
    -------
    dict
        The metrics document.
    """
    from spa_mj.scenario import to_toml

    folder = Path(folder)
    folder.mkdir(exist_ok=True)
    if doc is None:
        doc = metrics_document(record, scenario, extra_metrics)
    if plots and record.engine == "mujoco":  # the drive's still; without a GL backend the reason is recorded
        from spa_mj.view.render import write_still

        skipped = write_still(record, scenario, folder / "model.png")
        if skipped is not None:
            doc["model_png_skipped"] = skipped
    (folder / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    with open(folder / "trajectory.npz", "wb") as fh:
        np.savez(fh, t=record.t, x=record.x, xd=record.xd, u=record.u, s=record.s,
                 e=record.e, adaptive=record.adaptive, hh=record.hh,
                 u_cmd=record.commanded, x_measured=record.measured)
    (folder / "scenario.toml").write_text(to_toml(scenario), encoding="utf-8")
    if record.extra.get("model_xml"):
        (folder / "model.xml").write_text(record.extra["model_xml"], encoding="utf-8")
    if record.extra.get("mujoco_log"):
        (folder / "MUJOCO_LOG.TXT").write_text(record.extra["mujoco_log"], encoding="utf-8")
    if plots:
        from spa_mj.run.plots import plot_run

        plot_run(record, folder)
    return doc
