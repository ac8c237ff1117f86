"""The cold-start figure of ``spa-mj bench``: a short ``spa-mj simulate`` in a fresh process.

``cold_start_mujoco``: the wall time of ``spa-mj simulate --engine mujoco
--set sim.t_final=T --set sim.t_steady=0 --no-plots`` in a fresh Python
process (interpreter start, imports, assembly, the native callbacks' setup,
the run and the results written) against the same command with ``--engine
analytic``, each round one of each, alternately. The warm-up round (not
counted) is the first MuJoCo process of the figure: it compiles whatever
the on-disk kernel cache (:mod:`spa_mj.native.cache`) lacks, so every
counted MuJoCo process is a second (or later) cold start, which loads the
compiled callbacks instead of compiling them (goal <= 1.5). The notes give
the warm-up's wall time, the median ``setup_time_s`` of the counted MuJoCo
runs (read from their metrics.json) and which callbacks ran.

The results go to a temporary folder that is removed when the figure ends.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from spa_mj.bench.core import Goal, Pair, Plan, Side

__all__ = ["COLD_GOAL", "cold_start_plan", "simulate_argv"]

#: MuJoCo (second cold process) / analytic, the same short simulate command.
COLD_GOAL = Goal("<=", 1.5)

#: How long one process may take before the figure gives up, s.
_TIMEOUT_S = 600.0


def simulate_argv(engine: str, t_final: float, out: Path) -> list[str]:
    """The command line of one cold ``spa-mj simulate`` (this interpreter, this spa_mj)."""
    code = "import sys; from spa_mj.cli import main; sys.exit(main(sys.argv[1:]))"
    return [sys.executable, "-c", code, "simulate", "--engine", engine, "--set", f"sim.t_final={t_final:g}",
            "--set", "sim.t_steady=0", "--no-plots", "--out", str(out)]


def cold_start_plan(t_final: float = 0.1) -> Plan:
    """The figure (``t_final``: simulated seconds of each run)."""

    def build() -> Pair:
        tmp = tempfile.TemporaryDirectory(prefix="spa_mj_bench_cold_")
        root = Path(tmp.name)
        seen = {"mujoco": [], "analytic": []}  # (wall s, metrics.json or None) of every process, in order
        failures: list[str] = []

        def side(engine: str) -> Side:
            def fn() -> float:
                out = root / f"{engine}-{len(seen[engine])}"
                argv = simulate_argv(engine, t_final, out)
                t0 = time.perf_counter()
                proc = subprocess.run(argv, capture_output=True, text=True, timeout=_TIMEOUT_S)
                wall = time.perf_counter() - t0
                if proc.returncode != 0:
                    last = (proc.stderr.strip().splitlines() or ["(no message)"])[-1]
                    raise RuntimeError(f"spa-mj simulate --engine {engine} exited {proc.returncode}: {last}")
                try:
                    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
                except (OSError, ValueError) as exc:
                    failures.append(f"{engine}: metrics.json unreadable ({exc})")
                    doc = None
                seen[engine].append((wall, doc))
                return wall

            label = f"simulate --engine {engine}" + (", cache warm" if engine == "mujoco" else "")
            return Side(label, fn, 1, "process")

        def checks() -> list[str]:
            notes = [f"{t_final:g} s runs, --no-plots, each in a fresh process (interpreter start included)"]
            runs = seen["mujoco"]
            if runs:
                notes.append(f"warm-up MuJoCo process (compiles what the kernel cache lacks): {runs[0][0]:.2f} s")
                counted = [doc for _, doc in runs[1:] if doc]
                setups = [float(doc["setup_time_s"]) for doc in counted if "setup_time_s" in doc]
                if setups:
                    notes.append(f"median setup_time_s of the counted MuJoCo runs: {statistics.median(setups):.3f} s")
                ran = sorted({str(doc.get("callbacks", "not reported")) + (
                    f" ({doc['callbacks_fallback']})" if doc.get("callbacks_fallback") else "") for doc in counted})
                notes.append("callbacks that ran: " + ", ".join(ran))
            try:
                from spa_mj.native.cache import FOLDER

                notes.append(f"kernel cache: {FOLDER if FOLDER is not None else 'off (no writable folder)'}")
            except ImportError as exc:  # numba missing: the MuJoCo runs fell back to Python
                notes.append(f"kernel cache: unavailable ({exc})")
            return notes + failures

        return Pair(side("mujoco"), side("analytic"), [checks], close=tmp.cleanup)

    return Plan("cold_start_mujoco", "run",
                f"cold simulate {t_final:g} s: MuJoCo, cached / analytic", build, COLD_GOAL)
