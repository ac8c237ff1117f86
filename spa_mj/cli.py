"""``spa-mj``: the command line (README.md, docs/results.md).

Exit status: 0 success; 2 bad input (a file, key, value, option or output
folder: one line on stderr, checked before anything runs, nothing written);
1 a run that failed or diverged; 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

__all__ = ["main"]

from spa_mj.infra.console import MAX_WORKERS, UsageError, int_range, out_folder
from spa_mj.infra.console import line as _line
from spa_mj.infra.console import say as _say

class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line (exit 2 through :func:`main`)."""

    def error(self, message):
        raise UsageError(f"{message} (see {self.prog} --help)")


_workers = int_range(1, MAX_WORKERS)


_BENCH_GROUPS = ("step", "run", "threads", "eval", "analytic")  # spa_mj.bench.GROUPS, without importing it


_bench_repeat = int_range(1, 50)  # spa_mj.bench.REPEAT_RANGE


def _bench_groups(text: str) -> tuple[str, ...]:
    names = tuple(t.strip() for t in text.split(","))
    bad = [n for n in names if n not in _BENCH_GROUPS]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown group {bad[0][:40]!r}; choose from {', '.join(_BENCH_GROUPS)}")
    return names


def _parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="spa-mj",
        description="Validation testbed for the SPA-RBF controller of Yang and Liu (2018) on a coupled motor drive.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser("simulate", help="run one scenario and write its results folder")
    sim.add_argument("scenario", nargs="?", help="scenario TOML file (default: the built-in paper defaults)")
    sim.add_argument("--engine", choices=("analytic", "mujoco"), help="override sim.engine")
    sim.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override one key by dotted path, e.g. --set sim.t_final=5 (repeatable)")
    sim.add_argument("--out", type=out_folder, help="results folder (default: results/<scenario>-<engine>)")
    sim.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    lin = sub.add_parser("linearize", help="cross-check the linearizations and the Hurwitz choice of c1..c3")
    lin.add_argument("scenario", nargs="?", help="scenario TOML file (default: the paper defaults)")
    lin.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                     help="override one key by dotted path (repeatable)")
    lin.add_argument("--json", action="store_true", help="print only the JSON document on stdout")
    lin.add_argument("--out", type=out_folder, help="folder for linearize.json and the Bode figure")

    rep = sub.add_parser("reproduce", help="reproduce the paper's simulation section and report its claims")
    rep.add_argument("--engine", choices=("analytic", "mujoco"), default="analytic")
    rep.add_argument("--quick", action="store_true", help="5 s runs instead of the paper's 20 s")
    rep.add_argument("--out", type=out_folder, help="study folder (default: results/reproduce-<engine>)")
    rep.add_argument("--no-plots", action="store_true")
    rep.add_argument("--quiet", action="store_true", help="no progress on stderr")

    swp = sub.add_parser("sweep", help="run a grid or random study over scenario keys (resumable)")
    swp.add_argument("sweep", help="sweep TOML file")
    swp.add_argument("--workers", type=_workers, default=1,
                     help=f"parallel workers, 1..{MAX_WORKERS} (default 1): processes, threads for the MuJoCo "
                          "points with --executor threads, or the local cluster's processes with --executor dask "
                          "and no --scheduler")
    swp.add_argument("--executor", choices=("process", "threads", "batch", "serial", "dask"), default="process",
                     help="process: points in worker processes (default); threads: MuJoCo points on threads "
                          "of this process (native callbacks), analytic points in processes; batch: as threads, the "
                          "MuJoCo points stepped together by mujoco.batch.Batch; serial: one by one "
                          "in this process; dask: a dask.distributed cluster (--scheduler, or a local one of "
                          "--workers processes)")
    swp.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                     help="address of a running dask scheduler (with --executor dask); this process writes "
                          "every point's folder")
    swp.add_argument("--out", type=out_folder, help="study folder (default: results/sweep-<file>)")
    swp.add_argument("--plots", action="store_true",
                     help="write figures for every point and the study figures study_<metric>.png")
    swp.add_argument("--quiet", action="store_true", help="no progress bar or lines on stderr")

    ben = sub.add_parser("bench", help="measure the speed ratios side by side (MuJoCo callbacks, threads, controllers)")
    ben.add_argument("--quick", action="store_true", help="every measurement shortened (noisier figures)")
    ben.add_argument("--json", action="store_true", help="print one JSON object with every figure instead of the table")
    ben.add_argument("--repeat", type=_bench_repeat, default=None, metavar="N",
                     help="rounds per figure, 1..50 (default 7; 3 with --quick)")
    ben.add_argument("--no-swap", action="store_true", help="A B in every round (default: B A in alternate rounds)")
    ben.add_argument("--only", type=_bench_groups, default=None, metavar="GROUPS",
                     help="comma-separated figure groups: step, run, threads, eval, analytic (default: all)")
    for name, (module, text) in MODULE_COMMANDS.items():
        mod = _command_module(module)
        if mod is not None:
            mod.add_arguments(sub.add_parser(name, help=text))
    return p


MODULE_COMMANDS = {
    "keys": ("spa_mj.scenario.keys", "list the scenario keys (name, default, unit, range, meaning), or --outputs"),
    "margin": ("spa_mj.studies.margin_command", "find the largest value of a key for which a metric stays within a limit"),
    "tune": ("spa_mj.studies.tune", "tune a controller's parameters with Optuna under one trial budget"),
    "report": ("spa_mj.report", "write one self-contained HTML page (report.html) of a results folder"),
    "docs": ("spa_mj.docgen", "write the generated docs (docs/scenario.md, ...); --check lists those out of date"),
    "render": ("spa_mj.view.render", "render a recorded run as a video of the drive (MuJoCo's offscreen renderer)"),
    "check": ("spa_mj.validation.check", "run validation files (scenarios with acceptance criteria) without pytest"),
}
"""Commands defined in a module of their own: ``name -> (module, help)``. The
module provides ``add_arguments(parser)`` and ``run(args) -> int`` (the exit
status) and imports nothing heavy at its top level."""


def _command_module(module: str):
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:  # not written yet
            return None
        raise
    if not (callable(getattr(mod, "add_arguments", None)) and callable(getattr(mod, "run", None))):
        return None  # a package without the command's entry points (yet)
    return mod


def _load(args):
    from spa_mj.scenario import load_scenario

    overrides = list(args.overrides)
    if getattr(args, "engine", None):
        overrides.append(f"sim.engine={args.engine}")
    return load_scenario(args.scenario, overrides)


def _default_out(args, sc) -> Path:
    stem = Path(args.scenario).stem if args.scenario else "defaults"
    return Path("results") / f"{stem or 'scenario'}-{sc.sim.engine}"


def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, list):
        vals = [abs(x) for x in v if x is not None]
        return f"[{len(v)} values, |.|max = {max(vals):.4g}]" if vals else f"[{len(v)} values]"
    return f"{v:.6g}{unit}"


def cmd_simulate(args) -> int:
    from spa_mj.infra.folders import atomic_folder
    from spa_mj.report import write_report
    from spa_mj.run import pipeline

    sc = _load(args)
    out = Path(args.out) if args.out else _default_out(args, sc)
    assembly = pipeline.validate(sc)
    with atomic_folder(out, "run") as folder:  # refuses a bad --out before the run
        result = pipeline.run_into(sc, folder, plots=not args.no_plots, assembly=assembly)
        if not args.no_plots:
            write_report(folder, kind="run", best_effort=True)  # report.html (listed in the manifest on commit)
    record, doc = result.record, result.metrics
    _say(f"scenario   {sc.source}")
    _say(f"engine     {record.engine}   controller {record.controller}   "
         f"t_final {sc.sim.t_final:g} s   wall {record.wall_time_s:.2f} s   steps {record.steps}")
    _say(f"rms e (t >= {sc.sim.t_steady:g} s)  {_fmt(doc['rms_error_ss'], ' rad')}")
    _say(f"max |e| (steady)   {_fmt(doc['max_error_ss'], ' rad')}")
    _say(f"IAE                {_fmt(doc['iae'], ' rad s')}")
    _say(f"max |u|            {_fmt(doc['max_abs_u'], ' N m')}")
    _say(f"int u^2 dt         {_fmt(doc['control_energy'], ' N^2 m^2 s')}")
    _say(f"final adaptive     {_fmt(doc['final_adaptive'])}")
    _say(f"results            {out}")
    _say(f"status             {_numerics_text(doc)}")
    from spa_mj.run.stepcheck import warning_line

    warning = warning_line(doc)
    if warning is not None:
        print(_line(f"spa-mj: {warning}"), file=sys.stderr)
    if result.status_line is not None:
        _say(result.status_line)
    return result.exit_code


def _numerics_text(doc: dict) -> str:
    """``ok (RK4, h = 2e-05 s, sentinel 0.24, 0 refinements)``: the status and how it was earned."""
    n = doc.get("numerics") or {}
    parts = []
    if n.get("timestep_used") is not None:
        parts.append(f"{doc.get('integrator', '')}, h = {n['timestep_used']:g} s".lstrip(", "))
        if n.get("sentinel") is not None and doc.get("max_loop_gain") is not None:
            parts.append(f"sentinel {n['sentinel']:.3g}")
    parts.append(f"{n.get('refinements', 0)} refinement{'' if n.get('refinements') == 1 else 's'}")
    return f"{doc['status']} ({', '.join(parts)})"


def cmd_linearize(args) -> int:
    from spa_mj import linearize

    sc = _load(args)
    return linearize.main(sc, as_json=args.json, out=Path(args.out) if args.out else None)


def cmd_reproduce(args) -> int:
    from spa_mj.paper.reproduce import reproduce

    kwargs = {"quiet": True} if args.quiet and _accepts(reproduce, "quiet") else {}
    out = Path(args.out) if args.out is not None else Path("results") / f"reproduce-{args.engine}"
    # the per-run lines go through the progress writer (above the bar on a terminal)
    rows = reproduce(out, engine=args.engine, quick=args.quick, plots=not args.no_plots, **kwargs)
    _say(f"report     {out / 'report.md'}")
    by = {s: [r["name"] for r in rows if r["status"] == s] for s in ("lost_track", "diverged", "unresolved")}
    for status, label in (("lost_track", "LOST TRACK"), ("diverged", "DIVERGED"), ("unresolved", "UNRESOLVED")):
        if by[status]:
            _say(f"{label:<10} {', '.join(by[status])}")
    # the literal preset losing track is the paper's finding reproduced, not a failure of the command
    return 3 if by["unresolved"] else 1 if by["diverged"] else 0


def _accepts(func, name: str) -> bool:
    import inspect

    return name in inspect.signature(func).parameters


def cmd_sweep(args) -> int:
    from spa_mj.studies.sweep import run_sweep

    if args.scheduler is not None and args.executor != "dask":
        raise UsageError("--scheduler is for --executor dask (see spa-mj sweep --help)")
    out = Path(args.out) if args.out else Path("results") / f"sweep-{Path(args.sweep).stem or 'study'}"
    rows = run_sweep(args.sweep, out, workers=args.workers, executor=args.executor, plots=args.plots,
                     quiet=args.quiet, scheduler=args.scheduler)
    failed = [r for r in rows if r["status"] == "failed"]
    counts = ", ".join(f"{sum(r['status'] == s for r in rows)} {s}" for s in ("ok", "lost_track", "diverged",
                                                                              "unresolved", "failed"))
    _say(f"summary    {out / 'summary.csv'}   ({len(rows)} points: {counts})")
    for r in failed:
        _say(f"  point {r['index']} failed: {r['error']}")
    return 1 if failed else 0


def cmd_bench(args) -> int:
    from spa_mj.bench import main as bench_main

    return bench_main(quick=args.quick, as_json=args.json, repeat=args.repeat, swap=not args.no_swap,
                      only=args.only)


COMMANDS = {
    "simulate": cmd_simulate,
    "linearize": cmd_linearize,
    "reproduce": cmd_reproduce,
    "sweep": cmd_sweep,
    "bench": cmd_bench,
}


_DRAWS = {"render": lambda a: True, "simulate": lambda a: not a.no_plots, "reproduce": lambda a: not a.no_plots,
          "sweep": lambda a: a.plots}
"""Commands that may draw the drive (spa-mj render, model.png), by their parsed options."""


def _choose_gl(args) -> None:
    """MuJoCo's GL backend, read once when mujoco is first imported (here, for the commands that run it).

    A command that may draw the drive gets EGL (headless), kept in the
    environment for the worker processes it starts; any other imports MuJoCo
    with no GL library at all (faster to start) and leaves the environment as
    it was. A ``MUJOCO_GL`` the user set is kept; off Linux MuJoCo's own
    default stands.
    """
    if ("MUJOCO_GL" in os.environ or not sys.platform.startswith("linux") or "mujoco" in sys.modules
            or args.command in ("keys", "docs", "report")):
        return
    draws = _DRAWS.get(args.command)
    if draws is not None and draws(args):
        os.environ["MUJOCO_GL"] = "egl"
        return
    os.environ["MUJOCO_GL"] = "disable"
    try:
        import mujoco  # noqa: F401  (it reads MUJOCO_GL now, once)
    finally:
        del os.environ["MUJOCO_GL"]


def _terminate(signum, frame):
    """SIGTERM: unwind like an interrupt, so that temporary folders are removed."""
    raise SystemExit(128 + signum)


def _error(prefix: str, exc) -> None:
    print(_line(f"spa-mj: {prefix}{exc}"), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``spa-mj``; returns the exit status."""
    from spa_mj.engines import EngineError
    from spa_mj.infra.errors import ScenarioError
    from spa_mj.run.results import OutFolderError

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        args = _parser().parse_args(argv)
        _choose_gl(args)
        from spa_mj.infra.blas import one_blas_thread

        with one_blas_thread():  # the same numbers as in a sweep, on any machine (spa_mj.infra.blas)
            if args.command in MODULE_COMMANDS:
                return _command_module(MODULE_COMMANDS[args.command][0]).run(args)
            return COMMANDS[args.command](args)
    except (ScenarioError, UsageError, OutFolderError) as exc:
        _error("error: ", exc)
        return 2
    except EngineError as exc:
        _error("engine error: ", exc)
        return 1
    except KeyboardInterrupt:
        _error("", "interrupted")
        return 130
    except OSError as exc:  # the disk filled up, a folder vanished during the run, ...
        _error("error: ", f"{exc.strerror or exc}: {exc.filename or ''}".rstrip(": "))
        return 1
    except Exception as exc:  # last resort: one line, never a traceback
        _error("internal error: ", f"{type(exc).__name__}: {exc}")
        return 1
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
