"""``spa-mj bench``: speed figures, each a ratio of two costs measured side by side in one run.

The machines are shared (two cores, other jobs), so no figure is an absolute
time compared with a number measured elsewhere: each is a ratio ``A / B``
of two costs measured in the same process, alternately, round by round
(:mod:`.core`), printed with the 1-minute load average before and after.
Speed is never asserted in tests; this command is where it is checked.

Figures (:func:`plans`; groups for ``--only`` in brackets):

* [step] closed-loop ``mj_step`` with the native callbacks / bare
  ``mj_step`` of the same compiled model: SPA (goal <= 1.3) and the
  full-weight network (goal <= 1.5) under Euler and RK4; the Python
  callbacks' ratio beside each, for comparison (no goal);
* [run] the paper's run 1 (the defaults) on MuJoCo with
  ``sim.callbacks = "native"``, the engine's record loop included
  (``record.wall_time_s``) / bare stepping of as many steps (goal <= 1.5);
  and the cold start: a short ``spa-mj simulate --engine mujoco`` in a fresh
  process, once the compiled kernels are in the on-disk cache / the same
  command with ``--engine analytic`` (goal <= 1.5; :mod:`.cold_figs`);
* [threads] throughput of the engine's batch runner on 2 threads / on 1
  thread (goal >= 1.8 on a quiet machine), and of bare ``mj_step`` calls
  on threads (no goal: the scaling the runner can at best reach);
* [eval] full_rbf / SPA cost per controller evaluation at 9, 81, 729
  centres, compiled and in Python (no goal: how the cost scales);
* [analytic] full_rbf / SPA wall time on the analytic engine (no goal).

``--quick`` shortens every block and run (and defaults to fewer rounds);
its figures are noisier.
"""

from __future__ import annotations

import json
import sys
import time

from spa_mj.bench.cold_figs import cold_start_plan
from spa_mj.bench.core import (
    Figure,
    Goal,
    OtherCpu,
    Pair,
    PairResult,
    Plan,
    Side,
    load_1min,
    machine,
    measure_pair,
    run_plan,
)
from spa_mj.bench.eval_figs import analytic_plan, eval_plans
from spa_mj.bench.mujoco_figs import paper_run_plan, step_plans, threads_plans, verdict_plan
from spa_mj.bench.report import document, figure_lines, footer_lines, header_lines

__all__ = ["GROUPS", "REPEAT_RANGE", "Side", "Pair", "Plan", "PairResult", "Goal", "Figure", "measure_pair",
           "run_plan", "plans", "run", "main"]

#: Figure groups, in the order they run.
GROUPS = ("step", "run", "threads", "eval", "analytic")
#: Allowed ``--repeat`` (rounds per figure).
REPEAT_RANGE = (1, 50)
#: Default rounds per figure: full, quick.
DEFAULT_REPEAT = {False: 7, True: 3}

# Work per block: full mode, and the factor --quick applies.
_FULL = {
    "step_nstep": {"Euler": 20_000, "RK4": 5_000},
    "run_t_final": 20.0,   # s: the paper's run
    "verdict_t_final": 5.0,  # s: the verdict's overhead (shorter: each round runs it twice)
    "threads_sim_s": 0.5,  # s of simulated time per MjData (bare threads)
    "threads_run_s": 2.0,  # s: each of the 4 runs of the batch
    "eval_compiled": 400_000,
    "eval_python": 20_000,
    "analytic_t_final": 5.0,
    "cold_t_final": 0.1,   # s: the short cold simulate (the same in --quick)
}
_QUICK = 0.05
#: Other processes using this many CPUs or more: not a quiet machine (said beside the threads goal).
_QUIET_OTHERS = 0.2


def plans(quick: bool = False, only=None) -> list[Plan]:
    """The figures to measure, in order (``only``: a subset of :data:`GROUPS`)."""
    f = _QUICK if quick else 1.0
    want = set(GROUPS if only is None else only)
    out: list[Plan] = []
    if "step" in want:
        out += step_plans({k: max(200, int(v * f * 2)) for k, v in _FULL["step_nstep"].items()})
    if "run" in want:
        out.append(paper_run_plan(1.0 if quick else _FULL["run_t_final"]))
        out.append(verdict_plan(1.0 if quick else _FULL["verdict_t_final"]))
        out.append(cold_start_plan(_FULL["cold_t_final"]))
    if "threads" in want:
        nstep = int(round(_FULL["threads_sim_s"] * f / _default_timestep()))
        out += threads_plans(nstep, _FULL["threads_run_s"] * f)
    if "eval" in want:
        out += eval_plans(int(_FULL["eval_compiled"] * f), int(_FULL["eval_python"] * f),
                          2.0 if quick else _FULL["run_t_final"])
    if "analytic" in want:
        out.append(analytic_plan(0.5 if quick else _FULL["analytic_t_final"]))
    return out


def _default_timestep() -> float:
    from spa_mj.scenario import load_scenario

    return float(load_scenario(None, []).sim.timestep)


def run(quick: bool = False, repeat: int | None = None, swap: bool = True, only=None, progress=None) -> dict:
    """Measure every planned figure; return the JSON document (:func:`~spa_mj.bench.report.document`).

    ``progress(lines)`` is called with the header, each figure's lines as it
    completes, and the footer (the table, streamed).
    """
    if repeat is None:
        repeat = DEFAULT_REPEAT[bool(quick)]
    lo, hi = REPEAT_RANGE
    if not lo <= repeat <= hi:
        raise ValueError(f"repeat must be from {lo} to {hi}")
    mode = "quick" if quick else "full"
    say = progress or (lambda lines: None)
    info = machine()
    t0 = time.perf_counter()
    before = load_1min()
    meter = OtherCpu()
    say(header_lines(mode, repeat, swap, info, before))
    figures = []
    for plan in plans(quick, only):
        fig = run_plan(plan, repeat, swap=swap)
        busy = fig.other_cpu
        if fig.group == "threads" and fig.goal is not None and busy is not None and busy >= _QUIET_OTHERS:
            fig.notes.append(f"the goal is for a quiet machine: other processes used {busy:.2f} of "
                             f"{info['cpus_usable']} CPUs meanwhile")
        figures.append(fig)
        say(figure_lines(fig))
    after = load_1min()
    others = meter.read()
    elapsed = time.perf_counter() - t0
    say(footer_lines(figures, after, elapsed, others))
    return document(mode, repeat, swap, info, (before, after), elapsed, figures, others)


def main(quick: bool = False, as_json: bool = False, repeat: int | None = None, swap: bool = True,
         only=None) -> int:
    """``spa-mj bench``: print the table (or, with ``as_json``, one JSON object).

    Returns 0, or 1 when a figure could not be measured (its line says why).
    """

    def stream(lines):
        print("\n".join(lines), flush=True)

    doc = run(quick, repeat, swap, only, progress=None if as_json else stream)
    if as_json:
        print(json.dumps(doc, indent=2, allow_nan=False, ensure_ascii=False))
    sys.stdout.flush()
    return 1 if any(f["error"] for f in doc["figures"].values()) else 0
