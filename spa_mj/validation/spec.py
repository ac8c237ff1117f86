"""The validation file ``validate_*.toml``: reading it, checking it as strictly as a scenario.

::

    [[case]]
    name = "run1_tracks"                    # letters, digits, _ . - (unique in the file)
    scenario = "../paper/run1_engaged.toml" # relative to this file; or a sweep file
    engines = ["analytic", "mujoco"]
    set = { "sim.t_final" = 6.142, "sim.t_steady" = 3.0 }   # optional, as --set
    expect = { rms_error_ss = "<= 0.0175" }  # status == 'ok' is implied unless stated
    agree = { rms_error_ss = 1e-3 }          # optional: relative tolerance between the engines
    baseline = "baselines/run1_tracks.json"  # optional: earlier metrics, relative to this file
    baseline_rtol = 1e-6                     # optional (default 1e-6)

:func:`load_file` checks everything before anything runs: the keys and their
types, the names of the metrics and every condition, and each case's scenario
on each engine with its ``set`` (loaded, checked against the engine, its step
check's refined run, assembled once; every point of a sweep file). Any problem
is one line naming the file, the case and the key (:class:`ValidationError`,
exit status 2).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from spa_mj.validation.conditions import (Condition, ValidationError, check_run_path, check_study_path,
                                          parse_condition, study_counts)

__all__ = ["Case", "Unit", "ENGINES", "DEFAULT_BASELINE_RTOL", "CASE_KEYS", "load_file", "units", "is_validation_file"]

ENGINES = ("analytic", "mujoco")
DEFAULT_BASELINE_RTOL = 1e-6
"""Default ``baseline_rtol``: the runs are deterministic, so a baseline is met to rounding."""

CASE_KEYS = ("name", "scenario", "engines", "set", "expect", "agree", "baseline", "baseline_rtol")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")


@dataclass(frozen=True)
class Case:
    """One ``[[case]]``, checked.

    ``overrides`` are ``(dotted key, value)`` pairs; ``expect`` ``(path,
    Condition)`` pairs, the implied status condition included; ``agree``
    ``(metric, relative tolerance)``; ``kinds`` the controller kinds per engine
    (for the test markers); ``study`` is True for a sweep file.
    """

    file: Path
    index: int
    name: str
    scenario: Path
    study: bool
    engines: tuple[str, ...]
    overrides: tuple = ()
    expect: tuple = ()
    agree: tuple = ()
    baseline: Path | None = None
    baseline_rtol: float = DEFAULT_BASELINE_RTOL
    kinds: dict = field(default_factory=dict, compare=False)

    @property
    def where(self) -> str:
        return f"{self.file}: case '{self.name}'"


@dataclass(frozen=True)
class Unit:
    """One test: ``case`` on ``engine``, or (``engine`` None) its agreement check."""

    case: Case
    engine: str | None

    @property
    def label(self) -> str:
        return self.engine or "agree"

    @property
    def name(self) -> str:
        return f"{self.case.name}[{self.label}]"


def is_validation_file(path: Path) -> bool:
    return path.name.startswith("validate_") and path.suffix == ".toml"


def units(cases) -> list[Unit]:
    """The test units of the cases: one per case and engine, then one per case with ``agree``."""
    out = []
    for c in cases:
        out += [Unit(c, e) for e in c.engines]
        if c.agree:
            out.append(Unit(c, None))
    return out


def _flat(table: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in table.items():
        key = f"{prefix}{k}"
        out += _flat(v, key + ".") if isinstance(v, dict) else [(key, v)]
    return out


def _number(v, where: str, lo_open: float = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo_open:
        raise ValidationError(f"{where}: must be a finite number >= {lo_open:g}, got {v!r}")
    return float(v)


def load_file(path: str | Path) -> list[Case]:
    """Read and check a validation file; returns its cases in file order.

    Raises
    ------
    ValidationError
        One line naming the file, the case and the key (exit 2); a scenario's own
        error keeps its message, prefixed with the case and the engine.
    """
    from spa_mj.infra.tomlfile import read_toml

    p = Path(path)
    raw = read_toml(p, "validation file")
    unknown = [k for k in raw if k != "case"]
    if unknown:
        raise ValidationError(f"{p}: unknown key '{unknown[0]}' (a validation file holds [[case]] tables only)")
    cases = raw.get("case")
    if not isinstance(cases, list) or not cases or not all(isinstance(c, dict) for c in cases):
        raise ValidationError(f"{p}: no [[case]] tables (each case is a [[case]] table with name, scenario, "
                              f"engines and expect)")
    out, names = [], set()
    for i, c in enumerate(cases):
        case = _case(p, i, c)
        if case.name in names:
            raise ValidationError(f"{p}: case {i + 1}: the name '{case.name}' is used twice")
        names.add(case.name)
        if case.baseline is not None and any(o.baseline == case.baseline for o in out):
            raise ValidationError(f"{case.where}: baseline {case.baseline} is another case's (one file per case)")
        out.append(case)
    return out


def _case(p: Path, i: int, c: dict) -> Case:
    name = c.get("name")
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise ValidationError(f"{p}: case {i + 1}: name must be 1-64 letters, digits, '_', '.' or '-' "
                              f"(starting with a letter or digit), got {name!r}")
    where = f"{p}: case '{name}'"
    unknown = [k for k in c if k not in CASE_KEYS]
    if unknown:
        raise ValidationError(f"{where}: unknown key '{unknown[0]}' (allowed: {', '.join(CASE_KEYS)})")
    scen = c.get("scenario")
    if not isinstance(scen, str) or not scen:
        raise ValidationError(f"{where}: scenario must be a path (a scenario or sweep file relative to "
                              f"{p.name})")
    scenario = p.parent / scen
    engines = c.get("engines")
    if (not isinstance(engines, list) or not engines or len(set(map(str, engines))) != len(engines)
            or any(e not in ENGINES for e in engines)):
        raise ValidationError(f"{where}: engines must be a list of one or both of \"analytic\", \"mujoco\" "
                              f"(no repeats), got {engines!r}")
    fixed = c.get("set", {})
    if not isinstance(fixed, dict):
        raise ValidationError(f"{where}: set must be a table of \"dotted.key\" = value, as --set")
    if "sim.engine" in fixed:
        raise ValidationError(f"{where}: set.sim.engine: the engines come from engines")
    study = _is_study(scenario, where)
    expect = c.get("expect")
    if not isinstance(expect, dict) or not expect:
        raise ValidationError(f"{where}: expect must be a table of metric = condition, e.g. "
                              f"expect = {{ rms_error_ss = \"<= 0.02\" }}")
    conds = []
    for path, text in _flat(expect):
        at = f"{where}: expect.{path}"
        if study:
            rel, kind = check_study_path(path, at)
            conds.append((f"stats.{rel}", parse_condition(text, at, kind)))
        else:
            conds.append((path, parse_condition(text, at, check_run_path(path, at))))
    if not study and not any(path == "status" for path, _ in conds):
        conds.insert(0, ("status", Condition("==", "ok", "== 'ok' (implied)")))
    if study and "failed" in study_counts() and not any(path == "stats.failed" for path, _ in conds):
        conds.insert(0, ("stats.failed", Condition("==", 0.0, "== 0 (implied)")))
    for path, cond in conds:
        if path == "status" and isinstance(cond.value, str):
            from spa_mj.validation.conditions import STATUSES

            if cond.value not in STATUSES:
                raise ValidationError(f"{where}: expect.status: {cond.value!r} is not a status "
                                      f"(one of {', '.join(STATUSES)})")
    agree = _agree(c, where, engines, study)
    baseline, rtol = _baseline(p, c, where, study)
    case = Case(file=p, index=i, name=name, scenario=scenario, study=study, engines=tuple(engines),
                overrides=tuple(fixed.items()), expect=tuple(conds), agree=agree, baseline=baseline,
                baseline_rtol=rtol)
    kinds = {e: _check_runs(case, e) for e in case.engines}
    case.kinds.update(kinds)
    return case


def _is_study(scenario: Path, where: str) -> bool:
    from spa_mj.infra.errors import ScenarioError
    from spa_mj.infra.tomlfile import read_toml

    try:
        raw = read_toml(scenario, "scenario file")
    except ScenarioError as exc:
        raise ValidationError(f"{where}: scenario: {exc}") from None
    return "grid" in raw or "random" in raw


def _agree(c: dict, where: str, engines: list, study: bool) -> tuple:
    agree = c.get("agree")
    if agree is None:
        return ()
    if study:
        raise ValidationError(f"{where}: agree is for a scenario case (a sweep case checks its statistics)")
    if not isinstance(agree, dict) or not agree:
        raise ValidationError(f"{where}: agree must be a table of metric = relative tolerance, e.g. "
                              f"agree = {{ rms_error_ss = 1e-3 }}")
    if len(engines) != 2:
        raise ValidationError(f"{where}: agree compares the engines: engines must be [\"analytic\", \"mujoco\"]")
    out = []
    for metric, tol in _flat(agree):
        at = f"{where}: agree.{metric}"
        if check_run_path(metric, at) not in ("number", "any"):
            raise ValidationError(f"{at}: agreement is checked on a number, and {metric} is not one")
        t = _number(tol, at)
        if not 0.0 < t < 2.0:
            raise ValidationError(f"{at}: the relative tolerance must be in (0, 2), got {tol!r}")
        out.append((metric, t))
    return tuple(out)


def _baseline(p: Path, c: dict, where: str, study: bool) -> tuple[Path | None, float]:
    b = c.get("baseline")
    if b is None:
        if "baseline_rtol" in c:
            raise ValidationError(f"{where}: baseline_rtol without a baseline file")
        return None, DEFAULT_BASELINE_RTOL
    if study:
        raise ValidationError(f"{where}: baseline is for a scenario case")
    if not isinstance(b, str) or not b.endswith(".json"):
        raise ValidationError(f"{where}: baseline must be the path of a .json file relative to {p.name}, got {b!r}")
    rtol = _number(c.get("baseline_rtol", DEFAULT_BASELINE_RTOL), f"{where}: baseline_rtol")
    return p.parent / b, rtol


def _check_runs(case: Case, engine: str) -> tuple[str, ...]:
    """Check the case's runs on ``engine`` before anything runs; the controller kinds they use."""
    from spa_mj.infra.errors import ScenarioError

    try:
        if case.study:
            return _check_study(case, engine)
        from spa_mj.validation.runner import prepare

        return (prepare(case.scenario, case.overrides, engine).controller.kind,)
    except ValidationError:
        raise
    except ScenarioError as exc:
        raise ValidationError(f"{case.where} ({engine}): {exc}") from None


def _check_study(case: Case, engine: str) -> tuple[str, ...]:
    from spa_mj.scenario import to_toml
    from spa_mj.studies.sweep import load_design
    from spa_mj.validation.runner import check_scenario_runs, scenario_from_toml

    points, design = load_design(case.scenario)
    varied = list(design["keys"])
    for key, _ in case.overrides:
        clash = [k for k in varied if k == key or k.startswith(key + ".") or key.startswith(k + ".")]
        if clash:
            raise ValidationError(f"{case.where}: set.{key}: the sweep varies {clash[0]}")
    if "sim.engine" in varied:
        raise ValidationError(f"{case.where}: the sweep varies sim.engine; a case runs it on each of its engines")
    kinds = []
    for i, (_, sc) in enumerate(points):
        over = [*case.overrides, ("sim.engine", engine)]
        sc2 = scenario_from_toml(to_toml(sc), f"{case.scenario}#{i}", over)
        check_scenario_runs(sc2)
        if sc2.controller.kind not in kinds:
            kinds.append(sc2.controller.kind)
    return tuple(kinds)
