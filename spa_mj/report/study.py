"""The report of a study folder (``spa-mj sweep``) and of any folder of run folders.

A study page stays light however many points it has: the point table and
one short section per point (its status, metrics and a link to its folder);
the figures are the study figures only.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

from spa_mj.report.figures import png_file_figure
from spa_mj.report.html import BAD_STATUSES, badge, cell, esc, kv_table, pre, table, value
from spa_mj.report.run_page import point_html, read_json
from spa_mj.run.outputs import STATUSES
from spa_mj.report.units import POINT_METRICS, unit_of

__all__ = ["sweep_sections", "collection_sections", "href", "run_folders", "nested_outputs", "points_block", "MAX_DEPTH"]

_STAT_COLS = ("n", "mean", "median", "p95", "max", "cvar95")
_CSV_ROWS = 5000  # rows of a results table shown in full; more are cut with a note


def href(target: Path, page_dir: Path) -> str:
    """The relative address of ``target`` from a page in ``page_dir`` (a folder ends in ``/``)."""
    rel = os.path.relpath(target, page_dir).replace(os.sep, "/")
    return rel + "/" if target.is_dir() and not rel.endswith("/") else rel


def _design_from_points(points: list[dict]) -> dict:
    keys = []
    for p in points:
        for k in p:
            if k == "folder":
                break
            if k != "index" and k not in keys:
                keys.append(k)
    return {"kind": "?", "keys": keys}


def _design_html(summary: dict, points: list[dict]) -> str:
    design = summary.get("design") if isinstance(summary.get("design"), dict) else None
    d = design or _design_from_points(points)
    rows = []
    for k in d.get("keys", []):
        seen = []
        for p in points:
            if k in p and p[k] not in seen:
                seen.append(p[k])
        if d.get("kind") == "random" and isinstance(d.get("distributions"), dict):
            spec = value(d["distributions"].get(k, ""))
        elif isinstance(d.get("values"), dict) and k in d["values"]:
            spec = value(list(d["values"][k]))
        else:
            spec = value(seen)
        rows.append((cell(None, raw=f"<code>{esc(k)}</code>"), cell(None, raw=esc(spec)), len(seen)))
    kind = d.get("kind", "?")
    head = (f"<p>design: <b>{esc(kind)}</b>"
            + (f", n = {esc(d['n'])}, seed = {esc(d['seed'])}" if kind == "random" and "n" in d else "")
            + (" (read from the points: this summary.json does not record its design)" if design is None else "")
            + f"; {len(points)} points.</p>\n")
    return head + table(("varied key", "values / distribution", "distinct values"), rows)


def _stats_html(stats: dict, metrics) -> str:
    counts = [(k, value(v)) for k, v in stats.items() if not isinstance(v, dict)]
    parts = ["<h3>status counts and rates</h3>\n", kv_table(counts)]
    rows = []
    for k in metrics:
        s = stats.get(k)
        if isinstance(s, dict):
            rows.append([cell(None, raw=f"<code>{esc(k)}</code>"), cell(None, raw=esc(unit_of(k)))]
                        + [cell(s.get(c)) for c in _STAT_COLS])
    if rows:
        parts += ["<h3>metrics over the ok points</h3>\n",
                  table(("metric", "unit", *_STAT_COLS), rows)]
    marg = stats.get("marginals")
    if isinstance(marg, dict):
        for key, by in marg.items():
            mrows = []
            for val, s in by.items():
                rms = s.get("rms_error_ss") if isinstance(s.get("rms_error_ss"), dict) else {}
                mrows.append((cell(None, raw=esc(val)), s.get("points"), *(s.get(k) for k in STATUSES),
                              s.get("divergence_rate"), rms.get("mean"), rms.get("cvar95")))
            parts += [f"<h3>by <code>{esc(key)}</code></h3>\n",
                      table(("value", "points", *STATUSES, "divergence rate",
                             "rms_error_ss mean (rad)", "rms_error_ss CVaR95 (rad)"), mrows, sortable=True)]
    return "".join(parts)


def points_block(entries: list[dict], keys: list[str], page_dir: Path, table_id: str) -> tuple[str, str]:
    """The sortable point table and the points' light sections.

    ``entries`` hold ``anchor``, ``label``, ``row`` (the summary row), ``folder`` (Path or None)
    and ``metrics`` (the point's metrics.json, or None)."""
    cols = ["point", *keys, "status", *POINT_METRICS]
    rows, cls, sections = [], [], []
    for e in entries:
        r, m = e["row"], e["metrics"] if isinstance(e["metrics"], dict) else {}
        status = r.get("status") or m.get("status")
        link = "#" + e["anchor"]
        first = cell(r.get("index"), link=link) if "index" in r else cell(None, link=link, raw=esc(e["label"]))
        rows.append([first, *(r.get(k) for k in keys), cell(None, raw=badge(status)),
                     *(r.get(k, m.get(k)) for k in POINT_METRICS)])
        marked = status in BAD_STATUSES or r.get("diverged") is True or r.get("lost_track") is True
        cls.append("bad" if marked else None)
        where = href(e["folder"], page_dir) if e["folder"] is not None else ""
        sections.append(point_html(e["anchor"], e["label"], r, where, m))
    units = {k: unit_of(k) for k in POINT_METRICS}
    headers = [*cols[: len(cols) - len(POINT_METRICS)],
               *(f"{k} ({units[k]})" if units[k] else k for k in POINT_METRICS)]
    bad = sum(c == "bad" for c in cls)
    note = (f"<p>{len(entries)} points; {bad} marked in red (failed, diverged, lost track or unresolved). "
            "Click a column head to sort; a point's number links to its section.</p>\n")
    return note + table(headers, rows, sortable=True, row_class=cls, table_id=f"{table_id}-table"), "".join(sections)


def sweep_sections(folder: Path, page_dir: Path) -> list[tuple[str, str, str]]:
    """The sections of a sweep study's page."""
    summary = read_json(folder / "summary.json")
    if not isinstance(summary, dict) or not isinstance(summary.get("points"), list):
        return [("summary", "Summary", '<p class="muted">no readable summary.json in this folder '
                 "(an interrupted study writes it at its end)</p>\n")] + collection_sections(folder, page_dir)
    points = [p for p in summary["points"] if isinstance(p, dict)]
    design = _design_from_points(points) if not isinstance(summary.get("design"), dict) else summary["design"]
    keys = list(design.get("keys", []))
    stats = summary.get("stats") if isinstance(summary.get("stats"), dict) else {}
    metrics = [k for k, v in stats.items() if isinstance(v, dict) and "cvar95" in v]
    entries = []
    for p in points:
        f = folder / p["folder"] if isinstance(p.get("folder"), str) else None
        m = read_json(f / "metrics.json") if f is not None else None
        entries.append({"anchor": f"p-{p.get('index')}", "label": f"point {p.get('index')}", "row": p,
                        "folder": f if f is not None and f.is_dir() else None, "metrics": m})
    tbl, secs = points_block(entries, keys, page_dir, "points")
    figs = "".join(png_file_figure(p, p.name) for p in sorted(folder.glob("study_*.png")))
    return [
        ("design", "Design", _design_html(summary, points)),
        ("statistics", "Statistics", _stats_html(stats, metrics) if stats else "<p>no statistics</p>\n"),
        ("study-figures", "Study figures", figs or '<p class="muted">no study figures (run the sweep with '
         "--plots)</p>\n"),
        ("points", "Points", tbl),
        ("point-sections", "Each point", secs),
    ]


def run_folders(folder: Path) -> list[Path]:
    """The run folders (holding ``metrics.json``) directly in ``folder`` and in ``folder/runs``."""
    out = []
    for base in (folder, folder / "runs"):
        if base.is_dir():
            out += sorted(p for p in base.iterdir() if p.is_dir() and not p.name.startswith(".")
                          and (p / "metrics.json").is_file())
    return out


MAX_DEPTH = 4
"""How deep below a folder of results :func:`nested_outputs` looks for run folders and other outputs."""
_MAX_DIRS = 50_000  # folders visited at most while looking


def nested_outputs(folder: Path) -> list[tuple[Path, str]]:
    """The results folders below ``folder`` (not itself), up to :data:`MAX_DEPTH` levels:
    ``(path, kind)`` where kind is ``run`` for a folder with ``metrics.json``, else its manifest's.
    The search does not go into a results folder (a study's points are on its own page)."""
    from spa_mj.infra.folders import MANIFEST, read_manifest

    found, seen = [], 0
    stack = [(folder, 0)]
    while stack and seen < _MAX_DIRS:
        here, depth = stack.pop()
        try:
            subs = sorted((p for p in here.iterdir() if p.is_dir() and not p.is_symlink() and not p.name.startswith(".")),
                          reverse=True)
        except OSError:
            continue
        for p in subs:
            seen += 1
            if (p / "metrics.json").is_file():
                found.append((p, "run"))
            elif (p / MANIFEST).is_file():
                try:
                    man = read_manifest(p)
                except ValueError:
                    man = None
                found.append((p, man["kind"] if man else "?"))
            elif depth + 1 < MAX_DEPTH:
                stack.append((p, depth + 1))
    return sorted(found, key=lambda pk: pk[0].relative_to(folder).as_posix())


def _csv_html(path: Path) -> str:
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError, csv.Error):
        return ""
    if not rows:
        return ""
    head, body = rows[0], rows[1 : 1 + _CSV_ROWS]

    def conv(text):
        try:
            return float(text)
        except ValueError:
            return text

    tbl = table(head, [[conv(c) for c in r] for r in body], sortable=True,
                table_id=f"csv-{path.stem}")
    more = f"<p class=\"muted\">{len(rows) - 1 - _CSV_ROWS} more rows in the file</p>\n" if len(rows) - 1 > _CSV_ROWS else ""
    return f"<h3>{esc(path.name)}</h3>\n" + tbl + more


def collection_sections(folder: Path, page_dir: Path) -> list[tuple[str, str, str]]:
    """A generic folder of run folders (``spa-mj check``'s validation runs, or any kind this
    report does not know): its results tables, texts, figures and runs."""
    tables = "".join(_csv_html(p) for p in sorted(folder.glob("*.csv")))
    docs = read_json(folder / "summary.json")
    if isinstance(docs, dict) and not tables:
        flat = [(k, value(v)) for k, v in docs.items() if not isinstance(v, (dict, list))]
        tables = kv_table(flat) if flat else pre(json.dumps(docs, indent=1)[:20000])
    texts = "".join(f"<h3>{esc(p.name)}</h3>\n" + pre(p.read_text(encoding="utf-8", errors="replace")[:50000])
                    for p in sorted(folder.glob("*.md")))
    figs = "".join(png_file_figure(p, p.name) for p in sorted(folder.glob("*.png")))
    entries, others = [], []
    outputs = nested_outputs(folder)
    for f, kind in outputs:
        if kind != "run":
            report = f / "report.html"
            link = href(report if report.is_file() else f, page_dir)
            st = read_json(f / "summary.json")
            st = st.get("stats") if isinstance(st, dict) and isinstance(st.get("stats"), dict) else {}
            counts = ", ".join(f"{k} {st[k]}" for k in ("points", *STATUSES) if k in st)
            others.append([cell(None, link=link, raw=esc(f.relative_to(folder).as_posix())), kind, counts])
    for i, f in enumerate(f for f, kind in outputs if kind == "run"):
        m = read_json(f / "metrics.json")
        m = m if isinstance(m, dict) else {}
        row = {k: m.get(k) for k in POINT_METRICS if k in m}
        row.update(status=m.get("status"), diverged=m.get("diverged"), lost_track=m.get("lost_track"))
        rel = f.relative_to(folder).as_posix()
        entries.append({"anchor": f"r-{i}", "label": rel, "row": row, "folder": f, "metrics": m})
    out = []
    if tables or texts:
        out.append(("results", "Results", tables + texts))
    if figs:
        out.append(("figures", "Figures", figs))
    if entries:
        tbl, secs = points_block(entries, [], page_dir, "runs")
        out += [("runs", "Runs", tbl), ("run-sections", "Each run", secs)]
    if others:
        out.append(("outputs", "Other results folders", table(("folder", "kind", "statuses"), others, sortable=True,
                                                               table_id="outputs-table")))
    if not out:
        out.append(("contents", "Contents", '<p class="muted">no results tables, figures or run folders '
                    "in this folder</p>\n"))
    return out

