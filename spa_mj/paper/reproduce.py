"""``spa-mj reproduce``: the paper's simulation section, and the claims it makes, measured.

Runs the paper's two parameter sets (ε, η, γ) = (0.1, 10, 10) and
(0.01, 100, 100), each with the literal and the engaged RBF input preset
(docs/equations.md §5), plus the runs that separate the paper's claim "smaller ε and
larger η and γ improve tracking" into its parts (ε alone, γ and η together at
γ/η = 1, γ/η alone). Under the engaged preset σ6 ∝ 1/ε cancels s/ε, so the
same parts are run again with the input scale *fixed* to run 1's engaged
values (:data:`FIXED`), with a scan of ε that finds where the network
disengages. Writes one results folder per run, the comparison figures,
``summary.json`` (the runs, the claims, the fixed σ) and ``report.md``
(:mod:`spa_mj.paper.report`: every claim with its preset, runs and command).
The paper's four runs also carry Theorem 2's bound evaluated along them
(:mod:`spa_mj.paper.theorem`, the "theorem2" claim rows).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spa_mj.run.assemble import assemble
from spa_mj.infra.progress import Progress
from spa_mj.run.pipeline import run_into, validate
from spa_mj.run.results import atomic_folder
from spa_mj.paper.report import HH_OFF, THEOREM_RUNS, claims, command, fmt, report
from spa_mj.paper.theorem import check as theorem_check
from spa_mj.scenario import load_scenario
from spa_mj.report import write_report

__all__ = ["RUNS", "FIXED", "fixed_scale", "reproduce"]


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


FIXED = (
    Run("fixed_run1", "run 1, fixed scale (= run1_engaged's σ)", 0.1, 10.0, 10.0, "fixed"),
    Run("fixed_run2", "run 2, fixed scale", 0.01, 100.0, 100.0, "fixed"),
    Run("fixed_eps_only", "run 1 with run 2's ε only, fixed scale", 0.01, 10.0, 10.0, "fixed"),
    Run("fixed_ratio_10", "γ/η = 10 (γ = 100, η = 10) at run 2's ε, fixed scale", 0.01, 100.0, 10.0, "fixed"),
    *(Run(f"fixed_eps_{e:g}", "ε scan at γ = η = 10, fixed scale", e, 10.0, 10.0, "fixed")
      for e in (1.0, 0.3, 0.03, 0.003, 0.002, 0.001)),
)
"""The fixed-input-scale study: σ fixed to run 1's ``auto`` values (written out as a
list) while ε, γ and η change, so that ε is no longer cancelled by the preset. At
ε = 0.1 the fixed scale *is* the auto one (``gamma_eta_only`` and ``ratio_10`` hold
unchanged), so γ and η are varied here at run 2's ε = 0.01."""

RUNS = RUNS + FIXED

RUN1 = Run("run1_engaged", "paper run 1, engaged preset", 0.1, 10.0, 10.0, "auto")
"""The run whose ``auto`` scale the ``fixed`` runs use."""


def _overrides(run: Run, engine: str, quick: bool, sigma: list[float] | None = None) -> list:
    """The run's overrides (``--set`` strings and parsed pairs); ``sigma`` is the fixed scale."""
    scale = (("controller.rbf.input_scale", list(sigma)) if run.preset == "fixed"
             else f"controller.rbf.input_scale={run.preset}")
    ov = [
        "controller.kind=spa",
        f"controller.eps={run.eps}",
        f"controller.gamma={run.gamma}",
        f"controller.eta={run.eta}",
        scale,
        f"sim.engine={engine}",
    ]
    if quick:
        ov += ["sim.t_final=5", "sim.t_steady=2.5"]
    return ov + list(run.extra)


def fixed_scale(engine: str = "analytic", quick: bool = False) -> list[float]:
    """Run 1's ``auto`` input scale σ (docs/equations.md §5), the ``fixed`` runs' list."""
    from spa_mj.controllers.network import input_scale

    sc = load_scenario(None, _overrides(RUN1, engine, quick))
    return [float(v) for v in input_scale(sc, assemble(sc).controller.surface)]


def _figures(records: dict, out: Path, rows: list[dict] | None = None) -> None:
    """``paper_figs_3_to_6.png`` (the two engaged runs) and ``tracking_errors.png``;
    a run that is missing leaves its panel empty."""
    from spa_mj.run.plots import pyplot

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
        if name.endswith("literal") or name.startswith("fixed"):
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
    if rows:
        _eps_figure(plt, rows, out)


def _eps_figure(plt, rows: list[dict], out: Path) -> None:
    """``fixed_scale_eps.png``: steady rms and steady max hᵀh against ε, fixed scale (γ = η = 10),
    beside the ``auto`` runs at the same γ, η."""
    fixed = sorted((r for r in rows if r["preset"] == "fixed" and r["gamma"] == 10 and r["eta"] == 10
                    and r["rms_error_ss"] is not None), key=lambda r: r["eps"])
    auto = sorted((r for r in rows if r["preset"] == "auto" and r["gamma"] == 10 and r["eta"] == 10
                   and r["rms_error_ss"] is not None), key=lambda r: r["eps"])
    if len(fixed) < 2:
        return
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    ax.loglog([r["eps"] for r in fixed], [r["rms_error_ss"] for r in fixed], "o-", label="fixed σ (run 1's auto)")
    if auto:
        ax.loglog([r["eps"] for r in auto], [r["rms_error_ss"] for r in auto], "s", ms=9, mfc="none",
                  label="auto (σ from each ε)")
    ax.set_ylabel("steady rms e (rad)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    hh = [max(r["max_hh_ss"] or 0.0, 1e-300) for r in fixed]
    bx.loglog([r["eps"] for r in fixed], hh, "o-")
    bx.axhline(HH_OFF, color="r", lw=0.8, ls="--", label=f"disengaged below {HH_OFF:g}")
    bx.set_xlabel("ε (s)")
    bx.set_ylabel("steady max hᵀh")
    bx.set_ylim(1e-20, 1e2)
    bx.legend(fontsize=8)
    bx.grid(alpha=0.3, which="both")
    fig.suptitle("SPA, γ = η = 10: ε under a fixed input scale", fontsize=10)
    fig.tight_layout()
    fig.savefig(out / "fixed_scale_eps.png", dpi=110)
    plt.close(fig)


def reproduce(out: str | Path, engine: str = "analytic", quick: bool = False, plots: bool = True,
              progress=None, quiet: bool = False) -> list[dict]:
    """Run :data:`RUNS` on ``engine`` and write the study folder ``out`` (complete or absent).

    Every run's scenario is resolved and checked, and ``out`` claimed, before
    the first run starts. A diverged run is a result: its folder is written
    and the report marks it.

    Parameters
    ----------
    progress : callable, optional
        Receives one line per finished run (its metrics), unless ``quiet``; by
        default the lines go through the progress writer (stderr, above the
        bar on a terminal, so that they never glue onto it).
    quiet : bool
        No progress output at all (neither the per-run lines nor the
        :class:`spa_mj.infra.progress.Progress` counter on stderr).

    Returns
    -------
    list of dict
        One row per run: its settings and its metrics.

    Raises
    ------
    ScenarioError, OutFolderError
        Before anything runs (exit 2).
    """
    sigma = fixed_scale(engine, quick)
    study = []
    for run in RUNS:
        sc = load_scenario(None, _overrides(run, engine, quick, sigma)).replace(source=f"reproduce:{run.name}")
        study.append((run, sc, validate(sc)))
    rows, records = [], {}
    with atomic_folder(out, "reproduce") as tmp, Progress(len(study), "reproduce", quiet=quiet) as bar:
        for run, sc, assembly in study:
            result = run_into(sc, tmp / run.name, plots=plots, assembly=assembly)
            rec, doc = result.record, result.metrics
            row = dict(name=run.name, role=run.role, eps=run.eps, gamma=run.gamma, eta=run.eta,
                       preset=run.preset, **_network(rec, sc.sim.t_steady), **doc)
            if run.name in THEOREM_RUNS:
                row["theorem"] = _theorem(rec, sc, assembly)
            rows.append(row)
            records[run.name] = rec
            bar.update(result.status)
            status = result.status_line or "ok"
            if not quiet:
                (progress or bar.write)(f"{run.name:16s} rms e = {fmt(doc['rms_error_ss'])} rad  max|u| = "
                         f"{fmt(doc['max_abs_u'])} N m  ({rec.wall_time_s:.1f} s, {status})")
        if plots:
            _figures(records, tmp, rows)
        summary = {"command": command(engine, quick), "engine": engine, "quick": quick,
                   "fixed_input_scale": sigma, "hh_off": HH_OFF, "runs": rows,
                   "claims": claims({r["name"]: r for r in rows}, engine, quick)}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        (tmp / "report.md").write_text(report(rows, engine, quick, sigma), encoding="utf-8")
        write_report(tmp, kind="reproduce", best_effort=True)  # report.html (listed in the manifest on commit)
    return rows


def _theorem(rec, sc, assembly) -> dict | None:
    """Theorem 2's bound along the run (:func:`spa_mj.paper.theorem.check`) as a JSON-clean dict
    (None for a run it cannot assess; a non-finite number becomes None)."""
    th = theorem_check(rec, sc, assembly)
    if th is None:
        return None
    out = {}
    for k, v in vars(th).items():
        if isinstance(v, float) and not np.isfinite(v):
            v = None
        out[k] = v
    return out


def _network(rec, t_steady: float) -> dict:
    """``max_hh`` over the run, ``max_hh_ss`` over the steady window and ``engaged_ss``
    (``max_hh_ss`` >= :data:`~spa_mj.paper.report.HH_OFF`)."""
    hh = np.asarray(rec.hh, dtype=float)
    ss = np.asarray(rec.t) >= t_steady - 1e-12
    whole, steady = hh[np.isfinite(hh)], hh[ss & np.isfinite(hh)]
    m_ss = float(steady.max()) if steady.size else None
    return {"max_hh": float(whole.max()) if whole.size else None, "max_hh_ss": m_ss,
            "engaged_ss": m_ss is not None and m_ss >= HH_OFF}
