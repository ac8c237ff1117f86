"""One test unit, run and judged: a case on one engine, or the agreement of its two engines.

A :class:`Session` owns where the results folders go (``ROOT/<file>/<case>/<engine>``)
and the runs made so far, so that an agreement check reuses the two runs of
its case when they ran in this process (and runs them itself, into
``ROOT/<file>/<case>/agree-<engine>``, when they did not: a ``-k`` selection,
another pytest-xdist worker). Every unit gives an :class:`Outcome`: the checks
with their measured values and margins, the folder and the status line, or
the one-line error of a run that raised.

Baselines: one JSON file per case (``baseline`` in the case), holding per
engine the status and the metrics of :data:`BASELINE_METRICS`; each metric is
met when ``|m - b| <= baseline_rtol * |b|`` (exactly, when ``b`` is 0). With
``update_baseline`` the file's entry for the engine is written instead
(atomically; the other engine's entry is kept).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from spa_mj.validation.conditions import MISSING, as_number, resolve
from spa_mj.validation.spec import Case, Unit

__all__ = ["Check", "Outcome", "Session", "BASELINE_METRICS", "BASELINE_FORMAT", "rel_difference", "fmt"]

BASELINE_METRICS = ("rms_error_ss", "max_error_ss", "iae", "max_abs_u", "max_abs_u_cmd", "peak_abs_u",
                    "peak_abs_u_cmd", "control_energy", "saturated_fraction", "final_adaptive", "max_loop_gain",
                    "lost_track_at", "diverged_at")
"""The metrics a baseline holds and checks: the results of a run, not its timings."""

BASELINE_FORMAT = "spa-mj validation baseline 1"


def fmt(v) -> str:
    """A measured value for a message: numbers to 6 significant digits, text quoted, None as n/a."""
    if v is MISSING:
        return "absent from the results"
    if v is None:
        return "n/a (null)"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return f"{v:.6g}"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(fmt(x) for x in v[:4]) + (", ...]" if len(v) > 4 else "]")
    return json.dumps(v, default=str)[:80]


@dataclass
class Check:
    """One condition: what it is on, how it was written, the measured value, whether it held."""

    what: str
    condition: str
    measured: object
    passed: bool
    margin: float | None = None
    limit: float | None = None

    def line(self) -> str:
        text = f"{self.what} {self.condition}: measured {fmt(self.measured)}"
        if self.margin is not None:
            text += f", margin {self.margin:+.3g}"
            if self.limit:
                text += f" ({100 * self.margin / abs(self.limit):+.3g}% of the limit)"
        return text


@dataclass
class Outcome:
    """A unit's result: ``passed``, its checks, the results folder, the status line, an error line."""

    unit: Unit
    passed: bool
    checks: list = field(default_factory=list)
    folder: Path | None = None
    status_line: str | None = None
    error: str | None = None
    notes: list = field(default_factory=list)

    @property
    def failed_checks(self) -> list:
        return [c for c in self.checks if not c.passed]

    def summary(self) -> str:
        """One short line: the first failure, or how many checks held."""
        if self.error:
            return self.error
        bad = self.failed_checks
        if bad:
            more = f" (+{len(bad) - 1} more)" if len(bad) > 1 else ""
            return bad[0].line() + more
        return f"{len(self.checks)} checks held" + (f"; {'; '.join(self.notes)}" if self.notes else "")

    def report_lines(self) -> list[str]:
        """The failure report: each failed check, the results folder and the status line."""
        lines = [self.error] if self.error else []
        lines += [c.line() for c in self.failed_checks]
        if self.folder is not None:
            lines.append(f"results: {self.folder}")
        lines.append(f"status: {self.status_line or 'ok'}")
        return lines


def rel_difference(a: float, b: float) -> float:
    """``|a - b| / max(|a|, |b|)``, 0 when both are 0 (symmetric, at most 2)."""
    scale = max(abs(a), abs(b))
    return 0.0 if scale == 0.0 else abs(a - b) / scale


def _one_line(exc: BaseException) -> str:
    text = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    from spa_mj.infra.errors import ScenarioError

    return text if isinstance(exc, ScenarioError) else f"{type(exc).__name__}: {text}"


class Session:
    """Runs units into the results root ``root``; remembers each case's runs.

    Parameters
    ----------
    root : Path
        Where the results folders go.
    update_baseline : bool
        Write baselines instead of checking them.
    """

    def __init__(self, root: Path, update_baseline: bool = False):
        self.root = Path(root)
        self.update_baseline = update_baseline
        self.runs: dict = {}
        self._stems: dict[Path, str] = {}

    def set_files(self, files) -> None:
        """Name the results folder of each file: its stem, and for files of the same stem in
        different folders ``<stem>-2``, ``<stem>-3``, ... in the order of their resolved paths (the
        same names in every process that sees the same files)."""
        self._stems = {}
        for f in sorted({Path(f).resolve() for f in files}):
            taken = set(self._stems.values())
            stem, n = f.stem, 1
            while (stem if n == 1 else f"{stem}-{n}") in taken:
                n += 1
            self._stems[f] = stem if n == 1 else f"{stem}-{n}"

    def folder(self, case: Case, label: str) -> Path:
        """``root/<file name>/<case>/<label>`` (see :meth:`set_files`)."""
        key = case.file.resolve()
        if key not in self._stems:
            self.set_files([*self._stems, key])
        return self.root / self._stems[key] / case.name / label

    def preflight(self, units) -> str | None:
        """The first results folder of ``units`` that cannot be written (one line), or None."""
        from spa_mj.validation.runner import out_problem

        if self.root.exists() and not self.root.is_dir():
            return f"{self.root}: is not a folder"
        for u in units:
            labels = [u.engine] if u.engine else [f"agree-{e}" for e in u.case.engines]
            for label in labels:
                why = out_problem(self.folder(u.case, label), u.case.study)
                if why:
                    return why
        return None

    def _run(self, case: Case, engine: str, label: str):
        key = (case.file.resolve(), case.name, engine)
        if key not in self.runs:
            from spa_mj.validation.runner import run_case, run_study

            go = run_study if case.study else run_case
            self.runs[key] = go(case.scenario, case.overrides, engine, self.folder(case, label))
        return self.runs[key]

    def run(self, unit: Unit) -> Outcome:
        """Run and judge one unit; never raises for a run that fails (its error is the outcome)."""
        try:
            if unit.engine is None:
                return self._agree(unit)
            res = self._run(unit.case, unit.engine, unit.engine)
        except KeyboardInterrupt:
            raise
        except Exception as exc:  # a run that raised: the unit fails with its one line
            return Outcome(unit, False, folder=None, status_line="failed", error=f"run failed: {_one_line(exc)}")
        case = unit.case
        doc = {"stats": res.stats} if case.study else res.metrics
        out = Outcome(unit, True, folder=res.folder, status_line=res.status_line)
        for path, cond in case.expect:
            v = resolve(doc, path)
            ok = v is not MISSING and cond.holds(v)
            lim = cond.value if isinstance(cond.value, float) else None
            out.checks.append(Check(path, cond.text, v, ok, cond.margin(v) if v is not MISSING else None, lim))
        if case.baseline is not None:
            self._baseline(out, res.metrics)
        out.passed = not out.failed_checks and out.error is None
        return out

    def _agree(self, unit: Unit) -> Outcome:
        case = unit.case
        a, b = (self._run(case, e, e if (case.file.resolve(), case.name, e) in self.runs else f"agree-{e}")
                for e in case.engines)
        e1, e2 = case.engines
        out = Outcome(unit, True, folder=self.folder(case, "agree").parent,
                      status_line=f"{e1} {a.status}, {e2} {b.status}"
                      if (a.status_line or b.status_line) else None)
        for metric, tol in case.agree:
            x, y = resolve(a.metrics, metric), resolve(b.metrics, metric)
            fx, fy = as_number(x), as_number(y)
            if fx is None or fy is None:
                out.checks.append(Check(f"agree {metric}", f"within relative {tol:g}",
                                        f"{e1} {fmt(x)}, {e2} {fmt(y)}", False))
                continue
            d = rel_difference(fx, fy)
            shown = f"{e1} {fx:.6g}, {e2} {fy:.6g}, relative difference {d:.3g}"
            out.checks.append(Check(f"agree {metric}", f"relative difference <= {tol:g}", _Text(shown),
                                    d <= tol, tol - d, tol))
        out.passed = not out.failed_checks
        return out

    # ------------------------------------------------------------ baselines

    def _baseline(self, out: Outcome, metrics: dict) -> None:
        case, engine = out.unit.case, out.unit.engine
        path = case.baseline
        entry = {"status": metrics.get("status"), "metrics": {m: metrics.get(m) for m in BASELINE_METRICS}}
        doc, problem = _read_baseline(path)
        if self.update_baseline:
            from spa_mj.infra.folders import write_text_atomic
            from spa_mj.run.results import versions

            if doc is None:
                doc = {"format": BASELINE_FORMAT, "case": case.name, "engines": {}}
            doc["engines"][engine] = {**entry, "spa_mj": versions()["spa_mj"]}
            path.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(path, json.dumps(doc, indent=2, sort_keys=False, allow_nan=False) + "\n")
            out.notes.append(f"baseline written: {path}")
            return
        where = f"baseline {path}"
        if doc is None or engine not in doc["engines"]:
            why = problem or f"has no entry for {engine}"
            out.checks.append(Check("baseline", f"{where} {why}; write it with --spa-mj-update-baseline "
                                    "(spa-mj check --update-baseline)", MISSING, False))
            return
        base = doc["engines"][engine]
        rtol = case.baseline_rtol
        st = base.get("status")
        out.checks.append(Check("baseline status", f"== {st!r}", metrics.get("status"), metrics.get("status") == st))
        for m in BASELINE_METRICS:
            if m not in base.get("metrics", {}):
                continue
            b, v = base["metrics"][m], metrics.get(m)
            ok, dev = _within(v, b, rtol)
            text = f"within rtol {rtol:g} of {fmt(b)}"
            if dev is not None:
                text += f" (relative deviation {dev:.3g})"
            out.checks.append(Check(f"baseline {m}", text, v, ok))


class _Text(str):
    """A measured value shown as it is (already formatted)."""

    def __repr__(self) -> str:
        return str(self)


def _read_baseline(path: Path) -> tuple[dict | None, str | None]:
    if not path.exists():
        return None, "does not exist"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return None, f"cannot be read ({type(exc).__name__})"
    if (not isinstance(doc, dict) or doc.get("format") != BASELINE_FORMAT
            or not isinstance(doc.get("engines"), dict)):
        return None, f"is not a validation baseline (format {BASELINE_FORMAT!r})"
    return doc, None


def _within(v, b, rtol: float) -> tuple[bool, float | None]:
    """Whether ``v`` is within ``rtol`` of the baseline ``b`` (numbers or lists of them), and the
    largest relative deviation."""
    if v is None or b is None:
        return v is None and b is None, None
    if isinstance(b, list) or isinstance(v, list):
        if not (isinstance(b, list) and isinstance(v, list)) or len(b) != len(v):
            return False, None
        pairs = [_within(x, y, rtol) for x, y in zip(v, b, strict=True)]
        devs = [d for _, d in pairs if d is not None]
        return all(ok for ok, _ in pairs), max(devs) if devs else None
    x, y = as_number(v), as_number(b)
    if x is None or y is None:
        return v == b, None
    if y == 0.0:
        return x == 0.0, (0.0 if x == 0.0 else math.inf)
    dev = abs(x - y) / abs(y)
    return dev <= rtol, dev
