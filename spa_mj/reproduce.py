"""``spa-mj reproduce``: the paper's simulation section, and the claims it makes, measured.

Runs the paper's two parameter sets (ε, η, γ) = (0.1, 10, 10) and
(0.01, 100, 100), each with the literal and the engaged RBF input preset
(docs/equations.md §5), plus the runs that separate the paper's claim "smaller ε and
larger η and γ improve tracking" into its parts (ε alone, γ and η together at
γ/η = 1, γ/η alone). Writes one results folder per run, the paper-style
comparison figures, ``summary.json`` and ``report.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .assemble import assemble
from .engines import check_supported, simulate
from .results import atomic_folder, write_results
from .scenario import load_scenario

__all__ = ["RUNS", "reproduce"]


@dataclass(frozen=True)
class Run:
    """One run of the study: a name, what it tests, and its ``--set`` overrides."""

    name: str
    role: str
    eps: float
    gamma: float
    eta: float
    preset: str
    extra: tuple[str, ...] = ()
    """Further ``--set`` overrides (none in the study itself)."""


RUNS = (
    Run("run1_literal", "paper run 1, literal input (Figs. 3-4)", 0.1, 10.0, 10.0, "literal"),
    Run("run2_literal", "paper run 2, literal input (Figs. 5-6)", 0.01, 100.0, 100.0, "literal"),
    Run("run1_engaged", "paper run 1, engaged preset", 0.1, 10.0, 10.0, "auto"),
    Run("run2_engaged", "paper run 2, engaged preset", 0.01, 100.0, 100.0, "auto"),
    Run("eps_only", "run 1 with run 2's ε only", 0.01, 10.0, 10.0, "auto"),
    Run("gamma_eta_only", "run 1 with run 2's γ, η only (γ/η = 1)", 0.1, 100.0, 100.0, "auto"),
    Run("ratio_10", "run 1 with γ/η = 10 (γ = 100, η = 10)", 0.1, 100.0, 10.0, "auto"),
)


def _overrides(run: Run, engine: str, quick: bool) -> list[str]:
    ov = [
        "controller.kind=spa",
        f"controller.eps={run.eps}",
        f"controller.gamma={run.gamma}",
        f"controller.eta={run.eta}",
        f"controller.rbf.input_scale={run.preset}",
        f"sim.engine={engine}",
    ]
    if quick:
        ov += ["sim.t_final=5", "sim.t_steady=2.5"]
    return ov + list(run.extra)


def _figures(records: dict, out: Path) -> None:
    """``paper_figs_3_to_6.png`` (the two engaged runs) and ``tracking_errors.png``;
    a run that is missing leaves its panel empty."""
    from .plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for col, name in enumerate(("run1_engaged", "run2_engaged")):
        if name not in records:
            continue
        r = records[name]
        axes[0, col].plot(r.t, r.xd[:, 0], "r-", lw=1.2, label="$x_d$")
        axes[0, col].plot(r.t, r.x[:, 0], "k--", lw=1.0, label="$x_1$")
        axes[0, col].set_title(name.replace("_", " "), fontsize=10)
        axes[0, col].legend(fontsize=8, loc="upper right")
        axes[1, col].plot(r.t, r.u, "b-", lw=0.8)
        axes[1, col].set_xlabel("time (s)")
    axes[0, 0].set_ylabel("position (rad)")
    axes[1, 0].set_ylabel("control input (N m)")
    fig.tight_layout()
    fig.savefig(out / "paper_figs_3_to_6.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    for name, r in records.items():
        if name.endswith("literal"):
            continue
        ax.plot(r.t, r.e, lw=0.9, label=name)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tracking error $x_1 - x_d$ (rad)")
    ax.set_ylim(-0.15, 0.15)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tracking_errors.png", dpi=110)
    plt.close(fig)


def _fmt(v, spec=".4g") -> str:
    """A number for the report; ``n/a`` for a missing or non-finite one."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        return "n/a"
    return format(v, spec)


def _cell(r: dict, key: str, spec=".4g") -> str:
    """A table cell: the metric, or why it is missing."""
    if r.get("diverged") and r.get(key) is None:
        return f"diverged (t = {_fmt(r.get('diverged_at'))} s)"
    return _fmt(r.get(key), spec)


def _claims(by: dict) -> list[str]:
    """The paper's claims, each measured when the runs it needs gave their metrics."""

    def val(name, key):
        return by.get(name, {}).get(key)

    def missing(*names):
        gone = [n for n in names if n not in by]
        bad = [n for n in names if n in by and by[n].get("diverged")]
        parts = ([f"{', '.join(gone)} not run"] if gone else []) + ([f"{', '.join(bad)} diverged"] if bad else [])
        return "; ".join(parts) or "metrics missing"

    lines = []
    h1, h2, u1 = val("run1_literal", "max_hh"), val("run2_literal", "max_hh"), val("run1_literal", "max_abs_u")
    if None not in (h1, h2, u1):
        lines.append(f"- *The literal settings engage the network*: max hᵀh = {_fmt(h1, '.3g')} (run 1) and "
                     f"{_fmt(h2, '.3g')} (run 2); the literal controller's largest torque is {_fmt(u1, '.3g')} N m.")
    else:
        lines.append(f"- *The literal settings engage the network*: not measured ({missing('run1_literal', 'run2_literal')}).")
    e1, e2 = val("run1_engaged", "rms_error_ss"), val("run2_engaged", "rms_error_ss")
    if e1 is not None and e2 is not None:
        ratio = f" (ratio {_fmt(e2 / e1, '.3f')})" if e1 > 0 else ""
        lines.append(f"- *Run 2 tracks better than run 1*: steady rms error {_fmt(e2)} rad against {_fmt(e1)} rad{ratio}.")
    else:
        lines.append(f"- *Run 2 tracks better than run 1*: not measured ({missing('run1_engaged', 'run2_engaged')}).")
    parts = [(label, name, val(name, "rms_error_ss")) for label, name in (
        ("ε alone", "eps_only"), ("γ and η together (γ/η = 1)", "gamma_eta_only"), ("γ/η = 10", "ratio_10"))]
    lines.append("- " + "; ".join(
        f"*{label}*: {_fmt(v)} rad" if v is not None else f"*{label}*: not measured ({missing(name)})"
        for label, name, v in parts) + ".")
    lines += [
        "- Under the engaged preset σ is computed from α(0), so the scaled input s/(ε σ6) = s b/|s(0)| does",
        "  not depend on ε: ε drops out of the SPA controller entirely (compare eps_only with run1_engaged).",
    ]
    return lines


def _report(rows: list[dict], engine: str, quick: bool) -> str:
    """``report.md``: the table of runs and the claims; diverged runs are marked, never dropped."""
    lines = [
        f"# Reproduction of Yang and Liu (2018), Section V — engine `{engine}`{' (quick: 5 s runs)' if quick else ''}",
        "",
        "| run | what it tests | ε | γ | η | input | max hᵀh | rms e (steady) | max abs u | final φ̂ |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['role']} | {r['eps']:g} | {r['gamma']:g} | {r['eta']:g} | {r['preset']} | "
            f"{_fmt(r['max_hh'], '.3g')} | {_cell(r, 'rms_error_ss')} | {_cell(r, 'max_abs_u')} | "
            f"{_fmt(r['final_adaptive'])} |"
        )
    div = [r for r in rows if r["diverged"]]
    if div:
        lines += ["", "Diverged: " + "; ".join(
            f"{r['name']} at t = {_fmt(r['diverged_at'])} s ({r['diverged_reason']})" for r in div) + "."]
    lines += ["", "## Claims", "", *_claims({r["name"]: r for r in rows})]
    return "\n".join(lines) + "\n"


class _Lines:
    """Stand-in for :class:`spa_mj.progress.Progress` when that module is absent: nothing
    beyond the per-run lines."""

    def __init__(self, total: int, desc: str, quiet: bool = False, stream=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, status: str, n: int = 1) -> None:
        pass


def _progress_class():
    try:
        from .progress import Progress
    except ModuleNotFoundError as exc:
        if exc.name != f"{__package__}.progress":
            raise
        return _Lines
    return Progress


def reproduce(out: str | Path, engine: str = "analytic", quick: bool = False, plots: bool = True,
              progress=print, quiet: bool = False) -> list[dict]:
    """Run :data:`RUNS` on ``engine`` and write the study folder ``out`` (complete or absent).

    Every run's scenario is resolved and checked, and ``out`` claimed, before
    the first run starts. A diverged run is a result: its folder is written
    and the report marks it.

    Parameters
    ----------
    progress : callable
        Receives one line per finished run (its metrics), unless ``quiet``.
    quiet : bool
        No progress output at all (neither the per-run lines nor the
        :class:`spa_mj.progress.Progress` counter on stderr).

    Returns
    -------
    list of dict
        One row per run: its settings and its metrics.

    Raises
    ------
    ScenarioError, OutFolderError
        Before anything runs (exit 2).
    """
    study = []
    for run in RUNS:
        sc = load_scenario(None, _overrides(run, engine, quick)).replace(source=f"reproduce:{run.name}")
        check_supported(sc)
        study.append((run, sc, assemble(sc)))
    rows, records = [], {}
    Progress = _progress_class()
    with atomic_folder(out, "reproduce") as tmp, Progress(len(study), "reproduce", quiet=quiet) as bar:
        for run, sc, assembly in study:
            rec = simulate(assembly)
            doc = write_results(rec, sc, tmp / run.name, plots=plots)
            hh = rec.hh[np.isfinite(rec.hh)]
            row = dict(name=run.name, role=run.role, eps=run.eps, gamma=run.gamma, eta=run.eta,
                       preset=run.preset, max_hh=float(hh.max()) if hh.size else None, **doc)
            rows.append(row)
            records[run.name] = rec
            bar.update("diverged" if rec.diverged else "ok")
            status = f"DIVERGED at t = {_fmt(rec.diverged_at)} s" if rec.diverged else "ok"
            if not quiet:
                progress(f"{run.name:16s} rms e = {_fmt(doc['rms_error_ss'])} rad  max|u| = "
                         f"{_fmt(doc['max_abs_u'])} N m  ({rec.wall_time_s:.1f} s, {status})")
        if plots:
            _figures(records, tmp)
        (tmp / "summary.json").write_text(json.dumps(rows, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        (tmp / "report.md").write_text(_report(rows, engine, quick), encoding="utf-8")
    return rows
