"""The robustness margins table of docs/margins.md: `spa-mj margin` for each controller and imperfection.

Run from the repository root (about 20 CPU minutes on MuJoCo at the defaults)::

    nice -n 10 python experiments/margins/margins.py --jobs 2 --out results/margins

Each margin is one ``spa-mj margin ... --json --out OUT/<controller>-<name>``
command (printed before it runs, and listed in OUT/margins.json with its
result); ``--jobs N`` runs N of them at once (each is one process running its
evaluations one after the other). ``--only spa,lqr`` and ``--keys backlash``
select a subset; a later invocation into the same OUT replaces the cells it
reruns and keeps the others. The table (markdown) is written to OUT/table.md
and printed.

The criterion, for every margin: the steady rms tracking error
``rms_error_ss`` over [3, 6.142] s of experiments/margins/run1_mujoco.toml
stays <= 0.05 rad, and the run does not diverge.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIO = "experiments/margins/run1_mujoco.toml"
LIMIT = "0.05"
METRIC = "rms_error_ss"
COARSE = "5"

CONTROLLERS = {
    "spa": None,  # the scenario's own [controller]
    "full_rbf": '{kind = "full_rbf", eps = 0.1, gamma = 10.0, eta = 10.0, rbf = { input_scale = "auto" }}',
    "lqr": '{kind = "lqr"}',
    "pid": '{kind = "pid"}',
}

#: name -> (key, LO,HI, tolerance, direction, extra --set, what the column says)
KEYS = {
    "backlash": ("plant.backlash", "0,0.04", "0.001", "up", [], "backlash b (rad)"),
    "drive_friction": ("plant.drive_friction", "0,2", "0.05", "up", [], "drive Coulomb friction (N m)"),
    "load_friction": ("plant.load_friction", "0,2", "0.05", "up", [], "load Coulomb friction (N m)"),
    "k_softer": ("plant.k", "2,8.45", "0.1", "down", ["nominal.k=8.45"], "softest plant k, nominal 8.45 (N m/rad)"),
    "k_stiffer": ("plant.k", "8.45,30", "0.25", "up", ["nominal.k=8.45"], "stiffest plant k, nominal 8.45 (N m/rad)"),
    "control_period": ("sim.control_period", "1e-4,2e-2", "5e-4", "up", ["sim.control_mode=sampled"],
                       "sampled control period (s)"),
}

#: (controller, name) -> (LO,HI, tolerance): wider ranges where the default one all passed (lqr; spa's drive
#: friction) and a finer one where its LO already failed (spa's control period: 0.36 rad at 1e-4 s).
RANGES = {
    ("lqr", "backlash"): ("0,0.5", "0.01"),
    ("lqr", "drive_friction"): ("0,10", "0.25"),
    ("lqr", "load_friction"): ("0,10", "0.25"),
    ("lqr", "k_softer"): ("0.5,8.45", "0.1"),
    ("spa", "drive_friction"): ("0,10", "0.25"),
    ("spa", "control_period"): ("2e-5,1e-4", "2e-5"),
}


def command(controller: str, name: str, out: Path) -> list[str]:
    """The ``spa-mj margin`` command of one table cell."""
    key, rng, tol, direction, sets, _ = KEYS[name]
    rng, tol = RANGES.get((controller, name), (rng, tol))
    argv = ["spa-mj", "margin", SCENARIO, "--key", key, "--metric", METRIC, "--limit", LIMIT,
            f"--range={rng}", "--tol", tol, "--coarse", COARSE, "--direction", direction]
    for s in sets:
        argv += ["--set", s]
    if CONTROLLERS[controller] is not None:
        argv += ["--set", f"controller={CONTROLLERS[controller]}"]
    return argv + ["--json", "--quiet", "--out", str(out / f"{controller}-{name}")]


def _run(argv: list[str]) -> dict:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "spa_mj.cli", *argv[1:]], capture_output=True, text=True,
                          encoding="utf-8")
    wall = time.monotonic() - t0
    if proc.returncode not in (0, 1) or not proc.stdout.strip():
        return {"command": shlex.join(argv), "error": proc.stderr.strip()[-500:], "exit": proc.returncode,
                "wall_s": wall}
    return {"command": shlex.join(argv), "exit": proc.returncode, "wall_s": wall, "result": json.loads(proc.stdout)}


def cell(res: dict) -> str:
    """A table cell: the margin with its bracket, or why there is none."""
    if "result" not in res:
        return "error"
    d = res["result"]
    if d["margin"] is None:
        first = d["evaluations"][0]
        m = first["status"] if first["metric"] is None else f"{first['metric']:.3g} rad"
        text = f"none ({m} already at {first['value']:g})"
        passing = [e["value"] for e in d["evaluations"] if e["pass"]]
        if passing:
            text += f"; not monotone: passes at {', '.join(f'{v:g}' for v in passing)}"
        return text
    rel = "<=" if d["direction"] == "down" else ">="
    if d["all_pass"]:
        return f"{rel} {d['margin']:.4g} (range end)"
    a, b = d["bracket"]
    text = f"{a:.4g} (fails at {b:.4g})"
    return text + ("; not monotone" if not d["monotone"] else "")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--out", default="results/margins")
    p.add_argument("--only", default=",".join(CONTROLLERS))
    p.add_argument("--keys", default=",".join(KEYS))
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    controllers = [c for c in args.only.split(",") if c]
    names = [k for k in args.keys.split(",") if k]
    cells = [(c, n) for c in controllers for n in names]
    cmds = {cn: command(*cn, out) for cn in cells}
    for cn in cells:
        print(shlex.join(cmds[cn]), flush=True)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = dict(zip(cells, pool.map(lambda cn: _run(cmds[cn]), cells), strict=True))
    done = out / "margins.json"
    if done.is_file():  # cells of an earlier invocation that this one did not rerun
        for old in json.loads(done.read_text(encoding="utf-8")):
            cn = (old.pop("controller"), old.pop("name"))
            if cn not in results and cn[0] in CONTROLLERS and cn[1] in KEYS:
                results[cn] = old
    controllers = [c for c in CONTROLLERS if any(k[0] == c for k in results)]
    names = [n for n in KEYS if any(k[1] == n for k in results)]
    cells = [(c, n) for c in controllers for n in names if (c, n) in results]
    doc = [{"controller": c, "name": n, **results[(c, n)]} for c, n in cells]
    done.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    head = "| controller | " + " | ".join(KEYS[n][5] for n in names) + " |"
    lines = [head, "|" + "---|" * (len(names) + 1)]
    for c in controllers:
        lines.append(f"| {c} | " + " | ".join(cell(results[(c, n)]) if (c, n) in results else "" for n in names)
                     + " |")
    table = "\n".join(lines) + "\n"
    (out / "table.md").write_text(table, encoding="utf-8")
    print(table)
    for c, n in cells:
        r = results[(c, n)]
        print(f"{c:9s} {n:15s} {r['wall_s']:7.1f} s  {len(r.get('result', {}).get('evaluations', []))} runs   "
              f"{r['command']}")
    return 0 if all("result" in r for r in results.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
