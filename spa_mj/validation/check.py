"""``spa-mj check FILE...``: run validation files without pytest (docs/validation.md).

::

    spa-mj check experiments/validation/validate_paper.toml --junit check.xml --markdown check.md
    spa-mj check experiments/validation --case run1_tracks

Every file is read and checked first (a directory stands for the
``validate_*.toml`` files under it); a bad file, option or output path is one
line on stderr and exit status 2, before anything runs. Then every unit runs
(a case on each engine, then its agreement check), one progress line each on
stderr, and the table of results goes to stdout. The results folders are
``--out DIR/<file>/<case>/<engine>`` (default ``results/check``).

Exit status: 0 when every unit passed, 1 when any failed, 2 bad input.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

__all__ = ["add_arguments", "run", "collect_paths"]


def add_arguments(p) -> None:
    p.add_argument("files", nargs="+", metavar="FILE",
                   help="validation files validate_*.toml, or folders holding them")
    p.add_argument("--out", default="results/check", metavar="DIR",
                   help="root of the results folders, one per case and engine (default: results/check)")
    p.add_argument("--junit", metavar="PATH", help="also write JUnit XML to PATH")
    p.add_argument("--markdown", metavar="PATH", help="also write a Markdown summary table to PATH")
    p.add_argument("--case", dest="cases", action="append", default=[], metavar="NAME",
                   help="run only the case NAME (repeatable; every file is still checked in full)")
    p.add_argument("--update-baseline", action="store_true",
                   help="write each case's baseline file from this run instead of checking it")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def collect_paths(names) -> list[Path]:
    """The validation files named: each file as given, each folder's ``validate_*.toml`` (sorted)."""
    from spa_mj.validation.conditions import ValidationError
    from spa_mj.validation.spec import is_validation_file

    out: list[Path] = []
    for name in names:
        p = Path(name)
        if p.is_dir():
            found = sorted(f for f in p.rglob("validate_*.toml") if f.is_file() and is_validation_file(f))
            if not found:
                raise ValidationError(f"{p}: no validate_*.toml file in this folder")
            out += found
        elif p.exists() and not p.is_file():
            raise ValidationError(f"{p}: not a file")
        else:
            out.append(p)
    seen, unique = set(), []
    for p in out:
        if p.resolve() not in seen:
            seen.add(p.resolve())
            unique.append(p)
    return unique


def _output_path(text: str | None, option: str) -> Path | None:
    from spa_mj.infra.console import UsageError

    if text is None:
        return None
    p = Path(text)
    if p.is_dir():
        raise UsageError(f"{option} {text}: is a folder; give a file path")
    if not p.parent.is_dir() and str(p.parent) not in ("", "."):
        raise UsageError(f"{option} {text}: the folder {p.parent} does not exist")
    return p


def run(args) -> int:
    from spa_mj.infra.console import UsageError, line, say
    from spa_mj.infra.folders import write_text_atomic
    from spa_mj.validation.evaluate import Session
    from spa_mj.validation.report import Row, junit_xml, markdown, table
    from spa_mj.validation.spec import load_file, units

    junit = _output_path(args.junit, "--junit")
    md = _output_path(args.markdown, "--markdown")
    out = Path(args.out)
    paths = collect_paths(args.files)
    plan = []
    for p in paths:  # every file checked before anything runs
        for u in units(load_file(p)):
            plan.append((p, u))
    if args.cases:
        missing = [n for n in args.cases if not any(u.case.name == n for _, u in plan)]
        if missing:
            raise UsageError(f"--case {missing[0]}: no such case in {', '.join(map(str, paths))}")
        plan = [(p, u) for p, u in plan if u.case.name in args.cases]
    session = Session(out, update_baseline=args.update_baseline)
    session.set_files(p for p, _ in plan)
    problem = session.preflight(u for _, u in plan)
    if problem:
        raise UsageError(f"--out {args.out}: {problem}")
    rows = []
    for i, (p, u) in enumerate(plan, 1):
        t0 = time.perf_counter()
        outcome = session.run(u)
        row = Row(f"{p}::{u.name}", str(p), outcome, time.perf_counter() - t0)
        rows.append(row)
        if not args.quiet:
            mark = "PASS" if outcome.passed else "FAIL"
            print(line(f"check: [{i}/{len(plan)}] {row.test} {mark} ({row.seconds:.1f} s)"), file=sys.stderr)
    for text in table(rows).splitlines():
        say(text)
    if junit is not None:
        write_text_atomic(junit, junit_xml(rows))
    if md is not None:
        write_text_atomic(md, markdown(rows))
    return 0 if all(r.outcome.passed for r in rows) else 1
