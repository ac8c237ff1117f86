"""Running a case: one scenario on one engine, or a sweep file, through the commands' pipeline.

:func:`run_case` is the one place a validation run is started. It goes
through the pipeline of ``spa-mj simulate``, :func:`spa_mj.run.pipeline.run`:
the scenario with the overrides is loaded and validated, run to a verdict
(the step check, the statuses, MuJoCo's automatic refinement) and written
into an atomic results folder (complete or absent). :func:`run_study` writes the sweep file the case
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
    """What ``spa-mj simulate`` checks before a run (:func:`spa_mj.run.pipeline.validate`): the
    assembly, the engine's support for it, the refined run of a requested step check."""
    from spa_mj.run import pipeline

    pipeline.validate(sc)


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


def run_case(scenario: Path, overrides, engine: str, out: Path) -> RunOutcome:
    """Run the scenario with ``overrides`` on ``engine`` into the results folder ``out``.

    Parameters
    ----------
    scenario : Path
        The scenario file (None: the built-in defaults).
    overrides : sequence of (str, object)
        As ``--set`` (dotted key, value), applied in order, then ``sim.engine``.
    engine : {"analytic", "mujoco"}
    out : Path
        The results folder (absent, or an earlier run's folder, which is replaced).

    Returns
    -------
    RunOutcome
        ``metrics`` is the run's ``metrics.json``; the status line is the pipeline's
        (:attr:`spa_mj.run.pipeline.Result.status_line`), with the step check's warning.
    """
    from spa_mj.run import pipeline
    from spa_mj.run.stepcheck import warning_line
    from spa_mj.scenario import load_scenario

    sc = load_scenario(scenario, [*overrides, ("sim.engine", engine)])
    result = pipeline.run(sc, out=Path(out), plots=False)
    line, warning = result.status_line, warning_line(result.metrics)
    if warning is not None:
        line = warning if line is None else f"{line}; {warning}"
    return RunOutcome(result.metrics, result.status, line, Path(out))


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
