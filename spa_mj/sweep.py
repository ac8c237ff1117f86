"""``spa-mj sweep``: grid or random studies over scenario keys, in processes, resumable.

A sweep file (TOML)::

    base = "../paper/run1_engaged.toml"   # optional, relative to this file
    [set]                                  # optional: overrides for every run
    "sim.engine" = "mujoco"
    [grid]                                 # full factorial over dotted keys
    "plant.backlash" = [0.0, 0.001, 0.002]
    "plant.drive_friction" = [0.0, 0.01]

A key may name a whole section; its value (a table) then replaces the section,
e.g. ``"controller" = [{kind = "spa", eps = 0.1}, {kind = "lqr"}]``. Instead of
``[grid]``::

    [random]
    n = 20                                 # number of points
    seed = 0                               # 0 <= seed < 2**64
    "plant.k" = [7.0, 10.0]                # uniform on [lo, hi], finite

Limits: at most :data:`MAX_POINTS` points per sweep (the grid's size is
computed without building it). Every point's scenario is resolved, validated
and assembled before anything runs (a bad value is reported with the point and
the key, exit 2).

Each point is one results folder ``runs/<id>``, where ``<id>`` is a hash of
its resolved scenario (the TOML of ``scenario.toml`` without its source
line): a point whose folder already holds that scenario's complete output is
skipped on a later invocation (resume), however the sweep file was spelled or
its grid reordered or extended. Equal points run once. A point that raises is
recorded as failed and the others go on; a diverged run is a result.
``summary.json`` and ``summary.csv`` list every point with its metrics and its
folder.

Executors (``--executor``, ``--workers N``):

* ``process`` (the default): each point in a worker process of its own
  (``N`` processes);
* ``threads``: the MuJoCo points in this process on ``N`` threads
  (:func:`spa_mj.engines.mujoco.batch.iter_batch`: the native callbacks keep
  every run's state in its own ``MjData``, so one set of MuJoCo's
  process-global hooks serves all threads, and ``mj_step`` releases the GIL),
  each point bit-identical to the point run alone. Points that cannot share
  the hooks (Python callbacks) run one after the other inside the batch.
  Analytic points gain nothing from threads (SciPy's solver holds the GIL):
  they go to ``N`` worker processes first, as under ``process``. Points with
  ``sim.step_check`` run one at a time (each is two runs). Every point's
  results are written by this process, as each run ends;
* ``serial``: one point after the other, in this process.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np

from .errors import ScenarioError
from .folders import atomic_folder, read_manifest, study_folder, write_text_atomic

__all__ = ["MAX_POINTS", "load_sweep", "run_sweep", "point_id"]

MAX_POINTS = 10_000
"""Largest number of points one sweep may ask for (grid product or ``random.n``)."""

MAX_SEED = 2**64
_TOP = ("base", "set", "grid", "random")
METRIC_COLUMNS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy", "diverged",
                  "diverged_at", "wall_time_s")


def point_id(scenario) -> str:
    """The identity of a resolved scenario: 16 hex digits of the SHA-256 of its TOML
    (written with a fixed source line, so that only the content counts)."""
    from .scenario import to_toml

    text = to_toml(scenario.replace(source="sweep point"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _show(v) -> str:
    """A value as it reads in a sweep file (TOML-like), for messages."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_show(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_show(e)}" for k, e in v.items()) + "}"
    return str(v)


def _brief_value(v) -> str:
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _brief(point: dict) -> str:
    text = ", ".join(f"{k}={_show(v)}" for k, v in point.items())
    return text if len(text) <= 120 else text[:117] + "..."


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _grid_points(p: Path, grid) -> list[dict]:
    if not isinstance(grid, dict):
        raise ScenarioError(f"{p}: grid must be a table [grid] of \"dotted.key\" = [values], got {type(grid).__name__}")
    size = 1
    for key, vals in grid.items():
        if isinstance(vals, dict):
            raise ScenarioError(f"{p}: grid.{key} must be a list of values, got a table "
                                f"(quote dotted keys: \"{key}.name\" = [...])")
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f"{p}: grid.{key} must be a non-empty list of values")
        size *= len(vals)
        if size > MAX_POINTS:
            total = math.prod(len(v) if isinstance(v, list) else 1 for v in grid.values())
            raise ScenarioError(f"{p}: the grid has {total} points, more than the limit of {MAX_POINTS} per sweep")
    points = [{}]
    for key, vals in grid.items():
        points = [{**pt, key: v} for pt in points for v in vals]
    return points


def _random_points(p: Path, rnd) -> list[dict]:
    if not isinstance(rnd, dict):
        raise ScenarioError(f"{p}: random must be a table [random] with n, seed and \"dotted.key\" = [lo, hi]")
    rnd = dict(rnd)
    n, seed = rnd.pop("n", None), rnd.pop("seed", 0)
    if not _is_int(n) or n < 1:
        raise ScenarioError(f"{p}: random.n must be an integer >= 1, got {n!r}"[:200])
    if n > MAX_POINTS:
        raise ScenarioError(f"{p}: random.n = {n} is more than the limit of {MAX_POINTS} points per sweep"[:200])
    if not _is_int(seed) or not 0 <= seed < MAX_SEED:
        raise ScenarioError(f"{p}: random.seed must be an integer from 0 to 2**64 - 1, got {seed!r}"[:200])
    for key, lohi in rnd.items():
        ok = (isinstance(lohi, list) and len(lohi) == 2
              and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lohi))
        if ok:
            try:
                lo, hi = (float(v) for v in lohi)
            except OverflowError:  # an integer beyond float range
                lo = hi = math.inf
            ok = math.isfinite(lo) and math.isfinite(hi) and lo <= hi and math.isfinite(hi - lo)
        if not ok:
            raise ScenarioError(f"{p}: random.{key} must be [lo, hi], finite numbers with lo <= hi, got {_brief_value(lohi)}")
    rng = np.random.default_rng(seed)
    draws = {k: rng.uniform(float(v[0]), float(v[1]), size=n) for k, v in rnd.items()}
    return [{k: float(draws[k][i]) for k in rnd} for i in range(n)]


def load_sweep(path: str | Path) -> list[tuple[dict, object]]:
    """Read a sweep file and return ``[(point, scenario), ...]``, all validated.

    ``point`` is the ``{dotted key: value}`` that varies; every scenario has
    been checked against its engine and assembled once.

    Raises
    ------
    ScenarioError
        One line naming the file, the point and the key.
    """
    from .assemble import assemble
    from .engines import check_supported
    from .scenario import scenario_from_dict
    from .tomlfile import read_toml

    p = Path(path)
    raw = read_toml(p, "sweep file")
    unknown = [k for k in raw if k not in _TOP]
    if unknown:
        raise ScenarioError(f"{p}: unknown key '{unknown[0]}' (allowed: base, set, grid, random)")
    if ("grid" in raw) == ("random" in raw):
        raise ScenarioError(f"{p}: give exactly one of [grid] or [random]")
    base = raw.get("base")
    if base is not None and (not isinstance(base, str) or not base):
        raise ScenarioError(f"{p}: base must be a path string (a scenario file relative to the sweep file)")
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise ScenarioError(f"{p}: set must be a table [set] of \"dotted.key\" = value")
    points = _grid_points(p, raw["grid"]) if "grid" in raw else _random_points(p, raw["random"])

    base_path = p.parent / base if base else None
    base_raw = read_toml(base_path, "scenario file") if base_path else {}
    where = str(base_path) if base_path else "<defaults>"
    out = []
    for i, point in enumerate(points):
        overrides = [*fixed.items(), *point.items()]  # parsed (key, value) pairs, applied in order
        try:
            sc = scenario_from_dict(base_raw, where, overrides)
            check_supported(sc)
            assemble(sc)
        except ScenarioError as exc:
            raise ScenarioError(f"{p}: point {i} ({_brief(point)}): {exc}") from None
        out.append((point, sc.replace(source=f"{p}#{i}")))
    return out


def _run_one(job) -> dict:
    """Run one point into its folder (in a worker process). Returns its summary row."""
    index, point, scenario, folder, plots = job
    from .assemble import assemble
    from .results import write_results
    from .stepcheck import run

    row = {"index": index, **point, "folder": f"runs/{folder.name}"}
    try:
        with atomic_folder(folder, "run") as tmp:
            rec, extra = run(assemble(scenario))  # the run, and its step check when sim.step_check
            doc = write_results(rec, scenario, tmp, plots=plots, extra_metrics=extra)
    except Exception as exc:  # one bad point must not abort the study
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500])
        return row
    row.update(status="diverged" if doc["diverged"] else "ok", **{k: doc[k] for k in METRIC_COLUMNS})
    return row


def _done(folder: Path, scenario) -> dict | None:
    """The metrics of a complete point folder holding ``scenario``'s output, else None."""
    from .scenario import load_scenario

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
              plots: bool = False, progress=print) -> list[dict]:
    """Run every point of a sweep file into the study folder ``out``; resume completed points.

    Parameters
    ----------
    path : str or Path
        The sweep file.
    out : str or Path
        The study folder: absent, empty, or an earlier study (it is claimed
        for the whole run; see :class:`spa_mj.results.study_folder`).
    workers : int
        Worker processes (``"process"``), or threads for the MuJoCo points
        (``"threads"``; its analytic points use that many processes).
    executor : {"process", "threads", "serial"}
        See the module docstring.
    plots : bool
        Write every point's figures.
    progress : callable
        Receives one line per event.

    Returns
    -------
    list of dict
        The summary rows in point order (also written to ``summary.json`` and
        ``summary.csv``).

    Raises
    ------
    ScenarioError, OutFolderError
        Before anything runs (exit 2).
    """
    points = load_sweep(path)
    ids = [point_id(sc) for _, sc in points]
    with study_folder(out) as study:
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
                rows[i] = {"index": i, **point, "folder": f"runs/{pid}",
                           "status": "diverged" if doc["diverged"] else "ok",
                           **{k: doc[k] for k in METRIC_COLUMNS}, "resumed": True}
            else:
                todo.append((i, point, sc, runs / pid, plots))
        progress(f"sweep: {len(points)} points ({len(first)} distinct), {len(first) - len(todo)} already done, "
                 f"{len(todo)} to run")
        for row in _execute(todo, workers, executor):
            rows[row["index"]] = row
            progress(f"  point {row['index']:4d}: {row['status']}")
        ordered = []
        for i, ((point, _sc), pid) in enumerate(zip(points, ids, strict=True)):
            src = rows[first[pid]]
            ordered.append({**src, "index": i, **point} if i != first[pid] else src)
        _write_summary(study, ordered)
    return ordered


def _execute(todo: list, workers: int, executor: str):
    """Yield the row of every job: in parallel processes, on threads (MuJoCo) or serially."""
    if executor == "threads":
        analytic = [job for job in todo if job[2].sim.engine != "mujoco" and not job[2].sim.step_check]
        batched = [job for job in todo if job[2].sim.engine == "mujoco" and not job[2].sim.step_check]
        checked = [job for job in todo if job[2].sim.step_check]
        yield from _execute(analytic, workers, "process")
        yield from _threaded(batched, workers)
        yield from _execute(checked, workers, "serial")
        return
    if executor == "process" and workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(todo))) as pool:
            futures = {pool.submit(_run_one, job): job for job in todo}
            for fut in as_completed(futures):
                try:
                    yield fut.result()
                except BrokenProcessPool:
                    index, point, _sc, folder, _plots = futures[fut]
                    yield {"index": index, **point, "folder": f"runs/{folder.name}", "status": "failed",
                           "error": "BrokenProcessPool: a worker process died"}
    else:
        for job in todo:
            yield _run_one(job)


def _threaded(jobs: list, workers: int):
    """MuJoCo jobs on ``workers`` threads of this process; each point written as its run ends."""
    if not jobs:
        return
    from .assemble import assemble
    from .engines.mujoco.batch import iter_batch
    from .results import write_results

    for i, rec, exc in iter_batch([assemble(job[2]) for job in jobs], workers):
        index, point, scenario, folder, plots = jobs[i]
        row = {"index": index, **point, "folder": f"runs/{folder.name}"}
        if exc is None:
            try:
                with atomic_folder(folder, "run") as tmp:
                    doc = write_results(rec, scenario, tmp, plots=plots)
            except Exception as e:  # one bad point must not abort the study
                exc = e
        if exc is not None:
            row.update(status="failed", error=f"{type(exc).__name__}: {exc}".replace("\n", " ")[:500])
        else:
            row.update(status="diverged" if doc["diverged"] else "ok", **{k: doc[k] for k in METRIC_COLUMNS})
        yield row


def _cell(v):
    return json.dumps(v) if isinstance(v, (dict, list)) else v


def _write_summary(out: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, restval="")
    w.writeheader()
    w.writerows({k: _cell(v) for k, v in r.items()} for r in rows)
    write_text_atomic(out / "summary.json", json.dumps(rows, indent=2, allow_nan=False, default=str) + "\n")
    write_text_atomic(out / "summary.csv", buf.getvalue())
