"""Compare the two engines' verdicts point by point in the a x gamma study (spa_a_gamma.toml).

    python experiments/verdicts/compare.py results/verdicts [--json experiments/verdicts/spa_a_gamma.json]

For every (a, gamma) it pairs the analytic run (SciPy Radau: an implicit solver,
the reference) with the MuJoCo run (RK4 at 2e-5 s with the automatic
refinement) and prints: both statuses, both steady rms errors and their
relative difference, the MuJoCo step the verdict was earned at and its
refinements, and the saturated fractions. The criteria checked (and counted):
a resolved MuJoCo status equals the analytic one, the steady rms agrees within
2 %, the saturated fraction within 0.01. Unresolved MuJoCo points are counted
apart: they are no verdict, never a disagreement.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def compare(folder: Path) -> dict:
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    pairs: dict[tuple, dict] = {}
    for r in summary["points"]:
        pairs.setdefault((r["controller.a"], r["controller.gamma"]), {})[r["sim.engine"]] = r
    rows = []
    for (a, g), p in sorted(pairs.items()):
        an, mj = p["analytic"], p["mujoco"]
        metrics = json.loads((folder / mj["folder"] / "metrics.json").read_text(encoding="utf-8"))
        n = metrics["numerics"]
        ra, rm = an.get("rms_error_ss"), mj.get("rms_error_ss")
        rel = abs(ra - rm) / ra if ra and rm is not None else None
        sa, sm = an.get("saturated_fraction"), mj.get("saturated_fraction")
        rows.append({"a": a, "gamma": g, "analytic": an["status"], "mujoco": mj["status"], "rms_analytic": ra,
                     "rms_mujoco": rm, "rms_rel": rel, "timestep_used": n["timestep_used"],
                     "refinements": n["refinements"], "sentinel_first": n["attempts"][0]["sentinel"],
                     "max_loop_gain_analytic": an.get("max_loop_gain"), "saturated_analytic": sa,
                     "saturated_mujoco": sm,
                     "mujoco_wall_s": sum(t["wall_time_s"] for t in n["attempts"])})
    resolved = [r for r in rows if r["mujoco"] != "unresolved"]
    counts = {
        "points": len(rows),
        "mujoco_unresolved": len(rows) - len(resolved),
        "mujoco_refined": sum(r["refinements"] > 0 for r in rows),
        "resolved_status_equal": sum(r["mujoco"] == r["analytic"] for r in resolved),
        "resolved_status_differs": sum(r["mujoco"] != r["analytic"] for r in resolved),
        "resolved_ok_rms_within_2pct": sum(r["mujoco"] == r["analytic"] == "ok" and r["rms_rel"] is not None
                                           and r["rms_rel"] <= 0.02 for r in resolved),
        "resolved_ok_rms_beyond_2pct": sum(r["mujoco"] == r["analytic"] == "ok" and r["rms_rel"] is not None
                                           and r["rms_rel"] > 0.02 for r in resolved),
        "saturated_within_0.01": sum(r["saturated_analytic"] is not None and r["saturated_mujoco"] is not None
                                     and abs(r["saturated_analytic"] - r["saturated_mujoco"]) <= 0.01
                                     for r in resolved),
    }
    return {"study": str(folder), "counts": counts, "rows": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--json", type=Path, help="also write the comparison as JSON")
    args = ap.parse_args(argv)
    doc = compare(args.folder)
    print(f"{'a':>6} {'gamma':>7} {'analytic':>10} {'mujoco':>10} {'rms an':>9} {'rms mj':>9} {'rel':>7} "
          f"{'h used':>8} {'ref':>3} {'sent0':>6}")
    for r in doc["rows"]:
        rel = "" if r["rms_rel"] is None else f"{r['rms_rel']:.3g}"
        rm = "" if r["rms_mujoco"] is None else f"{r['rms_mujoco']:.4g}"
        s0 = "" if r["sentinel_first"] is None else f"{r['sentinel_first']:.3g}"
        print(f"{r['a']:>6g} {r['gamma']:>7g} {r['analytic']:>10} {r['mujoco']:>10} {r['rms_analytic']:>9.4g} "
              f"{rm:>9} {rel:>7} {r['timestep_used']:>8.3g} {r['refinements']:>3} {s0:>6}")
    print(json.dumps(doc["counts"], indent=1))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
