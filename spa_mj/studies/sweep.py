"""``spa-mj sweep``: grid or random studies over scenario keys, on any executor, resumable.

A sweep file (TOML)::

    base = "../paper/run1_engaged.toml"   # optional, relative to this file
    [set]                                  # optional: overrides for every run
    "sim.engine" = "mujoco"
    [grid]                                 # full factorial over dotted keys
    "plant.backlash" = [0.0, 0.001, 0.002]
    "plant.drive_friction" = [0.0, 0.01]

A key may name a whole section; its value (a table) then replaces the section,
e.g. ``"controller" = [{kind = "spa", eps = 0.1}, {kind = "lqr"}]``. Instead of
``[grid]``, a seeded random design (:mod:`spa_mj.studies.design`)::

    [random]
    n = 20                                 # number of points
    seed = 0                               # 0 <= seed < 2**64
    "plant.k" = [7.0, 10.0]                # uniform on [lo, hi]
    "plant.Jl" = {mean = 0.3575, std = 0.02}       # normal
    "plant.backlash" = {low = 1e-4, high = 1e-2}   # loguniform

Limits: at most :data:`MAX_POINTS` points per sweep (the grid's size is
computed without building it). Every point's scenario is resolved, validated
and assembled before anything runs (a bad value is reported with the point and
the key, exit 2).

Each point is one results folder ``runs/<id>``, where ``<id>`` is a hash of
its resolved scenario (the TOML of ``scenario.toml`` without its source
line): a point whose folder already holds that scenario's complete output is
skipped on a later invocation (resume), however the sweep file was spelled or
its grid reordered or extended. Equal points run once. A point that raises is
recorded as failed and the others go on; a diverged (or lost-track) run is a
result. ``summary.json`` (``{"points": [rows], "stats": {...}}``, the
statistics of :func:`spa_mj.studies.stats.study_stats`) and ``summary.csv`` list every
point with its metrics and its folder.

The points run through :func:`spa_mj.studies.executors.execute` (``--executor``
process, threads, serial or dask; re-exported here as :func:`execute`). The
study folder is claimed for the whole study (a second sweep into it is
refused, exit 2) and stale temporaries of a killed run are removed when it is
claimed (:class:`spa_mj.infra.folders.study_folder`).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
from pathlib import Path

from spa_mj.studies.design import MAX_POINTS, MAX_SEED, _show, base_and_set, grid_points, random_points, read_base
from spa_mj.infra.errors import ScenarioError
from spa_mj.studies.executors import METRIC_COLUMNS, ExecutorError, _execute, execute, open_dask
from spa_mj.infra.folders import read_manifest, study_folder, write_text_atomic
from spa_mj.infra.progress import Progress
from spa_mj.studies.stats import study_stats
from spa_mj.run import outputs
from spa_mj.report import write_report

__all__ = ["MAX_POINTS", "MAX_SEED", "METRIC_COLUMNS", "STAT_METRICS", "load_sweep", "load_design", "run_sweep",
           "point_id", "execute"]

_TOP = ("base", "set", "grid", "random")
STAT_METRICS = outputs.STAT_METRICS
"""The metrics summarised under ``stats`` in ``summary.json``, each when the runs' metrics hold it."""


def point_id(scenario) -> str:
    """The identity of a resolved scenario: 16 hex digits of the SHA-256 of its TOML
    (written with a fixed source line, so that only the content counts)."""
    from spa_mj.scenario import to_toml

    text = to_toml(scenario.replace(source="sweep point"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _brief(point: dict) -> str:
    text = ", ".join(f"{k}={_show(v)}" for k, v in point.items())
    return text if len(text) <= 120 else text[:117] + "..."


def load_sweep(path: str | Path) -> list[tuple[dict, object]]:
    """Read a sweep file and return ``[(point, scenario), ...]``, all validated.

    ``point`` is the ``{dotted key: value}`` that varies; every scenario has
    been checked against its engine and assembled once.

    Raises
    ------
    ScenarioError
        One line naming the file, the point and the key.
    """
    return load_design(path)[0]


def load_design(path: str | Path) -> tuple[list[tuple[dict, object]], dict]:
    """:func:`load_sweep`'s points and the design: ``{"kind": "grid", "keys": [...],
    "values": {key: [...]}}`` or ``{"kind": "random", "keys": [...], "n", "seed",
    "distributions": {key: {"dist": ..., ...}}}``."""
    from spa_mj.run.pipeline import validate
    from spa_mj.scenario import scenario_from_dict
    from spa_mj.infra.tomlfile import read_toml

    p = Path(path)
    raw = read_toml(p, "sweep file")
    unknown = [k for k in raw if k not in _TOP]
    if unknown:
        raise ScenarioError(f"{p}: unknown key '{unknown[0]}' (allowed: base, set, grid, random)")
    if ("grid" in raw) == ("random" in raw):
        raise ScenarioError(f"{p}: give exactly one of [grid] or [random]")
    base, fixed = base_and_set(p, raw, "sweep file")
    points, design = grid_points(p, raw["grid"]) if "grid" in raw else random_points(p, raw["random"])

    base_raw, where = read_base(p, base)
    out = []
    for i, point in enumerate(points):
        overrides = [*fixed.items(), *point.items()]  # parsed (key, value) pairs, applied in order
        try:
            sc = scenario_from_dict(base_raw, where, overrides)
            validate(sc)
        except ScenarioError as exc:
            raise ScenarioError(f"{p}: point {i} ({_brief(point)}): {exc}") from None
        out.append((point, sc.replace(source=f"{p}#{i}")))
    return out, design


def _done(folder: Path, scenario) -> dict | None:
    """The metrics of a complete point folder holding ``scenario``'s output, else None."""
    from spa_mj.scenario import load_scenario

    try:
        man = read_manifest(folder)
        if man is None or man["kind"] != "run" or "metrics.json" not in man["files"]:
            return None
        if point_id(load_scenario(folder / "scenario.toml")) != point_id(scenario):
            return None
        doc = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):  # ScenarioError and OutFolderError are ValueErrors
        return None
    return doc if isinstance(doc, dict) and all(k in doc for k in METRIC_COLUMNS) else None


def run_sweep(path: str | Path, out: str | Path, workers: int = 1, executor: str = "process",
              plots: bool = False, progress=None, quiet: bool = False, scheduler: str | None = None) -> list[dict]:
    """Run every point of a sweep file into the study folder ``out``; resume completed points.

    Parameters
    ----------
    path : str or Path
        The sweep file.
    out : str or Path
        The study folder: absent, empty, or an earlier study (it is claimed
        for the whole run; see :class:`spa_mj.infra.folders.study_folder`).
    workers : int
        Worker processes (``"process"``, local ``"dask"``), or threads for the
        MuJoCo points (``"threads"``; its analytic points use that many
        processes).
    executor : {"process", "threads", "batch", "serial", "dask"}
        See :mod:`spa_mj.studies.executors`.
    plots : bool
        Write every point's figures, and the study figures
        (``study_<metric>.png``, :func:`spa_mj.studies.studyplots.write_study_figures`).
    progress : callable, optional
        Receives the study's message lines (the count of points to run); by
        default they go to the progress stream (stderr) unless ``quiet``.
    quiet : bool
        No progress bar or lines.
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running dask scheduler (``executor="dask"``).

    Returns
    -------
    list of dict
        The summary rows in point order (also written to ``summary.json``
        under ``"points"``, and to ``summary.csv``).

    Raises
    ------
    ScenarioError, OutFolderError
        Before anything runs (exit 2); :class:`spa_mj.studies.executors.ExecutorError`
        (a ScenarioError) when the dask scheduler cannot be reached.
    """
    points, design = load_design(path)
    ids = [point_id(sc) for _, sc in points]
    client = cluster = None
    if executor == "dask" and scheduler is not None:
        client, cluster = open_dask(workers, scheduler)  # a bad address is refused before the folder is touched
    elif scheduler is not None:
        raise ExecutorError("--scheduler is for --executor dask")
    try:
        with study_folder(out) as study:
            ordered = _run_points(study, points, ids, design, workers, executor, scheduler, client, plots,
                                  progress, quiet)
    finally:
        if client is not None:
            client.close()
    return ordered


def _run_points(study: Path, points, ids, design, workers, executor, scheduler, client, plots, progress, quiet):
    runs = study / "runs"
    rows: dict[int, dict] = {}
    first: dict[str, int] = {}
    todo = []
    for i, ((point, sc), pid) in enumerate(zip(points, ids, strict=True)):
        if pid in first:
            continue
        first[pid] = i
        doc = _done(runs / pid, sc)
        if doc is not None:
            rows[i] = {**_row_of(i, point, pid, doc), "resumed": True}
        else:
            todo.append((i, point, sc, runs / pid, plots))
    with Progress(len(first), "sweep", quiet=quiet) as bar:
        say = progress if progress is not None else bar.write
        if not quiet:
            say(f"sweep: {len(points)} points ({len(first)} distinct), {len(first) - len(todo)} already done, "
                f"{len(todo)} to run ({executor} executor)")
        if client is not None and todo and not quiet:
            say(_cluster_line(client, scheduler))
        bar.update("resumed", len(first) - len(todo))
        for row in _execute(todo, workers, executor, scheduler, client):
            rows[row["index"]] = row
            bar.update(row["status"])
    ordered = []
    for i, ((point, _sc), pid) in enumerate(zip(points, ids, strict=True)):
        src = rows[first[pid]]
        ordered.append({**src, "index": i, **point} if i != first[pid] else src)
    _write_summary(study, ordered, design)
    if plots:
        _study_figures(study, ordered, design, say if not quiet else (lambda *_: None))
        write_report(study, kind="sweep", best_effort=True)  # report.html (listed in the manifest on exit)
    return ordered


def _cluster_line(client, scheduler: str) -> str:
    """What the dask scheduler has to offer, in one line (its workers and their threads)."""
    workers = client.scheduler_info().get("workers", {})
    threads = sum(int(w.get("nthreads", 0)) for w in workers.values())
    if not workers:
        return f"sweep: dask scheduler {scheduler} has no workers yet: the points wait for a dask worker to join"
    text = f"sweep: dask scheduler {scheduler}: {len(workers)} workers, {threads} threads"
    if threads > len(workers):
        text += " (one point at a time per worker process: start workers with --nthreads 1)"
    return text


def _row_of(i: int, point: dict, pid: str, doc: dict) -> dict:
    from spa_mj.studies.executors import _row

    return _row((i, point, None, Path(pid), False), doc)


def _study_figures(study: Path, rows: list[dict], design: dict, say) -> None:
    """The study figures of :mod:`spa_mj.studies.studyplots` (added to the study's manifest)."""
    try:
        from spa_mj.studies.studyplots import write_study_figures
    except ModuleNotFoundError as exc:
        if exc.name != f"{__package__}.studyplots":
            raise
        say("sweep: no study figures (spa_mj.studies.studyplots is not installed)")
        return
    spec = {"kind": design["kind"], "keys": list(design["keys"])}
    if design["kind"] == "grid":
        spec["values"] = design["values"]
    write_study_figures(study, rows, spec, metrics=("rms_error_ss",))


def _cell(v):
    return json.dumps(v) if isinstance(v, (dict, list)) else v


def _write_summary(out: Path, rows: list[dict], design: dict) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, restval="")
    w.writeheader()
    w.writerows({k: _cell(v) for k, v in r.items()} for r in rows)
    keys = design["keys"] if design["kind"] == "grid" else None
    metrics = tuple(m for m in STAT_METRICS if m in METRIC_COLUMNS or any(m in r for r in rows))
    doc = {"points": rows, "stats": study_stats(rows, metrics, keys=keys), "design": design}
    write_text_atomic(out / "summary.json", json.dumps(doc, indent=2, allow_nan=False, default=str) + "\n")
    write_text_atomic(out / "summary.csv", buf.getvalue())
