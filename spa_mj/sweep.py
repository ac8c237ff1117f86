"""``spa-mj sweep``: grid or random studies over scenario keys, in processes, resumable.

A sweep file (TOML)::

    base = "../paper/run1_engaged.toml"   # optional, relative to this file
    [set]                                  # optional: overrides for every run
    "sim.engine" = "mujoco"
    [grid]                                 # full factorial over dotted keys
    "plant.backlash" = [0.0, 0.001, 0.002]
    "plant.drive_friction" = [0.0, 0.01]

or, instead of ``[grid]``::

    [random]
    n = 20                                 # number of points
    seed = 0
    "plant.k" = [7.0, 10.0]                # uniform on [lo, hi]

Every point's scenario is resolved and validated before anything runs (a bad
value is reported with the point and the key, exit 2). Each point is one
results folder ``runs/NNNN``; a point whose folder holds the same resolved
scenario is skipped on a second invocation (resume). A point that raises is
recorded as failed and the others go on; a diverged run is a result.
``summary.json`` and ``summary.csv`` list every point with its metrics.

Runs go to separate processes (``--executor process``, the default): MuJoCo's
callbacks are global to a process, so parallel runs must not share one.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import tomllib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from .results import write_text_atomic
from .scenario import Scenario, ScenarioError, load_scenario, to_toml

__all__ = ["load_sweep", "run_sweep"]

_TOP = {"base", "set", "grid", "random"}
METRIC_COLUMNS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "control_energy", "diverged",
                  "diverged_at", "wall_time_s")


def load_sweep(path: str | Path) -> list[tuple[dict, Scenario]]:
    """Read a sweep file and return ``[(point, scenario), ...]``, all validated.

    ``point`` is the ``{dotted key: value}`` that varies.

    Raises
    ------
    ScenarioError
        One line naming the file, the point and the key.
    """
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such sweep file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    unknown = set(raw) - _TOP
    if unknown:
        raise ScenarioError(f"{p}: unknown key '{sorted(unknown)[0]}' (allowed: base, set, grid, random)")
    if ("grid" in raw) == ("random" in raw):
        raise ScenarioError(f"{p}: give exactly one of [grid] or [random]")
    base = raw.get("base")
    if base is not None and not isinstance(base, str):
        raise ScenarioError(f"{p}: base must be a path string")
    base_path = (p.parent / base) if base else None
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise ScenarioError(f"{p}: set must be a table [set]")

    points: list[dict] = []
    if "grid" in raw:
        grid = raw["grid"]
        for key, vals in grid.items():
            if not isinstance(vals, list) or not vals:
                raise ScenarioError(f"{p}: grid.{key} must be a non-empty list of values")
        keys = list(grid)
        points = [dict(zip(keys, combo)) for combo in itertools.product(*(grid[k] for k in keys))]
    else:
        rnd = dict(raw["random"])
        n, seed = rnd.pop("n", None), rnd.pop("seed", 0)
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ScenarioError(f"{p}: random.n must be an integer >= 1")
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ScenarioError(f"{p}: random.seed must be an integer")
        rng = np.random.default_rng(seed)
        for key, rng_lohi in rnd.items():
            ok = isinstance(rng_lohi, list) and len(rng_lohi) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in rng_lohi)
            if not ok or not rng_lohi[0] <= rng_lohi[1]:
                raise ScenarioError(f"{p}: random.{key} must be [lo, hi] with lo <= hi")
        keys = list(rnd)
        draws = {k: rng.uniform(rnd[k][0], rnd[k][1], size=n) for k in keys}
        points = [{k: float(draws[k][i]) for k in keys} for i in range(n)]

    out = []
    for i, point in enumerate(points):
        overrides = [f"{k}={json.dumps(v)}" for k, v in {**fixed, **point}.items()]
        try:
            sc = load_scenario(base_path, overrides)
        except ScenarioError as exc:
            raise ScenarioError(f"{p}: point {i} {point}: {exc}") from None
        out.append((point, sc.replace(source=f"{p}#{i}")))
    return out


def _run_one(args) -> dict:
    """Run one point into ``folder`` (in a worker process). Returns its summary row."""
    index, point, scenario, folder, plots = args
    from .assemble import assemble
    from .engines import simulate
    from .results import write_results

    row = {"index": index, **point}
    try:
        rec = simulate(assemble(scenario))
        doc = write_results(rec, scenario, folder, plots=plots)
    except Exception as exc:  # one bad point must not abort the study
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return row
    row.update(status="diverged" if doc["diverged"] else "ok", **{k: doc[k] for k in METRIC_COLUMNS})
    return row


def _done(folder: Path, scenario: Scenario) -> dict | None:
    """The metrics of a completed point whose resolved scenario is unchanged, else None."""
    try:
        same = (folder / "scenario.toml").read_text() == to_toml(scenario)
        doc = json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    return doc if same else None


def run_sweep(path: str | Path, out: str | Path, workers: int = 1, executor: str = "process",
              plots: bool = False, progress=print) -> list[dict]:
    """Run every point of a sweep file into ``out``; resume completed points.

    Returns the summary rows (also written to ``summary.json`` and ``summary.csv``).
    """
    points = load_sweep(path)
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    rows: dict[int, dict] = {}
    todo = []
    for i, (point, sc) in enumerate(points):
        folder = out / "runs" / f"{i:04d}"
        doc = _done(folder, sc)
        if doc is not None:
            rows[i] = {"index": i, **point, "status": "diverged" if doc["diverged"] else "ok",
                       **{k: doc[k] for k in METRIC_COLUMNS}, "resumed": True}
        else:
            todo.append((i, point, sc, folder, plots))
    progress(f"sweep: {len(points)} points, {len(points) - len(todo)} already done, {len(todo)} to run")
    if executor == "process" and workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            for row in pool.map(_run_one, todo):
                rows[row["index"]] = row
                progress(f"  point {row['index']:4d}: {row['status']}")
    else:
        for job in todo:
            row = _run_one(job)
            rows[row["index"]] = row
            progress(f"  point {row['index']:4d}: {row['status']}")
    ordered = [rows[i] for i in sorted(rows)]
    _write_summary(out, ordered)
    return ordered


def _write_summary(out: Path, rows: list[dict]) -> None:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, restval="")
    w.writeheader()
    w.writerows(rows)
    write_text_atomic(out / "summary.json", json.dumps(rows, indent=2) + "\n")
    write_text_atomic(out / "summary.csv", buf.getvalue())
