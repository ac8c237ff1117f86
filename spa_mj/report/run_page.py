"""The report of one run's results folder: status, metrics, figures, scenario, provenance.

``metrics.json`` is read as it is: the status fields (``status``,
``status_reason``, ``numerics``) are shown when present and ``n/a``
otherwise; nothing is derived from other fields.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from pathlib import Path

from spa_mj.report.figures import png_file_figure, run_figures
from spa_mj.report.html import display_name, badge, cell, esc, kv_table, num, table, value
from spa_mj.report.scenario_table import scenario_html
from spa_mj.report.units import POINT_METRICS, RUN_METRICS, label_of, unit_of

__all__ = ["read_json", "run_sections", "status_html", "point_html", "NUMERICS"]

NUMERICS = ("sentinel", "tripped", "timestep_used", "refinements", "resolved")
"""The fields of ``metrics.json``'s ``numerics`` block, in the order shown."""


def read_json(path: Path):
    """The JSON document at ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def status_html(m: dict) -> str:
    """The status line and the numerics block (``n/a`` for what ``metrics.json`` lacks)."""
    status = m.get("status")
    reason = m.get("status_reason")
    line = f"<p>status: {badge(status)}"
    if reason:
        line += f" — {esc(reason)}"
    line += "</p>\n"
    numerics = m.get("numerics")
    if isinstance(numerics, dict):
        pairs = [(k, value(numerics[k]) + (" s" if k == "timestep_used" and numerics[k] is not None else ""))
                 for k in NUMERICS if k in numerics]
        pairs += [(k, value(v)) for k, v in numerics.items() if k not in NUMERICS and k != "attempts"]
        line += "<h3>numerics</h3>\n" + kv_table(pairs)
        attempts = numerics.get("attempts")
        if isinstance(attempts, list) and attempts and all(isinstance(a, dict) for a in attempts):
            cols = ("timestep", "status", "sentinel", "rms_error_ss", "wall_time_s", "setup_time_s", "steps")
            line += ("<h3>attempts (the reported run last)</h3>\n"
                     + table(("timestep (s)", "status", "sentinel", "rms_error_ss (rad)", "wall (s)", "setup (s)",
                              "steps"), [[a.get(c) for c in cols] for a in attempts]))
    else:
        line += '<p class="muted">numerics: n/a (this metrics.json has no numerics block)</p>\n'
    facts = [("diverged", m.get("diverged")), ("diverged_reason", m.get("diverged_reason")),
             ("lost_track", m.get("lost_track"))]
    shown = [(k, value(v)) for k, v in facts if v is not None]
    if shown:
        line += kv_table(shown)
    return line


def _metrics_table(m: dict) -> str:
    rows = []
    for k in RUN_METRICS:
        if k in m:
            rows.append((cell(None, raw=f"<code>{esc(k)}</code>"), cell(None, raw=esc(label_of(k))), cell(m[k]),
                         cell(None, raw=esc(unit_of(k)))))
    return table(("metric", "meaning", "value", "unit"), rows)


def _git_commit() -> str | None:
    """The commit of the spa_mj checkout that writes this report, when it is one (else None)."""
    here = Path(__file__).resolve().parents[2]
    if not (here / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, stdin=subprocess.DEVNULL, env={**os.environ, "GIT_OPTIONAL_LOCKS": "0"})
    except (OSError, subprocess.SubprocessError):
        return None
    text = out.stdout.strip()
    return text if out.returncode == 0 and len(text) == 40 else None


def _provenance(m: dict) -> str:
    pairs = [(k, value(m[k])) for k in ("engine", "controller", "integrator", "timestep", "callbacks",
                                        "callbacks_fallback", "steps", "git_commit", "machine", "platform")
             if k in m]
    if "timestep" in m:
        pairs = [(k, v + " s" if k == "timestep" else v) for k, v in pairs]
    versions = m.get("versions")
    if isinstance(versions, dict):
        pairs += [(f"version: {k}", str(v)) for k, v in versions.items()]
    if "git_commit" not in m:
        commit = _git_commit()
        pairs.append(("git commit", f"{commit} (the spa_mj checkout that wrote this report)" if commit
                      else "n/a (not recorded in metrics.json; spa_mj is not run from a git checkout)"))
    if "machine" not in m and "platform" not in m:
        pairs.append(("machine (this report's host)", f"{platform.platform()}, {platform.machine()}, "
                      f"Python {platform.python_version()}"))
    warnings = m.get("mujoco_warnings")
    if warnings:
        pairs.append(("MuJoCo warnings", value(warnings)))
    return kv_table(pairs)


def run_sections(folder: Path, href: str = ".") -> list[tuple[str, str, str]]:
    """The sections of a run's page: ``[(anchor, title, html)]``. ``href`` is the folder's
    address from the page."""
    m = read_json(folder / "metrics.json")
    if not isinstance(m, dict):
        return [("status", "Status", '<p class="muted">no readable metrics.json in this folder</p>\n')]
    figs = run_figures(folder / "trajectory.npz", m)
    if not figs:
        figs = '<p class="muted">no readable trajectory.npz: no figures</p>\n'
    model = png_file_figure(folder / "model.png", "the drive as MuJoCo renders it (model.png)")

    files = f'<p>folder: <a href="{esc(href)}">{esc(display_name(folder))}</a></p>\n'
    return [
        ("status", "Status", status_html(m) + files),
        ("metrics", "Key metrics", _metrics_table(m)),
        ("figures", "Figures", figs + model),
        ("scenario", "Scenario", scenario_html(folder / "scenario.toml")),
        ("provenance", "Provenance", _provenance(m)),
    ]


def point_html(anchor: str, title: str, row: dict, href: str, metrics: dict | None) -> str:
    """A study point's light section: its status, metrics and a link to its folder (no figures)."""
    m = metrics if isinstance(metrics, dict) else {}
    status = m.get("status") or row.get("status")
    parts = [f'<div class="point" id="{esc(anchor)}"><h3>{esc(title)} {badge(status)}</h3>']
    reason = m.get("status_reason") or row.get("error") or m.get("diverged_reason")
    if reason:
        parts.append(f"<div>{esc(reason)}</div>")
    shown = []
    for k in POINT_METRICS:
        v = row.get(k, m.get(k))
        if k in row or k in m:
            u = unit_of(k)
            shown.append(f"{esc(k)} = {esc(num(v))}{' ' + esc(u) if u and v is not None else ''}")
    num_block = m.get("numerics")
    if isinstance(num_block, dict):
        shown += [f"{esc(k)} = {esc(value(num_block[k]))}" for k in NUMERICS if k in num_block]
    parts.append(f"<div>{'; '.join(shown)}</div>")
    parts.append(f'<div><a href="{esc(href)}">{esc(href)}</a></div></div>')
    return "".join(parts) + "\n"
