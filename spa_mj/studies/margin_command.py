"""``spa-mj margin``, the command: options, validation before any run, the runs, the output.

The search itself is :mod:`spa_mj.studies.margin` (its docstring describes the
method and the output); this module checks every option and every coarse
value before anything runs, runs the evaluations through
:func:`spa_mj.studies.sweep.execute` and writes ``margin.json``.

Exit status: 0 when the search completed, 1 when an evaluation failed (it
raised) or the reference run of a relative limit did not give a number, 2
bad input.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from spa_mj.infra.errors import ScenarioError
from spa_mj.studies.margin import (
    COARSE_RANGE,
    DEFAULT_COARSE,
    METRICS,
    TOL_FRACTION,
    _SNAPPED,
    MarginProblem,
    _coarse_values,
    bisection_steps,
    search,
)

__all__ = ["add_arguments", "run", "parse_range", "parse_limit"]


def _float(text: str, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError, OverflowError):
        raise MarginProblem(f"{what} must be a number, got {str(text)[:40]!r}") from None
    if not math.isfinite(v):
        raise MarginProblem(f"{what} must be finite, got {str(text)[:40]!r}")
    return v


def parse_range(text: str) -> tuple[float, float]:
    """``"LO,HI"`` -> ``(lo, hi)``, finite with ``lo < hi``."""
    parts = str(text).split(",")
    if len(parts) != 2:
        raise MarginProblem(f"--range must be LO,HI (two numbers), got {str(text)[:40]!r}")
    lo, hi = (_float(p.strip(), "--range") for p in parts)
    if not lo < hi or not math.isfinite(hi - lo):
        raise MarginProblem(f"--range needs LO < HI, got {lo:g},{hi:g}")
    return lo, hi


def parse_limit(text: str) -> tuple[float, bool]:
    """``"0.05"`` -> ``(0.05, False)``; ``"10x"`` -> ``(10.0, True)`` (a factor on the reference run)."""
    t = str(text).strip()
    rel = t.lower().endswith("x")
    v = _float(t[:-1] if rel else t, "--limit")
    if rel and not v > 0.0:
        raise MarginProblem(f"--limit factor must be > 0, got {t[:40]!r}")
    if not rel and v < 0.0:
        raise MarginProblem(f"--limit must be >= 0 (the metrics are >= 0), got {t[:40]!r}")
    return v, rel


def _lookup(sc, key: str):
    node = sc.to_dict()
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None, False
        node = node[part]
    return node, True


def _check_key(sc, key: str) -> float:
    value, found = _lookup(sc, key)
    if not found:
        raise MarginProblem(f"--key: unknown key '{key[:80]}' for this scenario (spa-mj keys lists the keys)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MarginProblem(f"--key {key}: not a real-valued key (its value is {str(value)[:40]!r})")
    if isinstance(value, int):
        raise MarginProblem(f"--key {key}: an integer key; the margin bisects real values")
    return float(value)


# ------------------------------------------------------------- the command


def add_arguments(p) -> None:
    """The options of ``spa-mj margin``."""
    from spa_mj.infra.console import out_folder

    p.add_argument("scenario", nargs="?", help="scenario TOML file (default: the built-in paper defaults)")
    p.add_argument("--key", required=True, help="dotted scenario key to vary, e.g. plant.backlash")
    p.add_argument("--metric", default="rms_error_ss", help=f"metric to bound (default rms_error_ss; one of "
                   f"{', '.join(METRICS)})")
    p.add_argument("--limit", required=True, help="largest acceptable metric: a number in the metric's units, or "
                   "FACTORx (e.g. 10x) times the metric of the scenario as given")
    p.add_argument("--range", dest="range_", required=True, metavar="LO,HI", help="interval of the key searched")
    p.add_argument("--tol", help="bisection tolerance, absolute in the key's units (default 1%% of HI-LO)")
    p.add_argument("--coarse", default=str(DEFAULT_COARSE),
                   help=f"coarse-grid values including LO and HI, {COARSE_RANGE[0]}..{COARSE_RANGE[1]} "
                        f"(default {DEFAULT_COARSE})")
    p.add_argument("--direction", choices=("up", "down"), default="up",
                   help="up: the largest passing value, from LO (default); down: the smallest, from HI")
    p.add_argument("--snap", help="round every value tried to a multiple of this (key units); default "
                   "sim.timestep for sim.control_period / sim.record_dt on MuJoCo")
    p.add_argument("--engine", choices=("analytic", "mujoco"), help="override sim.engine")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one key by dotted path (repeatable)")
    p.add_argument("--workers", default="1", help="workers for the coarse grid, 1..64 (default 1)")
    p.add_argument("--executor", choices=("process", "threads", "batch", "serial", "dask"), default=None,
                   help="executor of the coarse grid (default: serial with 1 worker, else process)")
    p.add_argument("--out", type=out_folder,
                   help="folder for margin.json and every evaluation's results folder (default: none)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _options(args):
    """Every check of the options and the scenario, before anything runs."""
    from spa_mj.run.pipeline import validate
    from spa_mj.scenario import load_scenario

    if args.metric not in METRICS:
        raise MarginProblem(f"--metric: unknown metric {args.metric[:40]!r} (one of {', '.join(METRICS)})")
    lo, hi = parse_range(args.range_)
    limit, relative = parse_limit(args.limit)
    try:
        coarse = int(args.coarse)
    except ValueError:
        coarse = None
    if coarse is None or not COARSE_RANGE[0] <= coarse <= COARSE_RANGE[1]:
        raise MarginProblem(f"--coarse must be an integer from {COARSE_RANGE[0]} to {COARSE_RANGE[1]}, "
                            f"got {args.coarse[:40]!r}")
    try:
        workers = int(args.workers)
    except ValueError:
        workers = None
    if workers is None or not 1 <= workers <= 64:
        raise MarginProblem(f"--workers must be an integer from 1 to 64, got {args.workers[:40]!r}")
    overrides = list(args.overrides) + ([f"sim.engine={args.engine}"] if args.engine else [])
    base = load_scenario(args.scenario, overrides)
    given = _check_key(base, args.key)
    snap = None
    if args.snap is not None:
        snap = _float(args.snap, "--snap")
        if not snap > 0.0:
            raise MarginProblem(f"--snap must be > 0, got {args.snap[:40]!r}")
    elif args.key in _SNAPPED and base.sim.engine == "mujoco":
        snap = float(base.sim.timestep)
    if args.tol is not None:
        tol = _float(args.tol, "--tol")
        if not tol > 0.0:
            raise MarginProblem(f"--tol must be > 0, got {args.tol[:40]!r}")
        if snap and tol < snap:
            raise MarginProblem(f"--tol = {tol:g} is finer than the snap step {snap:g} of {args.key}")
    else:
        tol = max(TOL_FRACTION * (hi - lo), snap or 0.0)
    if not tol < hi - lo:
        raise MarginProblem(f"--tol = {tol:g} must be smaller than HI - LO = {hi - lo:g}")
    values = _coarse_values(lo, hi, coarse, snap)
    if len(values) < 3:
        raise MarginProblem(f"--range {lo:g},{hi:g} holds fewer than 3 values on the snap grid of {snap:g}")

    def scenario_at(v: float):
        sc = load_scenario(args.scenario, [*overrides, (args.key, v)])
        validate(sc)
        return sc

    for v in values:
        try:
            scenario_at(v)
        except ScenarioError as exc:
            raise MarginProblem(f"--range: {args.key} = {v:g}: {exc}") from None
    if relative:
        validate(base)
    return dict(lo=lo, hi=hi, limit=limit, relative=relative, coarse=coarse, workers=workers, tol=tol,
                snap=snap, base=base, given=given, scenario_at=scenario_at)


class _Runner:
    """Runs evaluations through :func:`spa_mj.studies.sweep.execute` into ``runs/`` of a folder."""

    def __init__(self, folder: Path, key: str, metric: str, scenario_at, progress):
        self.folder, self.key, self.metric, self.scenario_at = folder, key, metric, scenario_at
        self.progress = progress
        self.index = 0
        self.cache: dict[float, dict] = {}

    def _job(self, value: float, sc):
        from spa_mj.studies.sweep import point_id

        self.index += 1
        return (self.index, {self.key: value}, sc, self.folder / "runs" / point_id(sc), False)

    def _result(self, row: dict, value: float) -> dict:
        ev = {"status": row.get("status", "failed"), "metric": None, "diverged_at": row.get("diverged_at"),
              "wall_time_s": row.get("wall_time_s"), "folder": row.get("folder")}
        if ev["status"] == "failed":
            ev["error"] = row.get("error", "unknown error")
        elif ev["status"] == "ok":
            doc = self._metrics(row)
            m = doc.get(self.metric) if doc is not None else row.get(self.metric)
            if self.metric not in (doc or row):
                ev.update(status="failed", error=f"the run's metrics.json has no {self.metric}")
            elif m is None or isinstance(m, bool) or not math.isfinite(float(m)):
                ev.update(status="failed", error=f"{self.metric} is not a finite number")
            else:
                ev["metric"] = float(m)
        self.progress.update("failed" if ev["status"] == "invalid" else ev["status"])
        self.cache[value] = ev
        return ev

    def _metrics(self, row):
        try:
            return json.loads((self.folder / row["folder"] / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def many(self, values, workers: int, executor: str) -> list[dict]:
        from spa_mj.studies.sweep import execute

        jobs, by_index = [], {}
        for v in values:
            job = self._job(v, self.scenario_at(v))
            jobs.append(job)
            by_index[job[0]] = v
        out = {}
        for row in execute(jobs, workers=workers, executor=executor):
            v = by_index[row["index"]]
            out[v] = self._result(row, v)
        return [out[v] for v in values]

    def one(self, value: float, stage: str = "bisect") -> dict:
        from spa_mj.studies.sweep import execute

        if value in self.cache:
            return dict(self.cache[value])
        try:
            sc = self.scenario_at(value)
        except ScenarioError as exc:  # a value inside a valid range the scenario refuses
            ev = {"status": "invalid", "metric": None, "error": str(exc)[:500]}
            self.progress.update("failed")
            return ev
        (row,) = list(execute([self._job(value, sc)], workers=1, executor="serial"))
        return self._result(row, value)


def run(args) -> int:
    """``spa-mj margin``: validate, search, print; the exit status."""
    from spa_mj.infra.progress import Progress
    from spa_mj.run.results import study_folder
    from spa_mj.run.outputs import unit
    from spa_mj.scenario.keys import key_unit

    o = _options(args)
    executor = args.executor or ("serial" if o["workers"] == 1 else "process")
    t0 = time.monotonic()
    steps = bisection_steps(o["lo"], o["hi"], o["tol"], o["coarse"])
    total = len(_coarse_values(o["lo"], o["hi"], o["coarse"], o["snap"])) + steps + (1 if o["relative"] else 0)
    if args.out:
        ctx = study_folder(args.out, kind="margin", files=("margin.json",))
    else:
        from spa_mj.infra.durable import clean_stale_tempdirs, private_tempdir

        clean_stale_tempdirs()  # the runs of a margin search killed earlier on this machine
        ctx = private_tempdir("spa-mj-margin-")
    with ctx as folder, Progress(total, "margin", quiet=args.quiet) as bar:
        folder = Path(folder)
        (folder / "runs").mkdir(exist_ok=True)
        runner = _Runner(folder, args.key, args.metric, o["scenario_at"], bar)
        limit, reference = o["limit"], None
        if o["relative"]:
            ref = runner.one(o["given"], "reference")
            reference = {"value": o["given"], **ref}
            if ref["status"] != "ok" or ref["metric"] is None:
                print(f"spa-mj: the reference run ({args.key} = {o['given']:g}) gave no {args.metric} "
                      f"({ref['status']}): cannot form --limit {args.limit}", file=sys.stderr)
                return 1
            limit = o["limit"] * ref["metric"]
        res = search(runner.one, o["lo"], o["hi"], limit, o["tol"], o["coarse"], o["snap"],
                     evaluate_many=lambda vs: runner.many(vs, o["workers"], executor), direction=args.direction)
        doc = {"key": args.key, "unit": key_unit(args.key), "metric": args.metric,
               "metric_unit": unit(args.metric), "limit": limit,
               "limit_spec": args.limit.strip(), "reference": reference, "range": [o["lo"], o["hi"]],
               "tolerance": o["tol"], "snap": o["snap"], "scenario": o["base"].source,
               "engine": o["base"].sim.engine, "controller": o["base"].controller.kind, "direction": args.direction,
               "margin": res["margin"], "all_pass": res["all_pass"], "monotone": res["monotone"],
               "metric_monotone": res["metric_monotone"], "first_failure": res["first_failure"],
               "bracket": res["bracket"], "coarse": res["coarse"], "unresolved": res["unresolved"],
               "stopped": res["stopped"], "evaluations": res["evaluations"],
               "wall_time_s": time.monotonic() - t0}
        if not args.out:
            for ev in doc["evaluations"]:
                ev.pop("folder", None)
            if reference:
                reference.pop("folder", None)
        text = json.dumps(doc, indent=2, allow_nan=False)
        if args.out:
            from spa_mj.infra.folders import write_text_atomic

            write_text_atomic(folder / "margin.json", text + "\n")
    if args.json:
        print(text)
    else:
        _report(doc, args.out)
    failed = any(e["status"] == "failed" for e in doc["evaluations"])
    return 1 if failed else 0


def _report(doc: dict, out) -> None:
    from spa_mj.infra.console import say as _say

    u = f" {doc['unit']}" if doc["unit"] and doc["unit"] != "1" else ""
    mu = f" {doc['metric_unit']}" if doc["metric_unit"] else ""
    _say(f"scenario   {doc['scenario']}   engine {doc['engine']}   controller {doc['controller']}")
    ref = doc["reference"]
    lim = f"{doc['limit']:.6g}{mu}" + (f" ({doc['limit_spec']} the reference run's {ref['metric']:.6g}{mu})"
                                      if ref else "")
    down = doc.get("direction") == "down"
    start, end = (doc["range"][1], doc["range"][0]) if down else (doc["range"][0], doc["range"][1])
    _say(f"search     {'smallest' if down else 'largest'} {doc['key']} in [{doc['range'][0]:g}, {doc['range'][1]:g}]{u} with "
         f"{doc['metric']} <= {lim}, tolerance {doc['tolerance']:.3g}{u}")
    _say(f"{'value':>14}  {'stage':<7} {'status':<10} {doc['metric']:>14}  pass")
    for e in doc["evaluations"]:
        m = "n/a" if e["metric"] is None else f"{e['metric']:.6g}"
        verdict = "unresolved" if e["pass"] is None else ("yes" if e["pass"] else "no")
        _say(f"{e['value']:>14.6g}  {e['stage']:<7} {e['status']:<10} {m:>14}  {verdict}")
    if doc.get("unresolved"):
        _say(f"UNRESOLVED {len(doc['unresolved'])} value(s), neither passing nor failing (their numerics could "
             f"not be trusted): {', '.join(f'{v:g}' for v in doc['unresolved'])}{u}")
    if doc.get("stopped"):
        _say(f"stopped    {doc['stopped']}")
    if not doc["monotone"]:
        _say(f"NOT MONOTONE on the coarse grid: a value fails at {doc['first_failure']:g}{u} before a passing one; "
             "the bisection brackets the last passing coarse value")
    if doc["margin"] is None:
        _say(f"margin     none: {doc['key']} = {start:g}{u} already fails" if not doc.get("stopped")
             else "margin     none (see stopped)")
    elif doc["all_pass"]:
        _say(f"margin     {'<=' if down else '>='} {doc['margin']:g}{u} (every coarse value passes)")
    elif doc["bracket"] is None:
        _say(f"margin     {doc['margin']:g}{u} ({end:g} passes; not monotone before it)")
    else:
        a, b = doc["bracket"]
        _say(f"margin     {a:.6g}{u} (passes; {b:.6g}{u} fails)")
    if out:
        _say(f"results    {out}")
