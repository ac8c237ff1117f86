"""The shipped tuning studies' failed SPA and full_rbf trials, rerun through the run pipeline's verdicts.

Run from the repository root::

    python experiments/verdicts/rerun_trials.py --workers 2

Measured cost: 162 variant runs (round 1: 10 spa and 10 full_rbf trials,
120 runs; round 2: 7 full_rbf trials, 42 runs; round 2's spa study has no
failed trial) in 50 min of wall time on a loaded 2-core machine (load
average 6 to 7), as three invocations each resuming the last: round 1 in
44 min, round 2 in 7 min. One SPA run refined to h/8 is 1 + 2 + 4 + 8 = 15
times a 3 s run: about 40 s alone, 55 to 110 s under that load; a full_rbf
run, lost and refined once, 10 to 25 s. That is past a 45 min budget;
``--rounds 1`` alone (44 min) is within it. Do not ``nice`` it on a loaded
machine: at nice 10 each worker got a quarter of a core.

The shipped tuning studies (experiments/tune/{spa,full_rbf}.toml, round 1;
experiments/tune/limit10/{spa,full_rbf}.toml, round 2 under a 10 N m torque
limit) scored every trial at MuJoCo's default step (RK4, h = 2e-5 s), and a
trial whose run on some variant lost the reference or diverged was told to the
sampler as +inf (its ``variant_status`` says ``diverged`` for both). This
script takes every trial of ``results/trials_<kind>.csv`` whose ``status`` is
not ``ok``, rebuilds each of its variants' scenarios exactly as the study did
(:meth:`spa_mj.studies.tune.spec.TuneSpec.scenario` with the trial's parameter
columns and the file's variants), and runs every variant through
:func:`spa_mj.run.pipeline.run` at the defaults (MuJoCo, ``sim.refine =
"auto"``: a run in doubt is rerun at h/2, h/4, h/8 until two successive steps
agree with a quiet sentinel, else ``unresolved``). Each variant is also asked
of the analytic engine (Radau); a scenario it refuses (drive or load
friction: every variant of these files has some) is recorded ``not run`` with
the refusal.

Outputs (in ``--out``, default experiments/verdicts):

- ``trial_verdicts.csv``: one row per (round, kind, trial, variant): the old
  variant status, the new status and its reason, ``timestep_used``,
  ``refinements``, ``rms_error_ss`` (rad), the sentinel, every attempt
  (step, status), the wall time (s, on this machine's load) and the analytic
  engine's status or ``not run``.
- ``trial_verdicts.json``: the counts per round and kind (variant verdicts
  that went from lost/diverged to ok, to unresolved, or stayed
  lost/diverged; the variants that were ok before and what they are now),
  the same per trial, and every trial's old and new verdict.

A trial's new verdict: ``ok`` only if all its variants are ok;
``lost_or_diverged`` if any variant lost track or diverged on resolved numerics
(a definite verdict against those gains whatever the other variants say);
else ``unresolved`` if any variant is; else ``failed``. ``tune_status`` in the
JSON is the status ``spa-mj tune`` now gives the trial (the worst variant in
the order ok < lost_track < diverged < unresolved < failed).

Both files are replaced (atomically) after every finished run, so an
interrupted invocation leaves complete files covering the runs done, and the
JSON says what is pending (``complete``, ``variant_runs_pending``,
``trials.pending``). A later invocation into the same ``--out`` resumes: it
keeps every row there and runs only the variants without one (``--redo``
reruns the selected ones). ``--rounds 1`` and ``--kinds spa`` select a subset.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROUNDS = {
    1: ROOT / "experiments" / "tune",
    2: ROOT / "experiments" / "tune" / "limit10",
}
"""Round -> folder of the tuning files (``<kind>.toml``) and ``results/trials_<kind>.csv``."""
KINDS = ("spa", "full_rbf")
BAD = ("lost_track", "diverged")
_RANK = {"ok": 0, "lost_track": 1, "diverged": 2, "unresolved": 3, "failed": 4}

FIELDS = ["round", "kind", "trial", "variant", "old_status", "old_rms_error_ss", "new_status", "new_status_reason",
          "timestep_used", "refinements", "resolved", "sentinel", "rms_error_ss", "attempts", "wall_time_s",
          "analytic_status", "analytic_reason", "analytic_rms_error_ss"]


class InputError(Exception):
    """Bad command-line input or a missing or malformed trials file (one line, exit 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage block
        raise InputError(f"rerun_trials.py: {message}")


def _paths(rnd: int, kind: str) -> tuple[Path, Path]:
    folder = ROUNDS[rnd]
    return folder / f"{kind}.toml", folder / "results" / f"trials_{kind}.csv"


def read_trials(rnd: int, kind: str) -> list[dict]:
    """The not-ok trials of one study: ``[{trial, params, old: [variant status], old_rms: [...]}, ...]``.

    Raises
    ------
    InputError
        The tuning file or its trials.csv is missing, or a row lacks a parameter column.
    """
    toml, table = _paths(rnd, kind)
    for p in (toml, table):
        if not p.is_file():
            raise InputError(f"rerun_trials.py: {p}: no such file")
    with open(table, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for row in rows:
        if row.get("status") == "ok":
            continue
        try:
            params = {k: float(v) for k, v in row.items() if k.startswith("controller.")}
            old = row["variant_status"].split(";")
            old_rms = [row.get(f"rms_error_ss[v{i}]") or "" for i in range(len(old))]
            number = int(row["number"])
        except (KeyError, ValueError, AttributeError) as exc:
            raise InputError(f"rerun_trials.py: {table}: trial row {row.get('number')!r} is malformed "
                             f"({type(exc).__name__}: {exc})") from None
        if not params:
            raise InputError(f"rerun_trials.py: {table}: no controller.* parameter columns")
        out.append({"trial": number, "params": params, "old": old, "old_rms": old_rms})
    return out


_SPECS: dict = {}


def _spec(path: str):
    from spa_mj.studies.tune.spec import load_tuning

    if path not in _SPECS:
        _SPECS[path] = load_tuning(path)
    return _SPECS[path]


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def run_variant(job: dict) -> dict:
    """Run one variant of one trial on MuJoCo (the pipeline's defaults) and ask the analytic engine.

    Parameters
    ----------
    job : dict
        ``round, kind, trial, variant, toml, params, old_status, old_rms``.

    Returns
    -------
    dict
        One row of ``trial_verdicts.csv`` (``FIELDS``).
    """
    from spa_mj.infra.errors import ScenarioError
    from spa_mj.run.pipeline import run

    spec = _spec(job["toml"])
    variant = spec.variants[job["variant"]]
    label = f"{job['toml']} trial {job['trial']} variant {job['variant']}"
    row = {k: job[k] for k in ("round", "kind", "trial", "variant", "old_status")}
    row["old_rms_error_ss"] = job["old_rms"]
    t0 = time.perf_counter()
    try:
        sc = spec.scenario(job["params"], variant, label)
        m = run(sc).metrics
        num = m["numerics"]
        row.update(new_status=m["status"], new_status_reason=m.get("status_reason") or "",
                   timestep_used=_fmt(num["timestep_used"]), refinements=num["refinements"],
                   resolved=num["resolved"], sentinel=_fmt(num["sentinel"]), rms_error_ss=_fmt(m.get("rms_error_ss")),
                   attempts="; ".join(f"{a['timestep']:g} s {a['status']}" for a in num["attempts"]))
    except Exception as exc:  # a refused combination or a run that raised: the study's "failed"
        row.update(new_status="failed", new_status_reason=f"{type(exc).__name__}: {exc}"[:300], timestep_used="",
                   refinements="", resolved="", sentinel="", rms_error_ss="", attempts="")
    row["wall_time_s"] = f"{time.perf_counter() - t0:.2f}"
    try:
        asc = spec.scenario(job["params"], {**variant, "sim.engine": "analytic"}, label + " (analytic)")
    except ScenarioError as exc:
        row.update(analytic_status="not run", analytic_reason=str(exc).removeprefix(f"{label} (analytic): ")[:200],
                   analytic_rms_error_ss="")
    else:
        try:
            am = run(asc).metrics
            row.update(analytic_status=am["status"], analytic_reason=am.get("status_reason") or "",
                       analytic_rms_error_ss=_fmt(am.get("rms_error_ss")))
        except Exception as exc:
            row.update(analytic_status="failed", analytic_reason=f"{type(exc).__name__}: {exc}"[:200],
                       analytic_rms_error_ss="")
    return row


def trial_verdict(statuses: list[str]) -> str:
    """A trial's verdict from its variants' statuses (see the module docstring)."""
    if all(s == "ok" for s in statuses):
        return "ok"
    if any(s in BAD for s in statuses):
        return "lost_or_diverged"
    if any(s == "unresolved" for s in statuses):
        return "unresolved"
    return "failed"


def summarise(rows: list[dict], trials: dict) -> dict:
    """The counts of ``trial_verdicts.json`` from the rows done so far (``trials``: (round, kind) -> read_trials).

    Every study is listed; ``variant_runs_pending`` counts the variants of its
    not-ok trials that have no row yet, and a trial with a pending variant is
    counted under ``trials_pending``, not under a verdict.
    """
    done: dict = {}
    for r in rows:
        done.setdefault((int(r["round"]), r["kind"], int(r["trial"])), {})[int(r["variant"])] = r
    out = {"definitions": {
        "variant": "old status (default step, MuJoCo; 'diverged' then covered a lost reference too) -> new status "
                   "(run pipeline, refinement on)",
        "trial": "ok only if all variants are ok; lost_or_diverged if any variant lost track or diverged on "
                 "resolved numerics; else unresolved if any variant is; else failed",
        "tune_status": "the worst variant status in the order ok < lost_track < diverged < unresolved < failed "
                       "(what spa-mj tune now records)"},
        "complete": True, "studies": []}
    for (rnd, kind), ts in sorted(trials.items(), key=lambda kv: (kv[0][0], KINDS.index(kv[0][1]))):
        rs, per_trial, pending_runs = [], [], 0
        for t in ts:
            got = done.get((rnd, kind, t["trial"]), {})
            rs.extend(got[i] for i in sorted(got))
            pending_runs += len(t["old"]) - len(got)
            if len(got) < len(t["old"]):
                continue
            st = [got[i]["new_status"] for i in range(len(t["old"]))]
            per_trial.append({"trial": t["trial"], "params": t["params"], "old_variant_status": t["old"],
                              "new_variant_status": st, "verdict": trial_verdict(st),
                              "tune_status": max(st, key=_RANK.__getitem__)})
        bad = [r for r in rs if r["old_status"] != "ok"]
        good = [r for r in rs if r["old_status"] == "ok"]
        tv = [t["verdict"] for t in per_trial]
        out["complete"] = out["complete"] and pending_runs == 0
        out["studies"].append({
            "round": rnd, "kind": kind, "tuning_file": str(_paths(rnd, kind)[0].relative_to(ROOT)),
            "trials_not_ok_before": len(ts), "variant_runs_done": len(rs), "variant_runs_pending": pending_runs,
            "variants_lost_or_diverged_before": {
                "n": len(bad),
                "to_ok": sum(r["new_status"] == "ok" for r in bad),
                "to_unresolved": sum(r["new_status"] == "unresolved" for r in bad),
                "stayed_lost_or_diverged": sum(r["new_status"] in BAD for r in bad),
                "to_failed": sum(r["new_status"] == "failed" for r in bad)},
            "variants_ok_before": {
                "n": len(good),
                "stayed_ok": sum(r["new_status"] == "ok" for r in good),
                "to_unresolved": sum(r["new_status"] == "unresolved" for r in good),
                "to_lost_or_diverged": sum(r["new_status"] in BAD for r in good),
                "to_failed": sum(r["new_status"] == "failed" for r in good)},
            "new_variant_status": {s: n for s in _RANK if (n := sum(r["new_status"] == s for r in rs))},
            "trials": {"to_ok": tv.count("ok"), "to_unresolved": tv.count("unresolved"),
                       "stayed_lost_or_diverged": tv.count("lost_or_diverged"), "to_failed": tv.count("failed"),
                       "pending": len(ts) - len(per_trial)},
            "analytic": {s: n for s in sorted({r["analytic_status"] for r in rs})
                         if (n := sum(r["analytic_status"] == s for r in rs))},
            "wall_time_s": round(sum(float(r["wall_time_s"]) for r in rs), 1),
            "per_trial": per_trial,
        })
    return out


def _csv_text(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=FIELDS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in FIELDS})
    return buf.getvalue()


def _args(argv):
    p = _Parser(description=__doc__.splitlines()[0])
    p.add_argument("--workers", type=int, default=2, help="processes running variants at once (default 2)")
    p.add_argument("--rounds", default="1,2", help="comma-separated rounds: 1 (experiments/tune), 2 (limit10)")
    p.add_argument("--kinds", default=",".join(KINDS), help="comma-separated: spa, full_rbf")
    p.add_argument("--redo", action="store_true",
                   help="rerun the selected rounds and kinds even where rows exist (default: resume)")
    p.add_argument("--out", default=str(ROOT / "experiments" / "verdicts"), help="folder of the outputs")
    a = p.parse_args(argv)
    if not 1 <= a.workers <= (os.cpu_count() or 1) * 4:
        raise InputError(f"rerun_trials.py: --workers must be an integer from 1 to {(os.cpu_count() or 1) * 4}, "
                         f"got {a.workers}")
    try:
        rounds = sorted({int(x) for x in a.rounds.split(",") if x.strip()})
    except ValueError:
        raise InputError(f"rerun_trials.py: --rounds must list 1 and/or 2, got {a.rounds[:40]!r}") from None
    if not rounds or any(r not in ROUNDS for r in rounds):
        raise InputError(f"rerun_trials.py: --rounds must list 1 and/or 2, got {a.rounds[:40]!r}")
    kinds = [k.strip() for k in a.kinds.split(",") if k.strip()]
    if not kinds or any(k not in KINDS for k in kinds):
        raise InputError(f"rerun_trials.py: --kinds must list spa and/or full_rbf, got {a.kinds[:40]!r}")
    out = Path(a.out)
    if not out.is_dir():
        raise InputError(f"rerun_trials.py: --out {str(out)[:80]}: no such folder")
    return a.workers, rounds, kinds, a.redo, out


def _old_rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if rows and set(rows[0]) != set(FIELDS):
        raise InputError(f"rerun_trials.py: {path}: not a trial_verdicts table (columns differ); use another --out")
    return rows


def _key(r) -> tuple:
    return int(r["round"]), r["kind"], int(r["trial"]), int(r["variant"])


def _write(out: Path, rows: list[dict], trials: dict, invocation: dict) -> dict:
    """Replace both outputs (atomically) with ``rows`` and their counts; return the JSON document."""
    from spa_mj.infra.durable import write_text_atomic

    rows = sorted(rows, key=lambda r: (int(r["round"]), KINDS.index(r["kind"]), int(r["trial"]), int(r["variant"])))
    doc = summarise(rows, trials)
    doc["invocation"] = invocation
    write_text_atomic(out / "trial_verdicts.csv", _csv_text(rows))
    write_text_atomic(out / "trial_verdicts.json", json.dumps(doc, indent=2) + "\n")
    return doc


def main(argv=None) -> int:
    try:
        workers, rounds, kinds, redo, out = _args(argv)
        trials = {(r, k): read_trials(r, k) for r in ROUNDS for k in KINDS}
        have = {_key(r): r for r in _old_rows(out / "trial_verdicts.csv")}
    except InputError as exc:
        print(str(exc)[:300], file=sys.stderr)
        return 2
    if redo:
        have = {k: r for k, r in have.items() if not (k[0] in rounds and k[1] in kinds)}
    jobs = []
    for rnd in rounds:
        for kind in kinds:
            toml = str(_paths(rnd, kind)[0].relative_to(ROOT))
            for t in trials[(rnd, kind)]:
                for i, old in enumerate(t["old"]):
                    if (rnd, kind, t["trial"], i) not in have:
                        jobs.append({"round": rnd, "kind": kind, "trial": t["trial"], "variant": i, "toml": toml,
                                     "params": t["params"], "old_status": old, "old_rms": t["old_rms"][i]})
    # full_rbf's runs are cheap (its sentinel is 0: only lost runs refine), SPA's go down the whole ladder:
    # the cheap ones first, then trial by trial, so an interrupted invocation has whole trials of both
    jobs.sort(key=lambda j: (j["kind"] == "spa", j["round"], j["trial"], j["variant"]))
    print(f"{len(jobs)} variant runs to do ({len(have)} rows already in {out / 'trial_verdicts.csv'} kept), "
          f"{workers} workers", flush=True)
    os.chdir(ROOT)  # the tuning files' relative paths
    t0 = time.perf_counter()
    invocation = {"rounds": rounds, "kinds": kinds, "workers": workers, "variant_runs": len(jobs)}
    rows = dict(have)
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(run_variant, j) for j in jobs]  # in trial order: trials complete one by one
        for k, f in enumerate(as_completed(futures), 1):
            r = f.result()
            rows[_key(r)] = r
            # both files after every run: an interrupted invocation leaves complete files, and the next resumes
            _write(out, list(rows.values()), trials, {**invocation, "elapsed_s": round(time.perf_counter() - t0, 1)})
            print(f"[{k}/{len(jobs)} {time.perf_counter() - t0:7.0f} s] round {r['round']} {r['kind']} trial "
                  f"{r['trial']} v{r['variant']}: {r['old_status']} -> {r['new_status']} "
                  f"({r['attempts'] or r['new_status_reason'][:80]}; {r['wall_time_s']} s)", flush=True)
    doc = _write(out, list(rows.values()), trials, {**invocation, "elapsed_s": round(time.perf_counter() - t0, 1)})
    for s in doc["studies"]:
        b, t = s["variants_lost_or_diverged_before"], s["trials"]
        print(f"round {s['round']} {s['kind']}: {s['trials_not_ok_before']} trials, {b['n']} lost/diverged variants "
              f"-> {b['to_ok']} ok, {b['to_unresolved']} unresolved, {b['stayed_lost_or_diverged']} still "
              f"lost/diverged; trials -> {t['to_ok']} ok, {t['to_unresolved']} unresolved, "
              f"{t['stayed_lost_or_diverged']} lost/diverged, {t['pending']} pending "
              f"({s['variant_runs_pending']} variant runs pending)")
    print(f"elapsed {doc['invocation']['elapsed_s']} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
