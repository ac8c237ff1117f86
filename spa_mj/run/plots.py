"""Figures in the paper's style (Figs. 3–6), headless (matplotlib Agg backend)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = ["pyplot", "plot_run"]


def pyplot():
    """``matplotlib.pyplot`` on the headless Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_run(record, out_dir: str | Path, title: str | None = None) -> list[Path]:
    """Write ``tracking.png`` (x1 with xd, and the error), ``control.png`` (the applied u;
    with a torque limit also the commanded one and the limit) and,
    for adaptive controllers, ``adaptive.png`` (the adaptive state and hᵀh).

    Returns the paths written.
    """
    with warnings.catch_warnings():  # e.g. "no positive values" for hᵀh of a run stopped at t = 0
        warnings.simplefilter("ignore")
        return _plot_run(record, Path(out_dir), title)


def _plot_run(record, out: Path, title: str | None) -> list[Path]:
    plt = pyplot()
    title = title or f"{record.controller} on {record.engine}"
    if record.diverged:
        at = "?" if record.diverged_at is None else f"{record.diverged_at:.4g}"
        title += f" (diverged at t = {at} s)"
    t = record.t
    paths = []

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    ax1.plot(t, record.xd[:, 0], "r-", lw=1.2, label="ideal position signal $x_d$")
    ax1.plot(t, record.x[:, 0], "k--", lw=1.0, label="position tracking $x_1$")
    ax1.set_ylabel("position (rad)")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title(title, fontsize=10)
    ax2.plot(t, record.e, "b-", lw=1.0)
    ax2.set_ylabel("tracking error $x_1 - x_d$ (rad)")
    ax2.set_xlabel("time (s)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "tracking.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(7, 3.2))
    limit = float(record.torque_limit)
    if limit > 0.0:  # the commanded torque beside the applied one; the axis shows the limit's neighbourhood
        ax.plot(t, record.commanded, "-", color="0.6", lw=0.8, label="commanded $u$")
        ax.plot(t, record.u, "r-", lw=1.0, label="applied (clipped)")
        ax.axhline(limit, color="k", ls=":", lw=0.8)
        ax.axhline(-limit, color="k", ls=":", lw=0.8)
        ax.set_ylim(-2.5 * limit, 2.5 * limit)
        ax.legend(loc="upper right", fontsize=8)
    else:
        ax.plot(t, record.u, "r-", lw=1.0)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("control input $u = T_d$ (N m)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    paths.append(out / "control.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    if record.adaptive.shape[1] > 0:
        fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        label = r"$\hat\varphi$" if record.adaptive.shape[1] == 1 else r"$\hat W_j$"
        ax1.plot(t, record.adaptive, lw=1.0)
        ax1.set_ylabel(f"adaptive state {label}")
        ax1.set_title(title, fontsize=10)
        ax1.grid(alpha=0.3)
        hh = np.where(record.hh > 0, record.hh, np.nan)
        ax2.semilogy(t, hh, "g-", lw=1.0)
        ax2.set_ylabel(r"$h^\top h$")
        ax2.set_xlabel("time (s)")
        ax2.grid(alpha=0.3, which="both")
        fig.tight_layout()
        paths.append(out / "adaptive.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths
