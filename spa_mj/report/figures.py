"""Figures of the report: a run's four panels drawn from ``trajectory.npz``, and PNG files inlined.

Drawn headless (matplotlib Agg) into PNG bytes, inlined as ``data:`` URIs.
Long tapes are reduced to a min/max envelope per pixel column before
drawing, so that a 20 s run at 1 ms draws as fast as a short one and no
peak is lost.
"""

from __future__ import annotations

import io
import math
import warnings
from pathlib import Path

import numpy as np

from spa_mj.report.html import figure, png_uri

__all__ = ["run_figures", "png_file_figure", "envelope", "PNG_MAGIC"]

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_COLUMNS = 1200  # envelope buckets: about the figure's width in pixels, twice over
_DPI = 90


def envelope(t: np.ndarray, y: np.ndarray, buckets: int = _COLUMNS) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` reduced to the min and max of ``y`` in each of ``buckets`` equal runs of samples.

    Returns the input itself when it has at most ``2 * buckets`` samples.
    Non-finite samples are ignored within a bucket (an all-NaN bucket stays NaN).
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    n = t.size
    if n <= 2 * buckets:
        return t, y
    edges = np.linspace(0, n, buckets + 1).astype(int)
    tt, yy = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for a, b in zip(edges[:-1], edges[1:]):
            seg = y[a:b]
            if not np.isfinite(seg).any():
                tt.append(t[a])
                yy.append(np.nan)
                continue
            for k in sorted({int(np.nanargmin(seg)), int(np.nanargmax(seg))}):
                tt.append(t[a + k])
                yy.append(seg[k])
    return np.asarray(tt), np.asarray(yy)


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    return png_uri(buf.getvalue())


def _finite(v) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def run_figures(npz: Path, metrics: dict) -> str:
    """The four figures of a run as HTML: tracking, control (``peak_abs_u`` beside the grid's
    max), the adaptive state and hᵀh. Empty when ``npz`` is missing or unreadable."""
    try:
        with np.load(npz, allow_pickle=False) as z:
            tape = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, KeyError):
        return ""
    if "t" not in tape or tape["t"].size == 0:
        return "<p class=\"muted\">the tape is empty (the run stopped before its first record point)</p>\n"
    from spa_mj.run.plots import pyplot

    plt = pyplot()
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out.append(_tracking(plt, tape))
        out.append(_control(plt, tape, metrics))
        out.append(_adaptive(plt, tape))
        out.append(_hh(plt, tape))
    return "".join(f for f in out if f)


def _tracking(plt, tape) -> str:
    t = tape["t"]
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 4.6), sharex=True)
    if "xd" in tape and tape["xd"].ndim == 2:
        a1.plot(*envelope(t, tape["xd"][:, 0]), "r-", lw=1.2, label="$x_d$")
    if "x" in tape and tape["x"].ndim == 2:
        a1.plot(*envelope(t, tape["x"][:, 0]), "k--", lw=1.0, label="$x_1$")
    a1.set_ylabel("position (rad)")
    a1.legend(loc="upper right", fontsize=8)
    a1.grid(alpha=0.3)
    if "e" in tape:
        a2.plot(*envelope(t, tape["e"]), "b-", lw=0.9)
    a2.set_ylabel("e = x1 − xd (rad)")
    a2.set_xlabel("time (s)")
    a2.grid(alpha=0.3)
    fig.tight_layout()
    uri = _png(fig)
    plt.close(fig)
    return figure(uri, "tracking: load angle x1 with the reference xd, and the tracking error e")


def _control(plt, tape, metrics) -> str:
    if "u" not in tape:
        return ""
    t, u = tape["t"], tape["u"]
    grid_max = float(np.nanmax(np.abs(u))) if np.isfinite(u).any() else None
    peak = _finite(metrics.get("peak_abs_u"))
    fig, ax = plt.subplots(figsize=(8, 3.2))
    if "u_cmd" in tape and not np.array_equal(tape["u_cmd"], u, equal_nan=True):
        ax.plot(*envelope(t, tape["u_cmd"]), "-", color="0.6", lw=0.8, label="commanded $u$")
    ax.plot(*envelope(t, u), "r-", lw=1.0, label="applied $u$")
    if grid_max is not None:
        ax.axhline(grid_max, color="tab:blue", ls="--", lw=0.9, label=f"grid max |u| = {grid_max:.4g} N m")
        ax.axhline(-grid_max, color="tab:blue", ls="--", lw=0.9)
    if peak is not None:
        ax.axhline(peak, color="k", ls=":", lw=1.1, label=f"peak_abs_u = {peak:.4g} N m")
        ax.axhline(-peak, color="k", ls=":", lw=1.1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("u (N m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    uri = _png(fig)
    plt.close(fig)
    cap = "control: the torque u; dashed the record grid's max |u|, dotted peak_abs_u (every evaluation)"
    return figure(uri, cap)


def _adaptive(plt, tape) -> str:
    a = tape.get("adaptive")
    if a is None or a.ndim != 2 or a.shape[1] == 0:
        return ""
    t = tape["t"]
    fig, ax = plt.subplots(figsize=(8, 3.0))
    for j in range(a.shape[1]):
        ax.plot(*envelope(t, a[:, j]), lw=1.0)
    ax.set_ylabel("φ̂" if a.shape[1] == 1 else "Ŵ_j")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    uri = _png(fig)
    plt.close(fig)
    return figure(uri, "adaptive state: " + ("φ̂" if a.shape[1] == 1 else f"the {a.shape[1]} weights Ŵ_j"))


def _hh(plt, tape) -> str:
    hh = tape.get("hh")
    if hh is None or not (np.isfinite(hh) & (hh > 0)).any():
        return ""
    t = tape["t"]
    fig, ax = plt.subplots(figsize=(8, 3.0))
    ax.semilogy(*envelope(t, np.where(hh > 0, hh, np.nan)), "g-", lw=1.0)
    ax.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
    ax.set_ylabel("hᵀh")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    uri = _png(fig)
    plt.close(fig)
    return figure(uri, "hᵀh of the RBF network (log scale)")


def png_file_figure(path: Path, caption: str) -> str:
    """A PNG file of the folder inlined as a figure; empty when it is missing or not a PNG."""
    try:
        data = path.read_bytes()
    except OSError:
        return ""
    if not data.startswith(PNG_MAGIC):
        return ""
    return figure(png_uri(data), caption)
