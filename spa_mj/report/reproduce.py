"""The report of a reproduce folder (``spa-mj reproduce``): the claims, the runs, the figures."""

from __future__ import annotations

from pathlib import Path

from spa_mj.report.figures import png_file_figure
from spa_mj.report.html import cell, esc, kv_table, table, value
from spa_mj.report.run_page import read_json
from spa_mj.report.study import points_block

__all__ = ["reproduce_sections"]

_FIGS = (("paper_figs_3_to_6.png", "the paper's Figs. 3-6 redrawn from the two engaged runs"),
         ("tracking_errors.png", "tracking errors of the engaged runs"),
         ("fixed_scale_eps.png", "ε under a fixed input scale"))


def reproduce_sections(folder: Path, page_dir: Path) -> list[tuple[str, str, str]]:
    """The sections of a reproduce folder's page."""
    doc = read_json(folder / "summary.json")
    if not isinstance(doc, dict):
        return [("claims", "Claims", '<p class="muted">no readable summary.json in this folder</p>\n')]
    runs = [r for r in doc.get("runs", []) if isinstance(r, dict) and isinstance(r.get("name"), str)]
    anchor = {r["name"]: f"run-{i}" for i, r in enumerate(runs)}
    rows = []
    for c in doc.get("claims", []):
        if not isinstance(c, dict):
            continue
        links = ", ".join(f'<a href="#{anchor[n]}">{esc(n)}</a>' if n in anchor else esc(n)
                          for n in c.get("runs", []))
        measured = c.get("measured", "")
        if "id" in c:  # a theorem row: numbers in bound/measured, the text in detail
            measured = {True: "holds", False: "fails"}.get(c.get("holds"), "not measured") + f": {c.get('detail', '')}"
        rows.append([c.get("claim", ""), c.get("preset", ""), measured, cell(None, raw=links),
                     cell(None, raw=f"<code>{esc(c.get('command', ''))}</code>")])
    claims = table(("claim", "preset", "measured", "runs", "command"), rows, table_id="claims-table")
    facts = kv_table([(k, value(doc[k])) for k in ("command", "engine", "quick", "fixed_input_scale", "hh_off")
                      if k in doc])
    entries = []
    for r in runs:
        f = folder / r["name"]
        entries.append({"anchor": anchor[r["name"]], "label": r["name"], "row": r,
                        "folder": f if f.is_dir() else None, "metrics": read_json(f / "metrics.json")})
    tbl, secs = points_block(entries, ["role", "eps", "gamma", "eta", "preset", "max_hh_ss"], page_dir, "runs")
    figs = "".join(png_file_figure(folder / n, cap) for n, cap in _FIGS)
    return [
        ("claims", "Claims", facts + claims),
        ("figures", "Figures", figs or '<p class="muted">no figures (reproduce ran with --no-plots)</p>\n'),
        ("runs", "Runs", tbl),
        ("run-sections", "Each run", secs),
    ]
