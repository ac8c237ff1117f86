"""The controller comparison: tune, evaluate held out, measure the implementable rate, write comparison.json.

    python experiments/tune/comparison.py [--out results/comparison] [--trials 48] [--seeds 0,1,2]
                                          [--stage all|tune|heldout|rate|margin|json] [--workers 2]
                                          [--only SETTING,...]

Every stage goes through the tool's own commands (``spa-mj tune``, the sweep
executors, ``spa-mj margin``) and resumes: a stage finds what an earlier
invocation left in ``--out`` and only runs what is missing, so the study can
be stopped and continued at any moment. The stages (docs/tuning.md):

``tune``
    ``spa-mj tune`` of each file under ``experiments/tune/comparison/<setting>/``
    with each TPE seed, ``--trials`` trials each, into ``OUT/tune/<setting>-<kind>-s<seed>``.
``heldout``
    Each study's ``best.toml`` on 20 s runs (steady window t >= 10 s) on two
    held-out plant sets, disjoint from the tuning variants: the tuning box
    (``--heldout-n`` plants, seed 2) and a wider box (extrapolation, seed 3).
``rate``
    Each study's ``best.toml`` in sampled control at the periods of
    :data:`spa_mj.studies.comparison.RATE_PERIODS` (10 µs to 1 ms) on the
    nominal plant (20 s runs).
``margin``
    ``spa-mj margin`` on ``sim.control_period`` of the best study (over the
    seeds) of each setting and kind: the largest period at which its nominal
    held-out metric stays within 10 %.
``json``
    ``experiments/tune/comparison.json`` from everything above
    (:func:`spa_mj.studies.comparison.build`), then ``spa-mj docs`` renders it.

The measured cost of every stage is recorded in comparison.json.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SETTINGS_DIR = HERE / "comparison"


def spa_mj(*args: str) -> int:
    """Run one ``spa-mj`` command (this interpreter's), echoing it; its exit status."""
    cmd = [sys.executable, "-m", "spa_mj.cli", *args]
    print("$ spa-mj " + " ".join(args), flush=True)
    return subprocess.run(cmd, cwd=ROOT).returncode


def trials_done(folder: Path) -> int:
    f = folder / "trials.csv"
    if not f.is_file():
        return 0
    with f.open(newline="") as fh:
        return sum(1 for row in csv.DictReader(fh) if row["state"] in ("COMPLETE", "FAIL"))


def stage_tune(plan, out: Path, trials: int, workers: int, cost: dict) -> None:
    for seed in plan.seeds:
        for setting in plan.settings:
            for kind in plan.kinds:
                folder = out / "tune" / f"{setting}-{kind}-s{seed}"
                missing = trials - trials_done(folder)
                if missing <= 0:
                    continue
                t0 = time.perf_counter()
                spa_mj("tune", str((SETTINGS_DIR / setting / f"{kind}.toml").relative_to(ROOT)), "--seed", str(seed),
                       "--trials", str(missing), "--workers", str(workers), "--executor", "process",
                       "--out", str(folder), "--quiet")
                cost.setdefault("tune", {})[folder.name] = cost.get("tune", {}).get(folder.name, 0.0) + \
                    time.perf_counter() - t0


def stage_runs(plan, out: Path, stage: str, workers: int, cost: dict) -> None:
    """The held-out or rate runs of every study with a best.toml, through the sweep executors."""
    from spa_mj.studies.comparison import heldout_jobs, rate_jobs
    from spa_mj.studies.executors import execute

    make = heldout_jobs if stage == "heldout" else rate_jobs
    jobs = []
    for seed in plan.seeds:
        for setting in plan.settings:
            for kind in plan.kinds:
                study = out / "tune" / f"{setting}-{kind}-s{seed}"
                if (study / "best.toml").is_file():
                    jobs += make(plan, study, out / stage / study.name)
    todo = [j for j in jobs if not (Path(j[3]) / "metrics.json").is_file()]
    print(f"{stage}: {len(jobs)} runs, {len(todo)} to run", flush=True)
    t0 = time.perf_counter()
    for row in execute(todo, workers=workers, executor="process"):
        print(f"  {row['folder']}: {row['status']}", flush=True)
    cost[stage] = cost.get(stage, 0.0) + time.perf_counter() - t0


def stage_margin(plan, out: Path, workers: int, cost: dict) -> None:
    from spa_mj.studies.comparison import margin_problems

    for name, scenario, limit in margin_problems(plan, out):
        folder = out / "margin" / name
        if (folder / "margin.json").is_file():
            continue
        t0 = time.perf_counter()
        spa_mj("margin", str(scenario), "--key", "sim.control_period", "--metric", "rms_error_ss",
               "--limit", repr(limit), "--range", f"{plan.margin_range[0]!r},{plan.margin_range[1]!r}",
               "--coarse", str(plan.margin_coarse), "--tol", repr(plan.margin_tol), "--workers", str(workers),
               "--executor", "process", "--out", str(folder), "--quiet")
        cost.setdefault("margin", {})[name] = time.perf_counter() - t0


def main(argv=None) -> int:
    from spa_mj.studies.comparison import Plan

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/comparison")
    ap.add_argument("--trials", type=int, default=48, help="trials per tuner seed (the standard: 48)")
    ap.add_argument("--seeds", default="0,1,2", help="TPE seeds, comma separated (the standard: 3)")
    ap.add_argument("--heldout-n", type=int, default=8, help="plants per held-out set")
    ap.add_argument("--stage", default="all", choices=("all", "tune", "heldout", "rate", "margin", "json"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--margins", default="", help="settings whose best laws get spa-mj margin on the control "
                                                  "period, comma separated (e.g. sampled); default none")
    ap.add_argument("--only", default="", help="run the stages for these settings only, comma separated "
                                               "(comparison.json still covers every setting); default all")
    args = ap.parse_args(argv)
    plan = Plan(seeds=tuple(int(s) for s in args.seeds.split(",")), trials=args.trials, heldout_n=args.heldout_n,
                margin_settings=tuple(s for s in args.margins.split(",") if s))
    only = tuple(s for s in args.only.split(",") if s) or plan.settings
    unknown = [s for s in only if s not in plan.settings]
    if unknown:
        ap.error(f"--only: unknown setting {unknown[0]!r}; one of {', '.join(plan.settings)}")
    # the plan the stages run (comparison.json is built from the whole plan)
    staged = dataclasses.replace(plan, settings=only,
                                 margin_settings=tuple(s for s in plan.margin_settings if s in only))
    out = (ROOT / args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cost_file = out / "cost.json"
    cost = json.loads(cost_file.read_text()) if cost_file.is_file() else {}

    def save():
        cost_file.write_text(json.dumps(cost, indent=1, sort_keys=True))

    try:
        if args.stage in ("all", "tune"):
            stage_tune(staged, out, args.trials, args.workers, cost)
        for stage in ("heldout", "rate"):
            if args.stage in ("all", stage):
                stage_runs(staged, out, stage, args.workers, cost)
        if args.stage in ("all", "margin"):
            stage_margin(staged, out, args.workers, cost)
    finally:
        save()
    from spa_mj.studies.comparison import build

    # the command that makes everything (each stage resumes, so without --stage it redoes nothing twice)
    given = list(argv if argv is not None else sys.argv[1:])
    for option in ("--stage", "--only"):
        while option in given:
            i = given.index(option)
            del given[i:i + 2]
    doc = build(plan, out, cost, command=" ".join(["python", "experiments/tune/comparison.py", *given]))
    target = HERE / "comparison.json"
    target.write_text(json.dumps(doc, indent=1, sort_keys=False) + "\n")
    print(f"wrote {target.relative_to(ROOT)}")
    keep_studies(out)
    from spa_mj.studies.comparison_report import figures

    for f in figures(doc, ROOT / "docs" / "figures"):
        print(f"wrote {f.relative_to(ROOT)}")
    return 0


def keep_studies(out: Path) -> None:
    """Copy each study's trials.csv and best.toml into docs/artefacts/comparison/ (committed)."""
    import shutil

    for study in sorted((out / "tune").glob("*-s*")):
        dest = ROOT / "docs" / "artefacts" / "comparison" / study.name
        for name in ("trials.csv", "best.toml"):
            if (study / name).is_file():
                dest.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(study / name, dest / name)


if __name__ == "__main__":
    sys.exit(main())
