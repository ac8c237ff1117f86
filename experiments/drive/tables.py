"""The markdown tables of docs/drive.md from a drive study's summary.csv.

    python experiments/drive/tables.py results/sweep-drive/summary.csv

One row per controller x estimator x torque limit, one column per encoder
setting; each cell is the steady rms error (rad), **lost** when the run lost
track (sim.max_tracking_error), **diverged** / **failed** otherwise.
"""

from __future__ import annotations

import csv
import json
import sys


def _kind(cell: str) -> str:
    try:
        return json.loads(cell)["kind"]
    except (ValueError, KeyError, TypeError):
        return cell


def table(path: str) -> str:
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    encoders = sorted({int(r["sensor.encoder_counts"]) for r in rows}, key=lambda n: (n != 0, -n))
    names = {0: "exact"}
    out = ["| controller | estimator | limit (N·m) | " + " | ".join(names.get(n, str(n)) for n in encoders) + " |",
           "|---|---|---|" + "---|" * len(encoders)]
    cells: dict = {}
    order: list = []
    for r in rows:
        key = (_kind(r["controller"]), r["controller.estimator"], float(r["plant.torque_limit"]))
        if key not in cells:
            cells[key] = {}
            order.append(key)
        rms = r.get("rms_error_ss") or ""
        value = f"{float(rms):.3g}" if rms else "n/a"
        if r.get("lost_track") == "True":
            value = f"**lost** {value}"
        elif r["status"] == "diverged":
            value = "**diverged**"
        elif r["status"] == "failed":
            value = "**failed**"
        cells[key][int(r["sensor.encoder_counts"])] = value
    first = {pos: list(dict.fromkeys(k[pos] for k in order)) for pos in range(3)}
    order.sort(key=lambda k: tuple(first[pos].index(k[pos]) for pos in range(3)))
    for key in order:
        kind, est, limit = key
        out.append(f"| {kind} | {est} | {'none' if limit == 0 else f'{limit:g}'} | "
                   + " | ".join(cells[key].get(n, "") for n in encoders) + " |")
    return "\n".join(out)


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(table(p))
        print()
