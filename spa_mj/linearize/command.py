"""``spa-mj linearize [SCENARIO] [--set KEY=VALUE] [--json] [--out DIR]``.

Prints the report of :func:`~spa_mj.linearize.report.build_report` as text (or,
with ``--json``, only its JSON document). With ``--out`` the folder receives
``linearize.json`` and ``bode.png`` through the same atomic results folder as
the other commands (docs/results.md): it is checked before anything runs and
appears complete or not at all.

Linearization runs no engine, so it accepts every valid scenario, friction and
sampled control included: what a linearization means for such a plant is said
in the report's caveats (docs/linearize.md).
"""

from __future__ import annotations

import json
import sys
from contextlib import nullcontext
from pathlib import Path

import control
import numpy as np

from spa_mj.run.results import atomic_folder
from spa_mj.linearize.report import build_report

__all__ = ["BODE_NAME", "JSON_NAME", "bode_figure", "main"]

#: File names written into ``--out``.
BODE_NAME = "bode.png"
JSON_NAME = "linearize.json"

_STYLES = {
    "analytic": dict(color="k", lw=2.5),
    "python_control": dict(color="tab:green", ls=":", lw=1.5),
    "mujoco": dict(color="tab:red", ls="--", lw=1.5),
}


def bode_figure(systems: dict, path: Path, title: str = "") -> Path:
    """Bode plot of ``y/u = θ2/Td`` (rad per N m) overlaying the routes; PNG at ``path``.

    Analytic solid, python-control dotted, MuJoCo dashed; ω from 1e-2 to
    10^3.5 rad/s. A route whose ``y/u`` is identically zero (inside the dead
    band) has ``-inf`` dB and is not drawn. Write it into an open results
    folder: the file itself is not written atomically.
    """
    from spa_mj.run.plots import pyplot

    plt = pyplot()
    omega = np.logspace(-2, 3.5, 800)
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    try:
        for name, sys_ in systems.items():
            r = control.frequency_response(sys_, omega)
            mag = np.asarray(r.magnitude).ravel()
            ph = np.unwrap(np.asarray(r.phase).ravel())
            with np.errstate(divide="ignore"):
                db = 20 * np.log10(mag)
            ax1.semilogx(omega, db, label=name, **_STYLES.get(name, {}))
            ax2.semilogx(omega, np.degrees(ph), label=name, **_STYLES.get(name, {}))
        ax1.set_ylabel("|θ2/Td| (dB, rad per N m)")
        ax2.set_ylabel("phase (deg)")
        ax2.set_xlabel("ω (rad/s)")
        ax1.legend()
        ax1.grid(True, which="both", alpha=0.3)
        ax2.grid(True, which="both", alpha=0.3)
        ax1.set_title(title or "CMD linearizations, y = θ2, u = Td")
        fig.tight_layout()
        path = Path(path)
        fig.savefig(path, format="png", dpi=110)
    finally:
        plt.close(fig)
    return path


def main(scenario, as_json: bool = False, out: Path | None = None) -> int:
    """``spa-mj linearize``: print the report (or only its JSON), write ``out`` if given.

    Parameters
    ----------
    scenario : Scenario
        Already validated (non-Hurwitz gains are refused by scenario loading).
    as_json : bool
        Print only the JSON document on stdout.
    out : pathlib.Path, optional
        Results folder for ``bode.png`` and ``linearize.json``. It is claimed
        (and checked to be replaceable) before anything is computed; a bad
        ``out`` raises :class:`spa_mj.run.results.OutFolderError`.

    Returns
    -------
    int
        0, or 1 when the MuJoCo route could not be computed (the report says why).
    """
    with (atomic_folder(Path(out), kind="linearize") if out is not None else nullcontext()) as folder:
        rep = build_report(scenario)
        if folder is not None:
            systems = {k: rep.systems[k] for k in ("analytic", "mujoco", "python_control") if k in rep.systems}
            bode_figure(systems, folder / BODE_NAME, f"CMD y/u: analytic vs MuJoCo ({scenario.source})")
            rep.figure = str(Path(out) / BODE_NAME)
            text = json.dumps(rep.to_json(), indent=2, allow_nan=False) + "\n"
            (folder / JSON_NAME).write_text(text, encoding="utf-8")
    doc = rep.to_json()
    if as_json:
        sys.stdout.write(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    else:
        print(rep.to_text())
    mj = rep.routes["mujoco"]
    if not mj.available:
        print(f"spa-mj linearize: mujoco route failed: {mj.error}", file=sys.stderr)
        return 1
    return 0
