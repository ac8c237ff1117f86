"""docs/figures/drive_saturation.png: what a torque limit does to the SPA transient and to φ̂.

Paper run 1 (engaged preset) on MuJoCo (RK4, h = 2e-5 s, native callbacks),
5 s, with plant.torque_limit = none, 20, 5 and 2 N m. Run from the repository root::

    python experiments/drive/saturation_figure.py [out.png]

Prints the figures quoted in docs/drive.md (peak commanded torque, saturated
fraction, the largest φ̂ and when, φ̂ at 1 s and 5 s, e at 1 s, steady rms error on [2.5, 5] s).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from spa_mj.run.assemble import assemble
from spa_mj.engines import simulate
from spa_mj.run.metrics import compute_metrics
from spa_mj.run.plots import pyplot
from spa_mj.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
LIMITS = (0.0, 20.0, 5.0, 2.0)


def run(limit: float):
    sc = load_scenario(ROOT / "experiments" / "paper" / "run1_engaged.toml",
                       ['sim.engine="mujoco"', "sim.t_final=5", "sim.t_steady=2.5", f"plant.torque_limit={limit}"])
    r = simulate(assemble(sc))
    return r, compute_metrics(r, sc.sim.t_steady)


def main(out: Path) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    (ax_e, ax_u), (ax_p, ax_z) = axes
    print("| torque limit | peak commanded \\|u\\| (N m) | saturated fraction | max φ̂ (at t) | φ̂(1 s) | φ̂(5 s) "
          "| e(1 s) (rad) | rms e on [2.5, 5] s (rad) |")
    print("|---|---|---|---|---|---|---|---|")
    for limit in LIMITS:
        r, m = run(limit)
        name = "none" if limit == 0 else f"{limit:g} N m"
        phi = r.adaptive[:, 0]
        i1 = int(np.searchsorted(r.t, 1.0))
        j = int(np.argmax(phi))
        print(f"| {name} | {r.peak_abs_u_cmd:.4g} | {m['saturated_fraction']:.4f} | {phi[j]:.3g} ({r.t[j]:.3f} s) "
              f"| {phi[i1]:.4f} | {phi[-1]:.4f} | {r.e[i1]:.4f} | {m['rms_error_ss']:.4g} |")
        ax_e.plot(r.t, r.e, lw=1.0, label=name)
        early = r.t <= 0.3
        ax_u.plot(r.t[early], r.u[early], lw=1.0, label=f"applied, limit {name}")
        ax_p.plot(r.t, phi, lw=1.0, label=name)
        ax_z.plot(r.t, r.commanded, lw=0.8, label=name)
    ax_e.set(xlabel="time (s)", ylabel="tracking error e = x1 - xd (rad)", title="tracking error")
    ax_u.set(xlabel="time (s)", ylabel="applied torque (N m)", title="applied torque, first 0.3 s")
    ax_p.set(xlabel="time (s)", ylabel=r"$\hat\varphi$", title=r"adaptive estimate $\hat\varphi$")
    ax_z.set(xlabel="time (s)", ylabel="commanded torque (N m)", title="commanded torque (1 ms grid)", yscale="symlog")
    for ax in axes.flat:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("SPA (paper run 1, engaged preset) on MuJoCo under a motor torque limit", fontsize=10)
    fig.tight_layout()
    tmp = out.with_name(out.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "figures" / "drive_saturation.png")
