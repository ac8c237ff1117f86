"""The one path from a scenario to a verdict: validate, run (refining the step when in doubt), classify, write.

Every command that runs a scenario goes through here: ``spa-mj simulate``,
the points of a sweep, tuning trials, margin evaluations, the paper's runs
and the validation cases. Each rule is applied once:

1. :func:`validate`: the scenario file's own rules were applied when it was
   loaded (:func:`spa_mj.scenario.load_scenario`); here the scenario is
   assembled and the engine is asked, after assembly, whether it can run what
   was assembled (:func:`spa_mj.engines.support.unsupported`), and whether a
   requested step check's refined run can run.
2. :func:`evaluate`: the run, its step check when asked, the status of
   :func:`spa_mj.run.numerics.classify`, and on MuJoCo the automatic
   refinement (below).
3. :func:`run`: both, and the results folder when asked.

Refinement (``sim.refine = "auto"``, MuJoCo): a run whose numerical sentinel
tripped, that ended ``lost_track`` or ``diverged``, or whose requested step
check disagreed is rerun at ``timestep / 2``, ``/ 4``, ... up to
``sim.max_refinements`` halvings (and never past the MuJoCo step limit, nor
on when the sentinel is out of the ladder's reach:
:func:`spa_mj.run.numerics.out_of_reach`). It
stops at the first step that agrees with the one before it
(:func:`spa_mj.run.numerics.agree`: same status, steady metrics within 1 %)
and whose own sentinel is quiet; that finest run is the result, and
``numerics.timestep_used`` records its step. When no such step is reached
the status is ``unresolved``: the testbed gives no verdict on the
controller. With ``sim.refine = "off"`` a tripped sentinel or a failed step
check makes the run ``unresolved`` at once.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from spa_mj.run.outputs import EXIT_CODES

__all__ = ["Result", "validate", "evaluate", "would_refine", "run", "run_into", "status_line"]


@dataclass(frozen=True)
class Result:
    """The outcome of one scenario.

    Attributes
    ----------
    scenario : Scenario
        The scenario as given (its ``scenario.toml`` reruns the identical run).
    record : Record
        The reported run (the finest step of a refinement).
    metrics : dict
        ``metrics.json`` (docs/results.md): the metrics, ``status``,
        ``status_reason``, ``numerics`` and the run facts.
    folder : Path or None
        The results folder, when one was written.
    """

    scenario: object
    record: object
    metrics: dict
    folder: Path | None = None

    @property
    def status(self) -> str:
        """One of :data:`spa_mj.run.outputs.STATUSES`."""
        return self.metrics["status"]

    @property
    def exit_code(self) -> int:
        """0 ok, 1 lost_track or diverged, 3 unresolved."""
        return EXIT_CODES[self.status]

    @property
    def status_line(self) -> str | None:
        """One line saying why the status is not ok (None for ok)."""
        return status_line(self.metrics)


def status_line(doc: dict) -> str | None:
    """The one line that explains a non-ok status of a metrics document (None for ok)."""
    status = doc.get("status")
    if status in (None, "ok"):
        return None
    label = {"lost_track": "LOST TRACK", "diverged": "DIVERGED", "unresolved": "UNRESOLVED", "failed": "FAILED"}
    reason = doc.get("status_reason") or "no reason recorded"
    return f"{label.get(status, status.upper())}{' ' if reason.startswith('at t = ') else ': '}{reason}"


def _refuse(scenario, problem: str):
    from spa_mj.infra.errors import ScenarioError

    where = getattr(scenario, "source", None)
    raise ScenarioError(f"{where}: {problem}" if where else problem)


def validate(scenario):
    """Assemble ``scenario`` and apply every rule that needs the assembly; return the :class:`Assembly`.

    Raises
    ------
    ScenarioError
        One line: the engine cannot run what was assembled, or the refined
        run of a requested step check cannot run.
    """
    from spa_mj.engines.support import unsupported
    from spa_mj.run import stepcheck
    from spa_mj.run.assemble import assemble

    assembly = assemble(scenario)
    problem = unsupported(assembly.plant, assembly.sim) or stepcheck.refinement_problem(assembly.plant, assembly.sim)
    if problem is not None:
        _refuse(scenario, problem)
    return assembly


def _num(v) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _attempt(sim, record, doc: dict, status: str, sentinel: float) -> dict:
    """One entry of ``numerics.attempts``: a run's step, verdict, steady error and cost."""
    return {"timestep": float(sim.timestep) if sim.engine == "mujoco" else None, "status": status,
            "sentinel": _num(sentinel), "rms_error_ss": doc.get("rms_error_ss"),
            "wall_time_s": float(record.wall_time_s), "setup_time_s": float(record.setup_time_s),
            "steps": int(record.steps)}


def _measure(assembly, record, extra: dict | None = None):
    """``(doc, status, reason, sentinel, max_loop_gain)`` of one recorded run (doc without the verdict)."""
    from spa_mj.run.numerics import classify, sentinel
    from spa_mj.run.results import metrics_document

    doc = metrics_document(record, assembly.scenario, extra)
    status, reason = classify(record, doc, assembly)
    return (doc, status, reason, *sentinel(record, assembly))


def _in_doubt(sent: float, status: str, step_bad: bool) -> bool:
    from spa_mj.run.numerics import TRIP

    return sent > TRIP or step_bad or status in ("lost_track", "diverged")


def would_refine(assembly, record) -> bool:
    """Would :func:`evaluate` of this first run (no step check) rerun it at a finer step?

    A batch of MuJoCo points holds the process's callbacks while it steps: the
    points it answers True for are evaluated after the batch has finished.
    """
    if assembly.sim.engine != "mujoco" or assembly.sim.refine != "auto":
        return False
    _doc, status, _reason, sent, _gain = _measure(assembly, record)
    return _in_doubt(sent, status, False)


def evaluate(assembly, record=None):
    """:func:`_evaluate` under one BLAS thread (:mod:`spa_mj.infra.blas`): the same bits from any caller."""
    from spa_mj.infra.blas import one_blas_thread

    with one_blas_thread():
        return _evaluate(assembly, record)


def _evaluate(assembly, record=None):
    """Run ``assembly`` to a verdict. Returns ``(record, metrics)`` (see the module docstring).

    ``metrics`` is the complete ``metrics.json`` document of the reported run.
    ``record``, when given, is the run at the scenario's own settings, made
    already (a batch of MuJoCo points steps them together; a step check is
    then not asked for): only the verdict and any refinement are done here.
    """
    from spa_mj.engines import simulate
    from spa_mj.engines.support import unsupported
    from spa_mj.run import stepcheck
    from spa_mj.run.numerics import OUT_OF_REACH, TRIP, agree, out_of_reach

    sim = assembly.sim
    record, extra = stepcheck.run(assembly) if record is None else (record, {})
    doc, status, reason, sent, gain = _measure(assembly, record, extra)
    attempts = [_attempt(sim, record, doc, status, sent)]
    step_bad = bool(extra) and not extra["step_check"]["converged"]
    doubt = _in_doubt(sent, status, step_bad)
    resolved = status != "unresolved"
    if sim.engine == "mujoco" and doubt:
        if sim.refine == "off":
            if sent > TRIP or step_bad:
                resolved = False
                reason = ("the numerical sentinel tripped" if sent > TRIP else "the step check disagreed") + \
                         f" at sim.timestep = {sim.timestep:g} s and sim.refine = 'off'"
        else:
            resolved, why, reach = False, "sim.max_refinements = 0", True
            prev = (doc, status)
            for k in range(1, sim.max_refinements + 1):
                if out_of_reach(sent, sim.max_refinements - k + 1):
                    why = (f"the sentinel, {sent:.3g} at {attempts[-1]['timestep']:g} s, would still be above "
                           f"{OUT_OF_REACH:g} times its trip level at the finest step sim.max_refinements allows, "
                           f"{sim.timestep / 2 ** sim.max_refinements:g} s")
                    reach = False
                    break
                fine_sim = dataclasses.replace(sim, timestep=sim.timestep / 2 ** k, step_check=False)
                if unsupported(assembly.plant, fine_sim) is not None:
                    why = f"the next step, {fine_sim.timestep:g} s, passes the MuJoCo step limit"
                    break
                fine = dataclasses.replace(assembly, sim=fine_sim, scenario=assembly.scenario.replace(sim=fine_sim))
                record = simulate(fine)
                doc, status, reason, sent, gain = _measure(fine, record)
                attempts.append(_attempt(fine_sim, record, doc, status, sent))
                ok, why = agree(prev[0], doc, prev[1], status, sim.record_dt)
                if ok and sent <= TRIP:
                    resolved = True
                    break
                if ok:
                    why = f"{why}, but the sentinel still trips ({sent:.3g} > {TRIP:g})"
                prev = (doc, status)
            if not resolved:
                steps = ", ".join(f"{a['timestep']:g} s {a['status']}" for a in attempts)
                reason = (f"no two successive steps agree with a quiet sentinel ({steps}): {why}" if reach
                          else f"refined no further ({steps}): {why}")
            if extra:
                doc["step_check"] = extra["step_check"]  # the step check of the run at sim.timestep
    if not resolved:
        status = "unresolved"
    doc.update(
        status=status,
        status_reason=reason,
        max_loop_gain=_num(gain),
        numerics={"sentinel": _num(sent), "tripped": not sent <= TRIP, "timestep_used": attempts[-1]["timestep"],
                  "refinements": len(attempts) - 1, "resolved": resolved, "attempts": attempts},
    )
    if status == "unresolved" and record.extra.get("unresolved"):
        doc.update(diverged=False, diverged_at=None, diverged_reason=None)  # the work bound stopped it
    return record, doc


def run_into(scenario, folder, plots: bool = False, assembly=None) -> Result:
    """Validate (unless ``assembly`` is given), evaluate and write the results INTO the open ``folder``."""
    from spa_mj.run.results import write_results

    assembly = validate(scenario) if assembly is None else assembly
    record, doc = evaluate(assembly)
    write_results(record, scenario, folder, plots=plots, doc=doc)
    return Result(scenario, record, doc, Path(folder))


def run(scenario, out=None, plots: bool = False) -> Result:
    """Validate and run ``scenario``; with ``out``, write its results folder there.

    The folder is claimed before the run (a bad ``out`` is refused at once)
    and published complete when the run has been written
    (:func:`spa_mj.infra.folders.atomic_folder`).
    """
    assembly = validate(scenario)
    if out is None:
        record, doc = evaluate(assembly)
        return Result(scenario, record, doc)
    from spa_mj.infra.folders import atomic_folder

    with atomic_folder(Path(out), "run") as folder:
        result = run_into(scenario, folder, plots=plots, assembly=assembly)
    return dataclasses.replace(result, folder=Path(out))
