"""``spa-mj reproduce``: the paper's simulation section, and the claims it makes, measured.

Runs the paper's two parameter sets (ε, η, γ) = (0.1, 10, 10) and
(0.01, 100, 100), each with the literal and the engaged RBF input preset
(CONTROL.md §5), plus the runs that separate the paper's claim "smaller ε and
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
from .engines import simulate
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
    return ov


def _figures(records: dict, out: Path) -> None:
    from .plots import pyplot

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for col, name in enumerate(("run1_engaged", "run2_engaged")):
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


def _fmt(v, spec=".4g"):
    return "n/a" if v is None else format(v, spec)


def _report(rows: list[dict], engine: str, quick: bool) -> str:
    by = {r["name"]: r for r in rows}
    lines = [
        f"# Reproduction of Yang and Liu (2018), Section V — engine `{engine}`{' (quick: 5 s runs)' if quick else ''}",
        "",
        "| run | what it tests | ε | γ | η | input | max hᵀh | rms e (steady) | max abs u | final φ̂ |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['role']} | {r['eps']:g} | {r['gamma']:g} | {r['eta']:g} | {r['preset']} | "
            f"{_fmt(r['max_hh'], '.3g')} | {_fmt(r['rms_error_ss'])} | {_fmt(r['max_abs_u'])} | {_fmt(r['final_adaptive'])} |"
        )
    r1, r2 = by["run1_engaged"], by["run2_engaged"]
    lines += [
        "",
        "## Claims",
        "",
        f"- *The literal settings engage the network*: max hᵀh = {by['run1_literal']['max_hh']:.3g} "
        f"(run 1) and {by['run2_literal']['max_hh']:.3g} (run 2); the literal controller's largest torque is "
        f"{by['run1_literal']['max_abs_u']:.3g} N m.",
        f"- *Run 2 tracks better than run 1*: steady rms error {r2['rms_error_ss']:.4g} rad against "
        f"{r1['rms_error_ss']:.4g} rad (ratio {r2['rms_error_ss'] / r1['rms_error_ss']:.3f}).",
        f"- *ε alone*: {by['eps_only']['rms_error_ss']:.4g} rad; *γ and η together (γ/η = 1)*: "
        f"{by['gamma_eta_only']['rms_error_ss']:.4g} rad; *γ/η = 10*: {by['ratio_10']['rms_error_ss']:.4g} rad.",
        "- Under the engaged preset σ is computed from α(0), so the scaled input s/(ε σ6) = s b/|s(0)| does",
        "  not depend on ε: ε drops out of the SPA controller entirely (compare eps_only with run1_engaged).",
    ]
    return "\n".join(lines) + "\n"


def reproduce(out: str | Path, engine: str = "analytic", quick: bool = False, plots: bool = True,
              progress=print) -> list[dict]:
    """Run :data:`RUNS` on ``engine`` and write the study folder ``out`` (complete or absent).

    Returns
    -------
    list of dict
        One row per run: its settings and its metrics.
    """
    rows, records = [], {}
    with atomic_folder(out, marker="summary.json") as tmp:
        for run in RUNS:
            sc = load_scenario(None, _overrides(run, engine, quick)).replace(source=f"reproduce:{run.name}")
            rec = simulate(assemble(sc))
            doc = write_results(rec, sc, tmp / run.name, plots=plots)
            hh = rec.hh[np.isfinite(rec.hh)]
            row = dict(name=run.name, role=run.role, eps=run.eps, gamma=run.gamma, eta=run.eta,
                       preset=run.preset, max_hh=float(hh.max()) if hh.size else None, **doc)
            rows.append(row)
            records[run.name] = rec
            progress(f"{run.name:16s} rms e = {_fmt(doc['rms_error_ss'])} rad  max|u| = {_fmt(doc['max_abs_u'])} N m"
                     f"  ({rec.wall_time_s:.1f} s)")
        if plots:
            _figures(records, tmp)
        (tmp / "summary.json").write_text(json.dumps(rows, indent=2, allow_nan=False) + "\n")
        (tmp / "report.md").write_text(_report(rows, engine, quick))
    return rows
