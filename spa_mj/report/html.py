"""HTML building blocks of the report: escaping, numbers, tables, figures, the page.

Everything is inline: one style sheet, one small script (the sortable
tables), figures as ``data:`` URIs. Nothing is fetched from anywhere.
"""

from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path

from spa_mj.infra.folders import _TMP as TMP_MARK

__all__ = ["display_name", "GENERATOR", "BAD_STATUSES", "Cell", "cell", "esc", "num", "value", "table", "figure", "png_uri", "section", "pre", "badge",
           "page", "kv_table"]

GENERATOR = "spa-mj report"
"""Content of the page's ``<meta name="generator">``: marks a file this command wrote."""

BAD_STATUSES = ("failed", "diverged", "lost_track", "unresolved")

_CSS = """
body{font:14px/1.4 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0;color:#1b1b1b;background:#fff}
header{background:#243447;color:#fff;padding:12px 20px}header h1{margin:0;font-size:20px}
header p{margin:4px 0 0;color:#c9d4df}nav{padding:6px 20px;background:#eef2f6;font-size:13px}
nav a{margin-right:14px}main{padding:8px 20px 40px;max-width:1200px}
h2{border-bottom:1px solid #ccd;padding-bottom:3px;margin-top:28px}h3{margin:18px 0 6px}
table{border-collapse:collapse;margin:6px 0 12px;font-size:13px}
th,td{border:1px solid #d5dbe1;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#f2f5f8}td.n{text-align:right;font-variant-numeric:tabular-nums}
table.sortable th{cursor:pointer;user-select:none}table.sortable th:after{content:" \\2195";color:#99a}
table.sortable th.asc:after{content:" \\2191";color:#246}table.sortable th.desc:after{content:" \\2193";color:#246}
tr.diff td{background:#fff4cc}tr.bad td{background:#fde8e8}
.badge{display:inline-block;padding:1px 8px;border-radius:9px;font-weight:600;font-size:12px}
.s-ok{background:#d7f2dd;color:#155d27}.s-bad{background:#f9d2d2;color:#8a1111}.s-na{background:#e4e7eb;color:#444}
figure{margin:10px 0 18px}figure img{max-width:100%;border:1px solid #e3e6ea}
figcaption{font-size:12px;color:#555}pre{background:#f6f8fa;padding:8px;overflow:auto;font-size:12px;max-height:420px}
.point{border-top:1px solid #e3e6ea;padding:4px 0}.point h3{font-size:14px;margin:6px 0 2px}
.muted{color:#666}
"""

_JS = """
(function(){function key(td){var v=td.getAttribute('data-v');if(v!==null&&v!==''){var f=parseFloat(v);
if(!isNaN(f))return[0,f];}return[1,td.textContent];}
function cmp(a,b){if(a[0]!==b[0])return a[0]-b[0];return a[0]===0?a[1]-b[1]:(a[1]<b[1]?-1:a[1]>b[1]?1:0);}
document.querySelectorAll('table.sortable').forEach(function(t){var ths=t.tHead.rows[0].cells;
Array.prototype.forEach.call(ths,function(th,i){th.addEventListener('click',function(){
var body=t.tBodies[0],rows=Array.prototype.slice.call(body.rows),asc=!th.classList.contains('asc');
Array.prototype.forEach.call(ths,function(h){h.classList.remove('asc','desc');});
th.classList.add(asc?'asc':'desc');var ks=rows.map(function(r,j){return[key(r.cells[i]),j,r];});
ks.sort(function(a,b){var c=cmp(a[0],b[0]);return(asc?c:-c)||a[1]-b[1];});
var f=document.createDocumentFragment();ks.forEach(function(k){f.appendChild(k[2]);});body.appendChild(f);});});});})();
"""


def esc(text) -> str:
    """``text`` escaped for HTML (quotes included)."""
    return html.escape(str(text), quote=True)


def num(v, digits: int = 6) -> str:
    """A number as text with ``digits`` significant digits; ``n/a`` for None or a non-finite one."""
    if v is None or isinstance(v, bool):
        return "n/a" if v is None else ("yes" if v else "no")
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{digits}g}" if math.isfinite(v) else "n/a"
    return str(v)


def value(v) -> str:
    """Any metric or scenario value as short text: numbers by :func:`num`, lists summarised."""
    if isinstance(v, (list, tuple)):
        if len(v) <= 8:
            return "[" + ", ".join(value(x) for x in v) + "]"
        vals = [abs(x) for x in v if isinstance(x, (int, float)) and not isinstance(x, bool)]
        return f"[{len(v)} values" + (f", |.|max = {max(vals):.4g}]" if vals else "]")
    if isinstance(v, dict):
        return json.dumps(v, ensure_ascii=False, default=str)
    if isinstance(v, str):
        return v
    return num(v)


def _sort_value(v) -> str:
    if isinstance(v, bool) or v is None:
        return ""
    if isinstance(v, (int, float)) and math.isfinite(v):
        return repr(float(v))
    return ""


class Cell(str):
    """A ``<td>`` already made by :func:`cell` (a plain string in a row is a value, escaped)."""


def cell(v, *, link: str | None = None, raw: str | None = None) -> Cell:
    """One ``<td>``: numbers right-aligned with a ``data-v`` sort key; ``link`` makes it an anchor;
    ``raw`` is already-escaped HTML content."""
    is_num = isinstance(v, (int, float)) and not isinstance(v, bool)
    text = raw if raw is not None else esc(value(v))
    if link is not None:
        text = f'<a href="{esc(link)}">{text}</a>'
    if is_num:
        return Cell(f'<td class="n" data-v="{_sort_value(v)}">{text}</td>')
    return Cell(f"<td>{text}</td>")


def table(headers, rows, *, sortable: bool = False, row_class=None, table_id: str | None = None) -> str:
    """A table. ``rows`` hold ``<td>`` strings made by :func:`cell` (or plain values);
    ``row_class[i]`` is the class of row ``i`` (``"bad"``, ``"diff"``) or None."""
    head = "".join(f"<th>{esc(h)}</th>" for h in headers or ())
    body = []
    for i, r in enumerate(rows):
        cls = row_class[i] if row_class is not None else None
        tds = "".join(c if isinstance(c, Cell) else cell(c) for c in r)
        body.append(f'<tr class="{cls}">{tds}</tr>' if cls else f"<tr>{tds}</tr>")
    attrs = (' class="sortable"' if sortable else "") + (f' id="{esc(table_id)}"' if table_id else "")
    thead = f"<thead><tr>{head}</tr></thead>" if head else ""
    return f"<table{attrs}>{thead}<tbody>\n" + "\n".join(body) + "\n</tbody></table>\n"


def kv_table(pairs) -> str:
    """A two-column table of ``(name, value text)``; values are escaped."""
    return table(None, [(cell(None, raw=esc(k)), cell(None, raw=esc(v))) for k, v in pairs])


def png_uri(data: bytes) -> str:
    """A PNG as a ``data:`` URI."""
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def figure(uri: str, caption: str, alt: str | None = None) -> str:
    """An inline figure from a ``data:`` URI."""
    return (f'<figure><img src="{uri}" alt="{esc(alt or caption)}">'
            f"<figcaption>{esc(caption)}</figcaption></figure>\n")


def pre(text: str) -> str:
    """Preformatted text, escaped."""
    return f"<pre>{esc(text)}</pre>\n"


def badge(status) -> str:
    """The status as a coloured badge: ok green, a bad status red, unknown grey (``n/a``)."""
    if not status:
        return '<span class="badge s-na">n/a</span>'
    cls = "s-ok" if status == "ok" else ("s-bad" if status in BAD_STATUSES else "s-na")
    return f'<span class="badge {cls}">{esc(status)}</span>'


def section(anchor: str, title: str, body: str) -> str:
    """A top-level section with an anchor."""
    return f'<section id="{esc(anchor)}"><h2>{esc(title)}</h2>\n{body}</section>\n'


def page(title: str, subtitle: str, sections: list[tuple[str, str, str]]) -> str:
    """The whole page: ``sections`` are ``(anchor, title, body html)``; a navigation bar links them."""
    nav = "".join(f'<a href="#{esc(a)}">{esc(t)}</a>' for a, t, _ in sections)
    body = "".join(section(a, t, b) for a, t, b in sections)
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n"
            f'<meta name="generator" content="{GENERATOR}">\n'
            '<meta name="viewport" content="width=device-width,initial-scale=1">\n'
            f"<title>{esc(title)}</title>\n<style>{_CSS}</style></head>\n<body>\n"
            f"<header><h1>{esc(title)}</h1><p>{esc(subtitle)}</p></header>\n<nav>{nav}</nav>\n"
            f"<main>\n{body}</main>\n<script>{_JS}</script>\n</body></html>\n")


def display_name(folder: Path) -> str:
    """The folder's name; for a folder being written (``.NAME.spa-mj-tmp-*``), the NAME it will have."""
    name = folder.resolve().name
    if name.startswith(".") and TMP_MARK in name:
        return name[1:].split(TMP_MARK)[0] or name
    return name
