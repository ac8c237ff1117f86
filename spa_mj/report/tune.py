"""The report of a tuning study folder (``spa-mj tune``): history, importance, best trial, trials."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from spa_mj.report.figures import png_file_figure
from spa_mj.report.html import esc, kv_table, pre, table
from spa_mj.report.study import href, run_folders

__all__ = ["tune_sections", "read_trials", "best_row"]


def read_trials(path: Path) -> tuple[list[str], list[dict]]:
    """The header and rows of ``trials.csv`` (empty when missing or unreadable)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            r = csv.DictReader(fh)
            rows = list(r)
            return list(r.fieldnames or []), rows
    except (OSError, UnicodeDecodeError, csv.Error):
        return [], []


def _float(text) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def best_row(rows: list[dict]) -> dict | None:
    """The finished trial of lowest finite value (the lowest number among equals), as ``best.toml``
    is chosen; None when no trial has a finite value."""
    done = [r for r in rows if r.get("state") == "COMPLETE" and _float(r.get("value")) is not None]
    return min(done, key=lambda r: (_float(r["value"]), int(r.get("number") or 0))) if done else None


def _conv(text: str):
    v = _float(text)
    if v is not None:
        return v
    return text


def tune_sections(folder: Path, page_dir: Path) -> list[tuple[str, str, str]]:
    """The sections of a tuning study's page."""
    head, rows = read_trials(folder / "trials.csv")
    figs = (png_file_figure(folder / "history.png", "optimisation history: every trial's value, the best so far")
            + png_file_figure(folder / "importance.png", "parameter importance (PED-ANOVA)"))
    best = best_row(rows)
    best_file = folder / "best.toml"
    if best_file.is_file():
        text = best_file.read_text(encoding="utf-8", errors="replace")
        best_html = (f'<p>file: <a href="{esc(href(best_file, page_dir))}">best.toml</a> '
                     f"(<code>spa-mj simulate best.toml</code> runs it)</p>\n" + pre(text))
    else:
        best_html = '<p class="muted">no best.toml: no trial finished with a finite value</p>\n'
    if best is not None:
        best_html = kv_table([(k, v) for k, v in best.items() if v != ""]) + best_html
    states: dict[str, int] = {}
    for r in rows:
        k = f"{r.get('state', '')} / {r.get('status', '') or '-'}"
        states[k] = states.get(k, 0) + 1
    counts = table(("state / status", "trials"), sorted(states.items()))
    cls = [None if r.get("status") in ("ok", "") and r.get("state") == "COMPLETE" else "bad" for r in rows]
    trials = table(head, [[_conv(r.get(h, "")) for h in head] for r in rows], sortable=True, row_class=cls,
                   table_id="trials-table") if rows else '<p class="muted">no readable trials.csv</p>\n'
    n_runs = len(run_folders(folder))
    runs = (f'<p>{n_runs} run folders (trial × variant) in <a href="{esc(href(folder / "runs", page_dir))}">'
            "runs/</a></p>\n") if (folder / "runs").is_dir() else ""
    return [
        ("figures", "History and importance", figs or '<p class="muted">no figures</p>\n'),
        ("best", "Best trial", best_html),
        ("trials", "Trials", f"<p>{len(rows)} trials</p>\n" + counts + trials + runs),
    ]


