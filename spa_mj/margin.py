"""``spa-mj margin``: the largest value of a key for which a metric stays within a limit.

::

    spa-mj margin SCENARIO --key plant.backlash --metric rms_error_ss --limit 0.05 --range 0,0.02

The search (docs/margins.md):

1. **Validate everything first**: the options, the key (a real-valued key of
   the scenario), and every value of the coarse grid through the normal
   scenario validation, the engine's checks and a trial assembly. A bad input
   is one line and exit status 2 before any run.
2. **Coarse grid**: ``--coarse N`` (default 7) evenly spaced values from LO
   to HI are run. A value *passes* when its run neither diverged (nor lost
   track) nor failed, and its metric is a finite number ``<= limit``.
   The search is **monotone** when the coarse pattern is passes followed by
   failures (the threshold is bracketed once). When it is not, the output
   says so (``monotone: false``) and the bisection brackets the *last*
   passing coarse value and the failing one after it; ``first_failure``
   then names the smallest failing coarse value, below which every coarse
   value passed.
3. **Bisection** of that bracket ``[a, b]`` (``a`` passes, ``b`` fails) to
   ``b - a <= tol``; the margin is the last passing value ``a``. ``--tol``
   is absolute, in the key's units; default 1 % of ``HI - LO``.

``margin`` is ``null`` when LO itself fails; ``HI`` with ``all_pass: true``
when every coarse value passes (the margin is then at least HI).
``--direction down`` searches the other way: the smallest value, from HI
down, that still passes (e.g. how much softer the spring may be).

A relative limit ``--limit 10x`` is 10 times the metric of the *reference
run*: the scenario as given (with ``--set``), its key unchanged, run first.

Keys whose engine demands whole multiples (``sim.control_period`` on MuJoCo
must be a whole number of ``sim.timestep``) are snapped: every value tried is
rounded to a multiple of ``--snap`` (default: ``sim.timestep`` for
``sim.control_period`` and ``sim.record_dt`` on MuJoCo, else none) and the
tolerance is at least one snap step.

Runs go through :func:`spa_mj.sweep.execute` (the coarse grid on
``--workers`` with ``--executor``; the bisection one run at a time in this
process). With ``--out DIR`` the folder holds ``margin.json`` and one
complete results folder per evaluation under ``runs/``; without it the runs'
folders are written to a private temporary folder that is removed at the end.

Exit status: 0 when the search completed, 1 when an evaluation failed (it
raised) or the reference run of a relative limit did not give a number, 2
bad input.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import time
from pathlib import Path

from .errors import ScenarioError

__all__ = ["METRICS", "DEFAULT_COARSE", "TOL_FRACTION", "add_arguments", "run", "search", "passes",
           "parse_range", "parse_limit", "MarginProblem"]

METRICS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "peak_abs_u", "control_energy",
           "saturated_fraction")
"""Scalar metrics of metrics.json a margin can bound (docs/equations.md §8; all >= 0)."""

DEFAULT_COARSE = 7
"""Values on the coarse grid (LO and HI included)."""

COARSE_RANGE = (3, 33)
TOL_FRACTION = 0.01
"""Default ``--tol``: this fraction of ``HI - LO``."""

_SNAPPED = ("sim.control_period", "sim.record_dt")


class MarginProblem(ScenarioError):
    """A bad margin input (one line, exit 2)."""


# ------------------------------------------------------------- the search


def passes(ev: dict, limit: float) -> bool:
    """An evaluation passes: status ``ok`` and a finite metric ``<= limit``."""
    m = ev.get("metric")
    return ev.get("status") == "ok" and m is not None and math.isfinite(m) and m <= limit


def _snap(v: float, q: float | None, lo: float, hi: float) -> float:
    if not q:
        return v
    s = round(v / q) * q
    return min(max(s, lo), hi)


def search(evaluate, lo: float, hi: float, limit: float, tol: float, coarse: int = DEFAULT_COARSE,
           snap: float | None = None, evaluate_many=None, direction: str = "up") -> dict:
    """The coarse grid, the monotonicity check and the bisection (no I/O of its own).

    ``direction="up"`` (default) looks for the largest passing value,
    starting from LO; ``"down"`` for the smallest, starting from HI (the
    same search on the mirrored key ``lo + hi - value``: "LO" and "HI" below
    then read "HI" and "LO", and ``first_failure`` is the largest failing
    coarse value).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(value, stage) -> dict`` with at least ``status`` ("ok",
        "diverged", "failed" or "invalid") and ``metric`` (float or None).
    lo, hi : float
        The range, ``lo < hi`` (key units).
    limit : float
        The largest acceptable metric.
    tol : float
        Stop when the bracket is at most this wide (key units), ``> 0``.
    coarse : int
        Coarse-grid size, >= 3.
    snap : float, optional
        Round every value to a multiple of ``snap``.
    evaluate_many : callable, optional
        ``evaluate_many(values) -> list of dicts`` for the coarse grid (e.g.
        in parallel); default: :func:`evaluate` on each value in turn.

    Returns
    -------
    dict
        ``coarse`` (the values), ``monotone``, ``metric_monotone`` (the metric
        non-decreasing over the passing-or-ok coarse values), ``margin``,
        ``bracket`` (``[a, b]`` or None), ``all_pass``, ``first_failure``,
        ``evaluations`` (every evaluation in order, each with ``value``,
        ``stage``, ``pass``).
    """
    if direction == "down":
        def mirror(v):
            return lo + hi - v

        res = search(lambda v, stage: evaluate(mirror(v), stage), lo, hi, limit, tol, coarse, snap,
                     evaluate_many and (lambda vs: evaluate_many([mirror(v) for v in vs])))
        for name in ("margin", "first_failure"):
            if res[name] is not None:
                res[name] = mirror(res[name])
        res["coarse"] = [mirror(v) for v in res["coarse"]]
        res["bracket"] = None if res["bracket"] is None else [mirror(v) for v in res["bracket"]]
        for e in res["evaluations"]:
            e["value"] = mirror(e["value"])
        return res
    if direction != "up":
        raise ValueError(f"direction must be 'up' or 'down', got {direction!r}")
    values = _coarse_values(lo, hi, coarse, snap)
    evs = evaluate_many(values) if evaluate_many else [evaluate(v, "coarse") for v in values]
    evals = []
    for v, ev in zip(values, evs, strict=True):
        evals.append({"value": v, "stage": "coarse", **ev, "pass": passes(ev, limit)})
    pattern = [e["pass"] for e in evals]
    k = sum(1 for _ in _prefix(pattern))
    monotone = not any(pattern[k:])
    oks = [e["metric"] for e in evals if e["status"] == "ok" and e["metric"] is not None]
    metric_monotone = all(b >= a for a, b in zip(oks, oks[1:], strict=False))
    fails = [e["value"] for e in evals if not e["pass"]]
    out = {"coarse": values, "monotone": monotone, "metric_monotone": metric_monotone,
           "first_failure": fails[0] if fails else None, "all_pass": all(pattern), "bracket": None}
    if not pattern[0]:
        out["margin"] = None
    elif pattern[-1]:
        out["margin"] = hi
    else:
        last = max(i for i, p in enumerate(pattern) if p)
        a, b = values[last], values[last + 1]
        while b - a > tol:
            m = _snap(0.5 * (a + b), snap, lo, hi)
            if m <= a or m >= b:  # the snap grid is exhausted
                break
            ev = evaluate(m, "bisect")
            ok = passes(ev, limit)
            evals.append({"value": m, "stage": "bisect", **ev, "pass": ok})
            a, b = (m, b) if ok else (a, m)
        out["margin"], out["bracket"] = a, [a, b]
    out["evaluations"] = evals
    return out


def _prefix(pattern):
    for p in pattern:
        if not p:
            return
        yield p


def _coarse_values(lo, hi, n, snap):
    vals = [lo + (hi - lo) * i / (n - 1) for i in range(n)]
    vals[-1] = hi
    vals = [_snap(v, snap, lo, hi) for v in vals]
    out = []
    for v in vals:
        if not out or v > out[-1]:
            out.append(v)
    return out


def bisection_steps(lo, hi, tol, coarse) -> int:
    """Bisection steps a bracket of one coarse step needs to reach ``tol``."""
    step = (hi - lo) / (coarse - 1)
    return max(0, math.ceil(math.log2(step / tol))) if step > tol else 0


# ------------------------------------------------------------- parsing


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
        raise MarginProblem(f"--key: unknown key '{key[:80]}' for this scenario (docs/scenario.md lists the keys)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MarginProblem(f"--key {key}: not a real-valued key (its value is {str(value)[:40]!r})")
    if isinstance(value, int):
        raise MarginProblem(f"--key {key}: an integer key; the margin bisects real values")
    return float(value)


# ------------------------------------------------------------- the command


def add_arguments(p) -> None:
    """The options of ``spa-mj margin``."""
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
    p.add_argument("--out", help="folder for margin.json and every evaluation's results folder (default: none)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def _options(args):
    """Every check of the options and the scenario, before anything runs."""
    from . import stepcheck
    from .engines import check_supported
    from .scenario import load_scenario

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
        check_supported(sc)
        problem = stepcheck.refinement_problem(sc.plant.model, sc.sim)
        if problem is not None:
            raise ScenarioError(problem)
        return sc

    from .assemble import assemble

    for v in values:
        try:
            assemble(scenario_at(v))
        except ScenarioError as exc:
            raise MarginProblem(f"--range: {args.key} = {v:g}: {exc}") from None
    if relative:
        check_supported(base)
        assemble(base)
    return dict(lo=lo, hi=hi, limit=limit, relative=relative, coarse=coarse, workers=workers, tol=tol,
                snap=snap, base=base, given=given, scenario_at=scenario_at)


class _Runner:
    """Runs evaluations through :func:`spa_mj.sweep.execute` into ``runs/`` of a folder."""

    def __init__(self, folder: Path, key: str, metric: str, scenario_at, progress):
        self.folder, self.key, self.metric, self.scenario_at = folder, key, metric, scenario_at
        self.progress = progress
        self.index = 0
        self.cache: dict[float, dict] = {}

    def _job(self, value: float, sc):
        from .sweep import point_id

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
        self.progress.update("failed" if ev["status"] in ("failed", "invalid") else ev["status"])
        self.cache[value] = ev
        return ev

    def _metrics(self, row):
        try:
            return json.loads((self.folder / row["folder"] / "metrics.json").read_text(encoding="utf-8"))
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def many(self, values, workers: int, executor: str) -> list[dict]:
        from .sweep import execute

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
        from .sweep import execute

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
    from .progress import Progress
    from .results import study_folder
    from .studyplots import METRIC_UNITS, key_unit

    o = _options(args)
    executor = args.executor or ("serial" if o["workers"] == 1 else "process")
    t0 = time.monotonic()
    steps = bisection_steps(o["lo"], o["hi"], o["tol"], o["coarse"])
    total = len(_coarse_values(o["lo"], o["hi"], o["coarse"], o["snap"])) + steps + (1 if o["relative"] else 0)
    if args.out:
        ctx = study_folder(args.out, kind="margin", files=("margin.json",))
    else:
        ctx = tempfile.TemporaryDirectory(prefix="spa-mj-margin-")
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
               "metric_unit": METRIC_UNITS.get(args.metric, ""), "limit": limit,
               "limit_spec": args.limit.strip(), "reference": reference, "range": [o["lo"], o["hi"]],
               "tolerance": o["tol"], "snap": o["snap"], "scenario": o["base"].source,
               "engine": o["base"].sim.engine, "controller": o["base"].controller.kind, "direction": args.direction,
               "margin": res["margin"], "all_pass": res["all_pass"], "monotone": res["monotone"],
               "metric_monotone": res["metric_monotone"], "first_failure": res["first_failure"],
               "bracket": res["bracket"], "coarse": res["coarse"], "evaluations": res["evaluations"],
               "wall_time_s": time.monotonic() - t0}
        if not args.out:
            for ev in doc["evaluations"]:
                ev.pop("folder", None)
            if reference:
                reference.pop("folder", None)
        text = json.dumps(doc, indent=2, allow_nan=False)
        if args.out:
            from .folders import write_text_atomic

            write_text_atomic(folder / "margin.json", text + "\n")
    if args.json:
        print(text)
    else:
        _report(doc, args.out)
    failed = any(e["status"] == "failed" for e in doc["evaluations"])
    return 1 if failed else 0


def _report(doc: dict, out) -> None:
    from .cli import _say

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
    _say(f"{'value':>14}  {'stage':<7} {'status':<9} {doc['metric']:>14}  pass")
    for e in doc["evaluations"]:
        m = "n/a" if e["metric"] is None else f"{e['metric']:.6g}"
        _say(f"{e['value']:>14.6g}  {e['stage']:<7} {e['status']:<9} {m:>14}  {'yes' if e['pass'] else 'no'}")
    if not doc["monotone"]:
        _say(f"NOT MONOTONE on the coarse grid: a value fails at {doc['first_failure']:g}{u} before a passing one; "
             "the bisection brackets the last passing coarse value")
    if doc["margin"] is None:
        _say(f"margin     none: {doc['key']} = {start:g}{u} already fails")
    elif doc["all_pass"]:
        _say(f"margin     {'<=' if down else '>='} {doc['margin']:g}{u} (every coarse value passes)")
    elif doc["bracket"] is None:
        _say(f"margin     {doc['margin']:g}{u} ({end:g} passes; not monotone before it)")
    else:
        a, b = doc["bracket"]
        _say(f"margin     {a:.6g}{u} (passes; {b:.6g}{u} fails)")
    if out:
        _say(f"results    {out}")
