"""Running a case: one scenario on one engine, or a sweep file, through the commands' pipeline.

:func:`run_case` is the one place a validation run is started. It goes
through the same steps as ``spa-mj simulate``: the scenario with the
overrides is loaded and checked (engine support, the step check's refined
run), assembled, run with :func:`spa_mj.run.stepcheck.run` (so
``sim.step_check`` refines as it does there) and written with
:func:`spa_mj.run.results.write_results` into an :class:`atomic_folder`
(complete or absent). :func:`run_study` writes the sweep file the case
asks for (the study's ``[set]`` with the case's ``set`` and engine, its
``base`` made absolute) to a private temporary folder and runs it with
:func:`spa_mj.studies.sweep.run_sweep` in this process.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

__all__ = ["RunOutcome", "StudyOutcome", "prepare", "check_scenario_runs", "scenario_from_toml", "run_case",
           "run_study", "study_text", "out_problem"]


@dataclass
class RunOutcome:
    """A run: its ``metrics.json`` (with ``status``), the status line (None when ok) and its folder."""

    metrics: dict
    status: str
    status_line: str | None
    folder: Path


@dataclass
class StudyOutcome:
    """A study: ``summary.json``'s ``stats``, its rows, a one-line count of the statuses and its folder."""

    stats: dict
    rows: list
    status_line: str
    folder: Path


def check_scenario_runs(sc) -> None:
    """What ``spa-mj simulate`` checks before a run: engine support, the refined run, a trial assembly."""
    from spa_mj.engines import check_supported
    from spa_mj.infra.errors import ScenarioError
    from spa_mj.run import stepcheck
    from spa_mj.run.assemble import assemble

    check_supported(sc)
    problem = stepcheck.refinement_problem(sc.plant.model, sc.sim)
    if problem is not None:
        raise ScenarioError(f"{sc.source}: {problem}" if getattr(sc, "source", None) else problem)
    assemble(sc)


def prepare(scenario: Path, overrides, engine: str):
    """The scenario file with ``overrides`` (``(key, value)`` pairs) on ``engine``, checked."""
    from spa_mj.scenario import load_scenario

    sc = load_scenario(scenario, [*overrides, ("sim.engine", engine)])
    check_scenario_runs(sc)
    return sc


def scenario_from_toml(text: str, where: str, overrides):
    """A scenario from resolved TOML text with overrides (a sweep point with the case's ``set``)."""
    from spa_mj.scenario import scenario_from_dict

    return scenario_from_dict(tomllib.loads(text), where, overrides)


def _status(doc: dict) -> str:
    # Until the run pipeline writes ``status`` itself: derived from the flags of metrics.json.
    # (Remove when spa_mj.run provides the status.)
    if doc.get("diverged"):
        return "diverged"
    if doc.get("lost_track"):
        return "lost_track"
    return "ok"


def _status_line(doc: dict, sc) -> str | None:
    if doc.get("diverged"):
        at = doc.get("diverged_at")
        return f"DIVERGED at t = {'n/a' if at is None else f'{at:.6g}'} s: {doc.get('diverged_reason')}"
    if doc.get("lost_track"):
        return (f"LOST TRACK at t = {doc['lost_track_at']:.6g} s: |e| > sim.max_tracking_error = "
                f"{sc.sim.max_tracking_error:g} rad after sim.t_steady = {sc.sim.t_steady:g} s")
    return None


def run_case(scenario: Path, overrides, engine: str, out: Path) -> RunOutcome:
    """Run the scenario with ``overrides`` on ``engine`` into the results folder ``out``.

    Parameters
    ----------
    scenario : Path
        The scenario file.
    overrides : sequence of (str, object)
        As ``--set`` (dotted key, value), applied in order, then ``sim.engine``.
    engine : {"analytic", "mujoco"}
    out : Path
        The results folder (absent, or an earlier run's folder, which is replaced).

    Returns
    -------
    RunOutcome
    """
    from spa_mj.run import stepcheck
    from spa_mj.run.assemble import assemble
    from spa_mj.run.results import atomic_folder, write_results

    sc = prepare(scenario, overrides, engine)
    assembly = assemble(sc)
    with atomic_folder(out, "run") as folder:
        record, extra = stepcheck.run(assembly)
        doc = write_results(record, sc, folder, plots=False, extra_metrics=extra)
    doc = dict(doc)
    doc.setdefault("status", _status(doc))
    line = _status_line(doc, sc)
    warning = stepcheck.warning_line(extra)
    if warning is not None:
        line = warning if line is None else f"{line}; {warning}"
    return RunOutcome(doc, doc["status"], line, Path(out))


def study_text(sweep: Path, overrides, engine: str) -> str:
    """The sweep file a sweep case runs: ``sweep``'s design, its ``[set]`` with the case's overrides and
    ``sim.engine``, its ``base`` as an absolute path."""
    from spa_mj.infra.tomlfile import read_toml
    from spa_mj.scenario.write import toml_value

    raw = read_toml(sweep, "sweep file")
    fixed = dict(raw.get("set", {}))
    for key, value in [*overrides, ("sim.engine", engine)]:
        fixed.pop(key, None)
        fixed[key] = value
    lines = [f"# {sweep} for a validation case, with the case's set and engine {engine}"]
    if raw.get("base"):
        lines.append(f"base = {toml_value(str((sweep.parent / raw['base']).resolve()))}")
    for table in ("set", "grid", "random"):
        body = fixed if table == "set" else raw.get(table)
        if body:
            lines.append(f"\n[{table}]")
            lines += [f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in body.items()]
    return "\n".join(lines) + "\n"


def run_study(sweep: Path, overrides, engine: str, out: Path) -> StudyOutcome:
    """Run the sweep file with the case's overrides on ``engine`` into the study folder ``out``
    (points one after the other in this process).

    The sweep file run (:func:`study_text`) lives in a private temporary folder for the length of the
    study; every point's folder holds its resolved ``scenario.toml``.
    """
    import tempfile

    from spa_mj.studies.sweep import run_sweep
    from spa_mj.validation.conditions import study_counts

    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="spa-mj-check-") as tmp:
        derived = Path(tmp) / f"{sweep.stem}.toml"
        derived.write_text(study_text(sweep, overrides, engine), encoding="utf-8")
        rows = run_sweep(derived, out, workers=1, executor="serial", quiet=True)
    stats = json.loads((out / "summary.json").read_text(encoding="utf-8"))["stats"]
    counts = [c for c in study_counts() if c != "points" and not c.endswith("_rate") and c in stats]
    line = f"{stats.get('points')} points: " + ", ".join(f"{stats[c]} {c}" for c in counts)
    return StudyOutcome(stats, rows, line, out)


def out_problem(folder: Path, study: bool) -> str | None:
    """Why ``folder`` cannot take a case's results (None when it can): it must be absent, empty, or an
    earlier spa-mj output of the same kind (a run folder, or a study folder for a sweep case)."""
    from spa_mj.infra.folders import OutFolderError, read_manifest

    folder = Path(folder)
    if not folder.exists() and not folder.is_symlink():
        return None
    if folder.is_symlink() or not folder.is_dir():
        return f"{folder}: exists and is not a folder"
    if not any(folder.iterdir()):
        return None
    try:
        man = read_manifest(folder)
    except OutFolderError as exc:
        return str(exc)
    kind = "sweep" if study else "run"
    if man is None:
        return f"{folder}: is not empty and is not an earlier spa-mj output; refusing to replace it"
    if man["kind"] != kind:
        return f"{folder}: holds a spa-mj '{man['kind']}' output, not a '{kind}' one"
    return None
