"""``spa-mj``: the command line of INTERFACES.md.

Exit status: 0 success, 2 bad input (file, key, value: one line, no
traceback, nothing written), 1 a run that failed or diverged.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = ["main"]


class UsageError(Exception):
    """Bad input detected by the command line itself (exit 2)."""


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spa-mj",
        description="Validation testbed for the SPA-RBF controller of Yang and Liu (2018) on a coupled motor drive.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("simulate", help="run one scenario and write its results folder")
    sim.add_argument("scenario", nargs="?", help="scenario TOML file (default: the built-in paper defaults)")
    sim.add_argument("--engine", choices=("analytic", "mujoco"), help="override sim.engine")
    sim.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override one key by dotted path, e.g. --set sim.t_final=5 (repeatable)")
    sim.add_argument("--out", help="results folder (default: results/<scenario>-<engine>)")
    sim.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    lin = sub.add_parser("linearize", help="cross-check the linearizations and the Hurwitz choice of c1..c3")
    lin.add_argument("scenario", nargs="?", help="scenario TOML file (default: the paper defaults)")
    lin.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override one key by dotted path (repeatable)")
    lin.add_argument("--json", action="store_true", help="print only the JSON document on stdout")
    lin.add_argument("--out", help="folder for linearize.json and the Bode figure")
    rep = sub.add_parser("reproduce", help="reproduce the paper's simulation section and report its claims")
    rep.add_argument("--engine", choices=("analytic", "mujoco"), default="analytic")
    rep.add_argument("--quick", action="store_true", help="5 s runs instead of the paper's 20 s")
    rep.add_argument("--out", default="results/reproduce", help="study folder (default: results/reproduce)")
    rep.add_argument("--no-plots", action="store_true")

    swp = sub.add_parser("sweep", help="run a grid or random study over scenario keys (resumable)")
    swp.add_argument("sweep", help="sweep TOML file")
    swp.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    swp.add_argument("--executor", choices=("process", "serial"), default="process")
    swp.add_argument("--out", help="study folder (default: results/sweep-<file>)")
    swp.add_argument("--plots", action="store_true", help="write figures for every point")

    ben = sub.add_parser("bench", help="measure the performance ratios (controller, analytic, MuJoCo)")
    ben.add_argument("--quick", action="store_true", help="shorter measurements")
    return p


def _load(args):
    from .scenario import load_scenario

    overrides = list(args.overrides)
    if getattr(args, "engine", None):
        overrides.append(f"sim.engine={args.engine}")
    return load_scenario(args.scenario, overrides)


def _default_out(args, sc) -> Path:
    stem = Path(args.scenario).stem if args.scenario else "defaults"
    return Path("results") / f"{stem}-{sc.sim.engine}"


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, list):
        return f"[{len(v)} values, |.|max = {max(abs(x) for x in v):.4g}]"
    return f"{v:.6g}{unit}"


def cmd_simulate(args) -> int:
    from .assemble import assemble
    from .engines import simulate
    from .results import check_replaceable, write_results

    sc = _load(args)
    out = Path(args.out) if args.out else _default_out(args, sc)
    check_replaceable(out)  # refuse before a long run, not after it
    record = simulate(assemble(sc))
    doc = write_results(record, sc, out, plots=not args.no_plots)
    print(f"scenario   {sc.source}")
    print(f"engine     {record.engine}   controller {record.controller}   "
          f"t_final {sc.sim.t_final:g} s   wall {record.wall_time_s:.2f} s   steps {record.steps}")
    print(f"rms e (t >= {sc.sim.t_steady:g} s)  {_fmt(doc['rms_error_ss'], ' rad')}")
    print(f"max |e| (steady)   {_fmt(doc['max_error_ss'], ' rad')}")
    print(f"IAE                {_fmt(doc['iae'], ' rad s')}")
    print(f"max |u|            {_fmt(doc['max_abs_u'], ' N m')}")
    print(f"int u^2 dt         {_fmt(doc['control_energy'], ' N^2 m^2 s')}")
    print(f"final adaptive     {_fmt(doc['final_adaptive'])}")
    print(f"results            {out}")
    if record.diverged:
        print(f"DIVERGED at t = {record.diverged_at:.6g} s: {record.reason}")
        return 1
    return 0


def cmd_linearize(args) -> int:
    from . import linearize

    sc = _load(args)
    return linearize.main(sc, as_json=args.json, out=Path(args.out) if args.out else None)


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce
    from .results import check_replaceable

    check_replaceable(args.out, marker="summary.json")
    rows = reproduce(args.out, engine=args.engine, quick=args.quick, plots=not args.no_plots)
    print(f"report     {Path(args.out) / 'report.md'}")
    return 1 if any(r["diverged"] for r in rows) else 0


def cmd_sweep(args) -> int:
    from .sweep import run_sweep

    if args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    out = Path(args.out) if args.out else Path("results") / f"sweep-{Path(args.sweep).stem}"
    rows = run_sweep(args.sweep, out, workers=args.workers, executor=args.executor, plots=args.plots)
    failed = [r for r in rows if r["status"] == "failed"]
    diverged = sum(r["status"] == "diverged" for r in rows)
    print(f"summary    {out / 'summary.csv'}   ({len(rows)} points, {diverged} diverged, {len(failed)} failed)")
    for r in failed:
        print(f"  point {r['index']} failed: {r['error']}")
    return 1 if failed else 0


def cmd_bench(args) -> int:
    from .bench import main as bench_main

    return bench_main(quick=args.quick)


COMMANDS = {
    "simulate": cmd_simulate,
    "linearize": cmd_linearize,
    "reproduce": cmd_reproduce,
    "sweep": cmd_sweep,
    "bench": cmd_bench,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``spa-mj``; returns the exit status."""
    from .engines import EngineError
    from .results import OutFolderError
    from .scenario import ScenarioError

    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except (ScenarioError, UsageError, OutFolderError) as exc:
        print(f"spa-mj: error: {exc}", file=sys.stderr)
        return 2
    except EngineError as exc:
        print(f"spa-mj: engine error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # e.g. an unwritable --out folder; nothing half-written is left
        print(f"spa-mj: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("spa-mj: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
