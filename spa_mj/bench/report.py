"""The printed table and the JSON document of ``spa-mj bench``."""

from __future__ import annotations

import math

from spa_mj.bench.core import Figure, finite_or_none

__all__ = ["fmt_time", "header_lines", "figure_lines", "footer_lines", "document", "goals_summary"]

_W = 50  # width of the figure column


def fmt_time(seconds: float, unit: str) -> str:
    """Seconds per unit as ``"1.94 µs/step"``, ``"45.2 ms/run"``, ``"3.21 s/run"``."""
    if seconds is None or not math.isfinite(seconds):
        return "-"
    for scale, name in ((1e-6, "µs"), (1e-3, "ms"), (1.0, "s")):
        if seconds < 1000 * scale or name == "s":
            return f"{seconds / scale:.3g} {name}/{unit}"
    return "-"  # not reached


def header_lines(mode: str, repeat: int, swap: bool, machine: dict, load_before: float) -> list[str]:
    """The lines before the table: what was measured how, on what, under which load."""
    order = "A B and B A in alternate rounds" if swap else "A B every round"
    versions = ", ".join(f"{k} {machine[k]}" for k in ("python", "spa_mj", "numpy", "scipy", "mujoco", "numba")
                         if machine.get(k))
    return [
        f"spa-mj bench ({mode}): {repeat} round{'s' * (repeat != 1)} per figure, {order}, after one warm-up A B",
        "  (none for the paper run, whose sides time themselves past any setup);",
        "  A/B = median of the per-round ratios (range: smallest..largest round)",
        f"machine: {machine['cpu_count']} CPUs ({machine['cpus_usable']} usable), {machine['processor']}, "
        f"{machine['platform']}",
        f"versions: {versions}",
        f"load (1-min average) before: {_load(load_before)} (while the bench runs it counts the bench too, about 1)",
        "  others = CPUs busy with other processes during the figure (the system's busy CPU time, psutil, less the bench's own)",
        "",
        f"{'figure':{_W}s} {'A':>15s} {'B':>15s} {'A/B':>6s} {'range':>11s} {'goal':>7s} {'met':>4s} {'others':>6s}",
    ]


def _load(v) -> str:
    return f"{v:.2f}" if v is not None and math.isfinite(v) else "n/a"


def _num(v, spec=".3g") -> str:
    return format(v, spec) if v is not None and math.isfinite(v) else "-"


def figure_lines(fig: Figure) -> list[str]:
    """One table row for a figure, then its notes (or why it was not measured)."""
    r = fig.result
    a = fmt_time(r.median_a, fig.a.unit) if r is not None else "-"
    b = fmt_time(r.median_b, fig.b.unit) if r is not None else "-"
    lo, hi = r.ratio_range if r is not None else (math.nan, math.nan)
    rng = f"{_num(lo)}..{_num(hi)}" if r is not None else "-"
    goal = str(fig.goal) if fig.goal is not None else ""
    met = {True: "yes", False: "NO", None: ""}[fig.met] if fig.goal is not None else ""
    if fig.goal is not None and fig.met is None:
        met = "-"
    others = _load(fig.other_cpu)
    title = fig.title if len(fig.title) <= _W else fig.title[: _W - 1] + "…"
    lines = [f"{title:{_W}s} {a:>15s} {b:>15s} {_num(fig.ratio):>6s} {rng:>11s} {goal:>7s} {met:>4s} {others:>6s}"]
    if fig.a is not None and r is not None:
        lines.append(f"    A = {fig.a.label}, B = {fig.b.label}")
    for note in fig.notes:
        lines.append(f"    {note}")
    if fig.error:
        lines.append(f"    not measured: {fig.error}")
    return lines


def goals_summary(figures: list[Figure]) -> dict:
    """How many figures have a goal, how many met it, and whether all did."""
    with_goal = [f for f in figures if f.goal is not None]
    met = sum(1 for f in with_goal if f.met is True)
    return {"total": len(with_goal), "met": met, "all_met": bool(with_goal) and met == len(with_goal)}


def footer_lines(figures: list[Figure], load_after: float, elapsed: float, other_cpu: float) -> list[str]:
    """The lines after the table: goals met, failures, the load after, other processes' CPU, elapsed time."""
    g = goals_summary(figures)
    failed = [f.key for f in figures if f.error]
    lines = ["", f"goals met: {g['met']} of {g['total']}"]
    if failed:
        lines.append(f"not measured: {', '.join(failed)}")
    lines.append(f"load (1-min average) after: {_load(load_after)}; other processes used {_load(other_cpu)} CPUs "
                 f"on average; {elapsed:.0f} s in all")
    return lines


def document(mode: str, repeat: int, swap: bool, machine: dict, load: tuple[float, float],
             elapsed: float, figures: list[Figure], other_cpu: float | None = None) -> dict:
    """The ``--json`` document: every figure, its goal and whether it was met (no NaN anywhere)."""
    return {
        "command": "spa-mj bench",
        "mode": mode,
        "repeat": repeat,
        "swap": swap,
        "machine": machine,
        "load_1min": {"before": finite_or_none(load[0]), "after": finite_or_none(load[1])},
        "other_cpu": finite_or_none(other_cpu),
        "elapsed_s": finite_or_none(elapsed),
        "figures": {f.key: f.to_dict() for f in figures},
        "goals": goals_summary(figures),
    }
