"""Study figures: one ``study_<metric>.png`` per metric in a study folder (docs/studies.md).

What a figure shows depends on the study's design:

* a grid over **one key**: the metric against the key's values (a log x axis
  when the values are positive and span more than two decades);
* a grid over **two keys**: a heatmap, the first key down the rows and the
  second across the columns (the grid's order: the last key varies fastest),
  each cell annotated with the metric's value;
* a grid over **three or more keys**: one panel per key, the metric of every
  point against that key's value and the median over the other keys;
* a **random** study: a histogram of the metric and its scatter against each
  drawn key.

A point whose run diverged (status ``"diverged"``, drawn so for a run that
lost track too), whose numerics are ``"unresolved"`` or which failed
(``"failed"``: it raised) has no metric. It is
never dropped silently: heatmap cells are hatched and read ``div`` or
``fail``; on line and scatter plots the point is drawn at the top edge of the
axes as a red ``x`` (diverged) or a black square (failed). The title counts
the points of each status. An ``ok`` point whose metric is missing (e.g. a
steady window without samples) reads ``n/a``.

Axis labels carry the key's unit from the scenario schema
(:func:`key_unit`, the same units docs/scenario.md lists). Figures are drawn
on the headless Agg backend and every file is written atomically: to a
temporary name in the same folder, then renamed into place.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from spa_mj.run.outputs import unit
from spa_mj.scenario.keys import key_unit

__all__ = ["key_unit", "build_study_figure", "write_study_figures"]

_DIV_COLOR, _FAIL_COLOR, _UNRES_COLOR = "tab:red", "black", "tab:orange"
_BAD = ("diverged", "unresolved", "failed")  # the statuses drawn without a metric, in this order
_COLORS = {"diverged": _DIV_COLOR, "unresolved": _UNRES_COLOR, "failed": _FAIL_COLOR}


def _label(name: str, unit: str) -> str:
    return f"{name} ({unit})" if unit and unit != "1" else name


# ----------------------------------------------------------------- values


def _num(v) -> float | None:
    """A finite float, or None (None, NaN, a string, a bool, a list...)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        x = float(v)
    except OverflowError:
        return None
    return x if math.isfinite(x) else None


def _status(row: dict) -> str:
    """The row's status as the figures mark it: ok, diverged (lost_track too), unresolved or failed."""
    s = row.get("status", "ok")
    if s == "lost_track" or (s == "ok" and row.get("diverged") is True):
        return "diverged"
    return s if s in ("ok", "diverged", "unresolved", "failed") else "failed"


def _show(v) -> str:
    """A key value as a short tick label."""
    if isinstance(v, bool):
        return "true" if v else "false"
    x = _num(v)
    if x is not None:
        return f"{x:.4g}"
    if isinstance(v, dict) and "kind" in v:
        rest = ", ".join(f"{k}={_show(e)}" for k, e in v.items() if k != "kind")
        text = f"{v['kind']}" + (f" ({rest})" if rest else "")
    elif isinstance(v, (dict, list)):
        text = json.dumps(v, default=str)
    else:
        text = str(v)
    return text if len(text) <= 24 else text[:21] + "..."


def _numeric(values) -> bool:
    return bool(values) and all(_num(v) is not None for v in values)


def _log_scale(values) -> bool:
    """Positive values spanning more than two decades."""
    xs = [_num(v) for v in values]
    if not xs or any(x is None or x <= 0.0 for x in xs):
        return False
    return max(xs) / min(xs) > 100.0


def _counts(rows: list[dict]) -> str:
    n = dict.fromkeys(("ok", *_BAD), 0)
    for r in rows:
        n[_status(r)] += 1
    parts = [f"{n['ok']} ok"] + [f"{n[s]} {s}" for s in _BAD if n[s]]
    return f"{len(rows)} points: " + ", ".join(parts)


def _cell_text(row: dict | None, metric: str) -> tuple[str, str]:
    """(text, status) for a heatmap cell."""
    if row is None:
        return "", "missing"
    st = _status(row)
    if st == "diverged":
        at = _num(row.get("diverged_at"))
        return ("div" if at is None else f"div\nt={at:.3g} s"), st
    if st == "failed":
        return "fail", st
    if st == "unresolved":
        return "unres", st
    v = _num(row.get(metric))
    return ("n/a" if v is None else f"{v:.3g}"), ("ok" if v is not None else "missing")


def _same(a, b) -> bool:
    xa, xb = _num(a), _num(b)
    if xa is not None and xb is not None:
        return xa == xb
    return a == b


def _position(values: list, v) -> int | None:
    return next((i for i, e in enumerate(values) if _same(e, v)), None)


# ----------------------------------------------------------------- figures


def _mark_missing(ax, xs, statuses, xscale_log: bool) -> None:
    """Diverged / failed points at the top edge of the axes (x in data, y in axes units)."""
    trans = ax.get_xaxis_transform()
    for st, marker, color, label in (("diverged", "x", _DIV_COLOR, "diverged"),
                                     ("unresolved", "D", _UNRES_COLOR, "unresolved"),
                                     ("failed", "s", _FAIL_COLOR, "failed")):
        sel = [x for x, s in zip(xs, statuses, strict=True) if s == st and x is not None]
        if sel:
            ax.scatter(sel, [0.97] * len(sel), marker=marker, s=50, color=color, transform=trans,
                       clip_on=False, zorder=5, label=label, facecolors="none" if marker == "s" else None)
    every = [x for x in xs if x is not None]
    if every and any(s != "ok" for s in statuses):  # a blended transform does not widen the x limits
        lo, hi = min(every), max(every)
        if xscale_log:
            ax.set_xlim(lo / 1.5, hi * 1.5)
        else:
            pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo) * 0.05, 0.5)
            ax.set_xlim(lo - pad, hi + pad)


def _y_axis(ax, metric: str, ys: list[float]) -> None:
    ax.set_ylabel(_label(metric, unit(metric)))
    pos = [y for y in ys if y is not None]
    if pos and min(pos) > 0.0 and max(pos) / min(pos) > 100.0:
        ax.set_yscale("log")


def _key_axis(rows, key, values) -> tuple[bool, list, bool]:
    """A grid key as an x axis: ``(numeric, x of every row, log scale)``; non-numeric
    values stand at their positions 0, 1, ... among ``values``."""
    if _numeric(values):
        return True, [_num(r.get(key)) for r in rows], _log_scale(values)
    return False, [_position(values, r.get(key)) for r in rows], False


def _finish_key_axis(ax, key, values, numeric, log, metric, xs, ys, st, fontsize) -> None:
    """Scales, ticks, the missing points' marks, labels and grid of a metric-against-key axis."""
    if log:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(range(len(values)), [_show(v) for v in values], rotation=20, ha="right", fontsize=fontsize)
    _y_axis(ax, metric, ys)
    _mark_missing(ax, xs, st, log)
    ax.set_xlabel(_label(key, key_unit(key)))
    ax.grid(alpha=0.3, which="both")


def _line_figure(plt, rows, key, values, metric):
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    numeric, xs, log = _key_axis(rows, key, values)
    ys = [_num(r.get(metric)) if _status(r) == "ok" else None for r in rows]
    st = [_status(r) for r in rows]
    pts = sorted((x, y) for x, y in zip(xs, ys, strict=True) if x is not None and y is not None)
    if pts:
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", color="tab:blue", ms=5, lw=1.2, label="ok")
    _finish_key_axis(ax, key, values, numeric, log, metric, xs, ys, st, fontsize=8)
    if any(s != "ok" for s in st):
        ax.legend(fontsize=8, loc="best")
    return fig, ax


def _heatmap_figure(plt, rows, keys, values, metric):
    import numpy as np
    from matplotlib.colors import LogNorm, Normalize

    k0, k1 = keys
    v0, v1 = values[k0], values[k1]
    cells: dict[tuple[int, int], dict] = {}
    for r in rows:
        a = b = None
        idx = r.get("index")
        if isinstance(idx, int) and not isinstance(idx, bool) and 0 <= idx < len(v0) * len(v1):
            a, b = divmod(idx, len(v1))
            if not (_same(v0[a], r.get(k0)) and _same(v1[b], r.get(k1))):
                a = b = None
        if a is None:
            a, b = _position(v0, r.get(k0)), _position(v1, r.get(k1))
        if a is not None and b is not None:
            cells[(a, b)] = r
    grid = np.full((len(v0), len(v1)), np.nan)
    for (a, b), r in cells.items():
        y = _num(r.get(metric))
        if _status(r) == "ok" and y is not None:
            grid[a, b] = y
    fin = grid[np.isfinite(grid)]
    if fin.size and fin.min() > 0.0 and fin.max() / fin.min() > 10.0:
        norm = LogNorm(vmin=fin.min(), vmax=fin.max())
    elif fin.size:
        lo, hi = float(fin.min()), float(fin.max())
        norm = Normalize(vmin=lo, vmax=hi if hi > lo else lo + (abs(lo) or 1.0))
    else:
        norm = Normalize(0.0, 1.0)
    w = max(5.0, 1.1 * len(v1) + 2.5)
    h = max(3.8, 0.75 * len(v0) + 2.0)
    fig, ax = plt.subplots(figsize=(min(w, 16.0), min(h, 14.0)))
    cmap = plt.get_cmap("viridis").with_extremes(bad="white")
    im = ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, norm=norm, origin="lower", aspect="auto")
    fig.colorbar(im, ax=ax, label=_label(metric, unit(metric)))
    small = len(v0) * len(v1) > 64
    for a in range(len(v0)):
        for b in range(len(v1)):
            text, st = _cell_text(cells.get((a, b)), metric)
            if st in _BAD:
                color = _COLORS[st]
                ax.add_patch(plt.Rectangle((b - 0.5, a - 0.5), 1.0, 1.0, fill=False, hatch="xx",
                                           edgecolor=color, lw=0.0, zorder=2))
                tc = color
            elif st == "ok":
                rgba = cmap(norm(grid[a, b]))
                tc = "black" if 0.299 * rgba[0] + 0.587 * rgba[1] + 0.114 * rgba[2] > 0.5 else "white"
            else:
                tc = "0.3"
            if text:
                ax.text(b, a, text, ha="center", va="center", color=tc, zorder=3,
                        fontsize=6 if small else 8,
                        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8)
                        if st in _BAD else None)
    ax.set_xticks(range(len(v1)), [_show(v) for v in v1], fontsize=8,
                  rotation=0 if _numeric(v1) else 20)
    ax.set_yticks(range(len(v0)), [_show(v) for v in v0], fontsize=8)
    ax.set_xlabel(_label(k1, key_unit(k1)))
    ax.set_ylabel(_label(k0, key_unit(k0)))
    return fig, ax


def _panels_figure(plt, rows, keys, values, metric):
    """Three or more grid keys: the metric against each key, median over the others."""
    import numpy as np

    n = len(keys)
    cols = min(n, 3)
    nr = math.ceil(n / cols)
    fig, axes = plt.subplots(nr, cols, figsize=(4.3 * cols, 3.6 * nr), squeeze=False)
    st = [_status(r) for r in rows]
    ys = [_num(r.get(metric)) if s == "ok" else None for r, s in zip(rows, st, strict=True)]
    for i, key in enumerate(keys):
        ax = axes[i // cols][i % cols]
        vals = values[key]
        numeric, xs, log = _key_axis(rows, key, vals)
        ax.scatter([x for x, y in zip(xs, ys, strict=True) if y is not None and x is not None],
                   [y for x, y in zip(xs, ys, strict=True) if y is not None and x is not None],
                   s=14, color="tab:blue", alpha=0.6, label="points")
        med_x, med_y = [], []
        for j, v in enumerate(vals):
            x = _num(v) if numeric else j
            sel = [y for xx, y in zip(xs, ys, strict=True) if y is not None and xx == x]
            if sel:
                med_x.append(x)
                med_y.append(float(np.median(sel)))
        ax.plot(med_x, med_y, "-", color="tab:orange", lw=1.5, label="median")
        _finish_key_axis(ax, key, vals, numeric, log, metric, xs, ys, st, fontsize=7)
        if i == 0:
            ax.legend(fontsize=7)
    for j in range(n, nr * cols):
        axes[j // cols][j % cols].set_visible(False)
    return fig, axes[0][0]


def _random_figure(plt, rows, keys, metric):
    import numpy as np

    n = 1 + len(keys)
    cols = min(n, 3)
    nr = math.ceil(n / cols)
    fig, axes = plt.subplots(nr, cols, figsize=(4.3 * cols, 3.6 * nr), squeeze=False)
    st = [_status(r) for r in rows]
    ys = [_num(r.get(metric)) if s == "ok" else None for r, s in zip(rows, st, strict=True)]
    ok = [y for y in ys if y is not None]
    ax = axes[0][0]
    munit = unit(metric)
    if ok:
        log = min(ok) > 0.0 and max(ok) / min(ok) > 100.0
        bins = (np.geomspace(min(ok), max(ok), 21) if log and max(ok) > min(ok)
                else min(20, max(5, int(math.sqrt(len(ok))) + 1)))
        ax.hist(ok, bins=bins, color="tab:blue", alpha=0.8)
        if log:
            ax.set_xscale("log")
    bad = [f"{sum(s == k for s in st)} {k}" for k in _BAD if any(s == k for s in st)]
    ax.set_title("histogram" + (f" ({', '.join(bad)} not shown)" if bad else ""), fontsize=9)
    ax.set_xlabel(_label(metric, munit))
    ax.set_ylabel("points")
    for i, key in enumerate(keys, start=1):
        ax = axes[i // cols][i % cols]
        xs = [_num(r.get(key)) for r in rows]
        ax.scatter([x for x, y in zip(xs, ys, strict=True) if y is not None and x is not None],
                   [y for x, y in zip(xs, ys, strict=True) if y is not None and x is not None],
                   s=16, color="tab:blue", alpha=0.75, label="ok")
        log = _log_scale([x for x in xs if x is not None])
        if log:
            ax.set_xscale("log")
        _y_axis(ax, metric, ys)
        _mark_missing(ax, xs, st, log)
        ax.set_xlabel(_label(key, key_unit(key)))
        ax.grid(alpha=0.3, which="both")
        if any(s != "ok" for s in st):
            ax.legend(fontsize=7)
    for j in range(n, nr * cols):
        axes[j // cols][j % cols].set_visible(False)
    return fig, axes[0][0]


def _check_design(design: dict) -> tuple[str, list[str], dict]:
    if not isinstance(design, dict) or design.get("kind") not in ("grid", "random"):
        raise ValueError(f"design must be a dict with kind 'grid' or 'random', got {design!r:.120}")
    keys = list(design.get("keys") or [])
    if not keys or not all(isinstance(k, str) for k in keys):
        raise ValueError("design['keys'] must be a non-empty list of dotted key names")
    values = design.get("values") or {}
    if design["kind"] == "grid":
        missing = [k for k in keys if not isinstance(values.get(k), (list, tuple)) or not values.get(k)]
        if missing:
            raise ValueError(f"design['values'] must list the grid values of every key; missing {missing[0]!r}")
        values = {k: list(values[k]) for k in keys}
    return design["kind"], keys, values


def build_study_figure(rows: list[dict], design: dict, metric: str = "rms_error_ss"):
    """The study figure of one metric, not yet written (a ``matplotlib.figure.Figure``).

    Parameters
    ----------
    rows : list of dict
        Summary rows (``summary.json``'s ``points``): the varied keys, ``status``
        (ok, lost_track, diverged, unresolved, failed), the metrics, optionally ``index`` and
        ``diverged_at`` (s).
    design : dict
        ``{"kind": "grid", "keys": [...], "values": {key: [...]}}`` or
        ``{"kind": "random", "keys": [...]}``; an optional ``"title"``.
    metric : str
        The summary column shown.

    Returns
    -------
    (Figure, Axes)
        The figure and its main axes (the heatmap, the line plot, or the
        histogram); the caller closes the figure.

    Raises
    ------
    ValueError
        A malformed design.
    """
    from spa_mj.run.plots import pyplot

    if not isinstance(metric, str) or not metric.isidentifier():
        raise ValueError(f"metric must be a column name, got {metric!r:.60}")
    kind, keys, values = _check_design(design)
    plt = pyplot()
    rows = list(rows)
    if kind == "random":
        fig, ax = _random_figure(plt, rows, keys, metric)
    elif len(keys) == 1:
        fig, ax = _line_figure(plt, rows, keys[0], values[keys[0]], metric)
    elif len(keys) == 2:
        fig, ax = _heatmap_figure(plt, rows, keys, values, metric)
    else:
        fig, ax = _panels_figure(plt, rows, keys, values, metric)
    title = design.get("title")
    head = f"{metric}: {_counts(rows)}"
    fig.suptitle(f"{title}\n{head}" if title else head, fontsize=10)
    fig.tight_layout()
    return fig, ax


def _save_atomic(fig, path: Path, dpi: int) -> None:
    from spa_mj.infra.durable import save_figure_atomic

    save_figure_atomic(fig, path, dpi=dpi)


def write_study_figures(folder: Path, rows: list[dict], design: dict,
                        metrics=("rms_error_ss",), dpi: int = 110) -> list[Path]:
    """Write ``study_<metric>.png`` for each metric into ``folder`` (atomically).

    Parameters
    ----------
    folder : Path
        An existing folder (the study folder).
    rows, design
        As in :func:`build_study_figure`.
    metrics : iterable of str
        One figure per metric, in this order.
    dpi : int
        Resolution of the PNG files.

    Returns
    -------
    list of Path
        The files written, one per metric.
    """
    import warnings

    from spa_mj.run.plots import pyplot

    folder = Path(folder)
    out = []
    for metric in metrics:
        with warnings.catch_warnings():  # e.g. tight_layout on a crowded heatmap
            warnings.simplefilter("ignore")
            fig, _ax = build_study_figure(rows, design, metric)
            try:
                path = folder / f"study_{metric}.png"
                _save_atomic(fig, path, dpi)
            finally:
                pyplot().close(fig)
        out.append(path)
    return out
