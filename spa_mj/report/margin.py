"""The report of a margin search folder (``spa-mj margin --out``): the search, point by point."""

from __future__ import annotations

import io
import math
from pathlib import Path

from spa_mj.report.html import badge, cell, esc, figure, kv_table, png_uri, table, value
from spa_mj.report.run_page import read_json
from spa_mj.report.study import href

__all__ = ["margin_sections"]

_FACTS = ("key", "unit", "metric", "metric_unit", "limit", "limit_spec", "range", "tolerance", "snap", "direction",
          "scenario", "engine", "controller", "margin", "all_pass", "monotone", "metric_monotone", "first_failure",
          "bracket", "wall_time_s")


def _figure(doc: dict) -> str:
    evs = [e for e in doc.get("evaluations", []) if isinstance(e, dict)]
    pts = [(e.get("value"), e.get("metric"), e.get("pass")) for e in evs]
    pts = [(x, y, p) for x, y, p in pts if isinstance(x, (int, float)) and isinstance(y, (int, float))
           and math.isfinite(x) and math.isfinite(y)]
    if not pts:
        return ""
    from spa_mj.run.plots import pyplot

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.4))
    for ok, mark, col, lab in ((True, "o", "tab:green", "passes"), (False, "x", "tab:red", "fails")):
        sel = [(x, y) for x, y, p in pts if bool(p) is ok]
        if sel:
            ax.plot([x for x, _ in sel], [y for _, y in sel], mark, color=col, label=lab)
    lim = doc.get("limit")
    if isinstance(lim, (int, float)) and math.isfinite(lim):
        ax.axhline(lim, color="k", ls="--", lw=0.9, label=f"limit {lim:.4g}")
    mg = doc.get("margin")
    if isinstance(mg, (int, float)) and math.isfinite(mg):
        ax.axvline(mg, color="tab:blue", ls=":", lw=1.0, label=f"margin {mg:.4g}")
    ax.set_xlabel(f"{doc.get('key', 'key')} ({doc.get('unit', '')})")
    ax.set_ylabel(f"{doc.get('metric', 'metric')} ({doc.get('metric_unit', '')})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, metadata={"Software": None})
    plt.close(fig)
    return figure(png_uri(buf.getvalue()), "the search: every evaluated value, its metric and the limit")


def margin_sections(folder: Path, page_dir: Path) -> list[tuple[str, str, str]]:
    """The sections of a margin search's page."""
    doc = read_json(folder / "margin.json")
    if not isinstance(doc, dict):
        return [("search", "Search", '<p class="muted">no readable margin.json in this folder</p>\n')]
    facts = kv_table([(k, value(doc[k])) for k in _FACTS if k in doc])
    ref = doc.get("reference")
    if isinstance(ref, dict):
        facts += "<h3>reference run (the scenario as given)</h3>\n" + kv_table([(k, value(v)) for k, v in ref.items()])
    rows, cls = [], []
    for i, e in enumerate(doc.get("evaluations", [])):
        if not isinstance(e, dict):
            continue
        f = folder / e["folder"] if isinstance(e.get("folder"), str) else None
        link = href(f, page_dir) if f is not None and f.exists() else None
        rows.append([i, e.get("value"), e.get("stage"), cell(None, raw=badge(e.get("status"))), e.get("metric"),
                     "yes" if e.get("pass") else "no", e.get("diverged_at"),
                     cell(None, link=link, raw=esc(e.get("folder", ""))) if link else e.get("folder", "")])
        cls.append(None if e.get("pass") else "bad")
    unit, munit = doc.get("unit", ""), doc.get("metric_unit", "")
    tbl = table(("#", f"{doc.get('key', 'value')} ({unit})", "stage", "status", f"{doc.get('metric', 'metric')} ({munit})",
                 "pass", "diverged at (s)", "folder"), rows, sortable=True, row_class=cls, table_id="evaluations-table")
    return [("result", "Result", facts), ("search", "Search, point by point", _figure(doc) + tbl)]
