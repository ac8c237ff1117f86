"""The controller comparison shown: its figures and its generated Markdown, from ``comparison.json`` alone.

:func:`markdown` is the generated section of docs/tuning.md (``spa-mj docs``),
:func:`claim` the README's row; :func:`figures` draws the held-out
distributions and the score against the control period. Nothing here runs a
simulation: everything is read from the document that
``experiments/tune/comparison.py`` wrote.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["ARTEFACT", "PILOT", "load", "markdown", "pilot_markdown", "claim", "figures", "verdicts"]

ARTEFACT = "experiments/tune/comparison.json"
"""The document, relative to the repository root."""
PILOT = "experiments/tune/comparison_pilot.json"
"""The pilot's document (3 seeds × 10 trials, 4 held-out plants per set), kept while a setting of the
standard run is incomplete."""

_SETTING_DOCS = {
    "limit10": "continuous control, 10 N·m torque limit, score = steady rms error (rad)",
    "effort": "continuous control, no limit, score = steady rms error + 1e-3 rad/(N·m) × rms torque",
    "sampled": "sampled control at 100 µs (10 kHz, zero-order hold), 10 N·m limit, score = steady rms error (rad)",
}
_BOX_DOCS = {"same": "held-out plants from the tuning box", "wide": "held-out plants from the wider box"}


def load(root: Path, artefact: str = ARTEFACT) -> dict | None:
    """The comparison document ``artefact`` under ``root``, or None when it has not been made."""
    f = Path(root) / artefact
    return json.loads(f.read_text(encoding="utf-8")) if f.is_file() else None


def _ci(k: dict | None) -> str:
    if not k or k.get("mean") is None or not math.isfinite(k["mean"]):
        return "–"
    return f"{k['mean']:.4g} [{k['lo']:.4g}, {k['hi']:.4g}]"


def verdicts(held: dict) -> list[str]:
    """The pairwise sentences of one held-out set: "A beats B" only where the interval of A − B excludes zero."""
    out = []
    for pair, d in held.get("pairs", {}).items():
        iv = f"(difference {d['diff']:+.3g}, 95 % interval [{d['lo']:+.3g}, {d['hi']:+.3g}])"
        win, lose = _order(pair, d)
        if d["excludes_zero"]:
            out.append(f"{win} beats {lose} {iv}")
        else:
            out.append(" and ".join(pair.split("-", 1)) + f": no difference resolved {iv}")
    return out


def _order(pair: str, d: dict) -> tuple[str, str]:
    """``(lower, higher)``: the two controllers of ``pair`` ("A-B", ``d["diff"]`` = A − B) by mean score."""
    a, b = pair.split("-", 1)
    return (a, b) if d["diff"] < 0 else (b, a)


def _trials_cell(kd: dict) -> str:
    seeds = kd["seeds"].values()
    return f"{sum(s['finite'] for s in seeds)} / {sum(s['trials'] for s in seeds)}"


def _best_cell(kd: dict) -> str:
    vals = [f"{s['best']['value']:.3g}" if s["best"] else "none" for s in kd["seeds"].values()]
    return ", ".join(vals)


def _bounds_cell(kd: dict) -> str:
    hits = sorted({h for s in kd["seeds"].values() if s["best"] for h in s["best"].get("on_bounds", [])})
    return "; ".join(hits) if hits else "none"


def markdown(doc: dict | None, artefact: str = ARTEFACT) -> str:
    """The generated section of docs/tuning.md from ``doc``, read from ``artefact``."""
    if doc is None:
        return "No comparison has been run yet (`python experiments/tune/comparison.py`).\n"
    plan = doc["plan"]
    lines = []
    budget = (f"{len(plan['seeds'])} TPE seeds × {plan['trials']} trials per controller and setting, "
              f"{plan['heldout_n']} plants per held-out set, 20 s held-out runs")
    if doc.get("standard_met"):
        lines.append(f"Budget: {budget}.")
    elif _standard_plan(doc):
        lines.append(f"Budget: {budget}. A setting whose studies have not all run to this budget says so below "
                     "and is not ranked.")
    else:
        from spa_mj.studies.comparison import STANDARD

        lines.append(f"**Pilot budget, below the standard of {STANDARD['seeds']} seeds × {STANDARD['trials']} trials "
                     f"× {STANDARD['heldout_n']} held-out plants:** {budget}. "
                     "The numbers below are measured, but this budget cannot rank the controllers; read the "
                     "intervals, not the means.")
    lines.append("")
    lines.append(f"From [{Path(artefact).name}](../{artefact}), made by `{doc['command']}`; measured cost "
                 f"{_cost(doc):.0f} s wall on the 2-core machine the study ran on.")
    for setting, sd in doc["settings"].items():
        lines += ["", f"#### Setting `{setting}`: {_SETTING_DOCS.get(setting, setting)}", ""]
        state = _incomplete(sd, plan)
        if state:
            lines.append(state)
            if not sd.get("budget", {}).get("run", True):
                continue
            lines.append("")
        lines.append("| controller | finite trials / trials | best tuning score per seed | best on a bound | "
                     "held-out, tuning box: mean [95 % CI] | held-out, wider box: mean [95 % CI] | "
                     "mean saturated share (held-out) | max f4·K along the runs (1/s) | "
                     "largest control period within 10 % (s) |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for kind, kd in sd["kinds"].items():
            same = sd["heldout"].get("same", {}).get("kinds", {}).get(kind)
            wide = sd["heldout"].get("wide", {}).get("kinds", {}).get(kind)
            gain = kd.get("max_loop_gain")
            mg = sd.get("margin", {}).get(kind)
            mcell = _margin_cell(mg, doc["plan"]["margin_range"][1])
            sat = kd.get("saturated_fraction_mean")
            lines.append(f"| {kind} | {_trials_cell(kd)} | {_best_cell(kd)} | {_bounds_cell(kd)} | {_ci(same)} | "
                         f"{_ci(wide)} | {'–' if sat is None else f'{sat:.2f}'} | "
                         f"{'–' if gain is None else f'{gain:.3g}'} | {mcell} |")
        for box, held in sd["heldout"].items():
            sentences = verdicts(held)
            if sentences:
                lines += ["", f"{_BOX_DOCS[box].capitalize()}: " + "; ".join(sentences) + "."]
        if sd.get("rate") and not _rated(sd):
            lines += ["", "Score against the control period: the rate runs have not run yet."]
        elif sd.get("rate"):
            periods = list(next(iter(sd["rate"].values())).keys())
            lines += ["", "Score on the nominal plant against the control period (MuJoCo, sampled; mean over "
                      "the seeds [95 % CI]):", ""]
            lines.append("| controller | " + " | ".join(f"T = {float(p) * 1e6:g} µs" for p in periods) + " |")
            lines.append("|---|" + "---|" * len(periods))
            for kind, per in sd["rate"].items():
                lines.append(f"| {kind} | " + " | ".join(_ci(per[p]) for p in periods) + " |")
            if sd.get("rate_pairs"):  # (a document built before the rate runs were ranked has none)
                lines += ["", "Which controller is best at which control rate (the same rule: a pair is ordered "
                          "only where the interval of its difference over the seeds excludes zero):", ""]
                lines += [f"- {line}" for line in rate_verdicts(sd)]
    return "\n".join(lines) + "\n"


def _rate_best(sd: dict) -> dict:
    """``{period: kind or None}``: at each rate period of the setting ``sd``, the controller whose
    difference to every other scored controller has an interval below zero."""
    out = {}
    for p, pairs in sd.get("rate_pairs", {}).items():
        scored = _scored_at(sd, p)
        wins = {k: 0 for k in scored}
        for pair, d in pairs.items():
            if d["excludes_zero"]:
                wins[_order(pair, d)[0]] += 1
        best = [k for k in scored if len(scored) > 1 and wins[k] == len(scored) - 1]
        out[p] = best[0] if best else None
    return out


def _scored_at(sd: dict, p: str) -> list[str]:
    """The controllers of the setting ``sd`` with a scored rate run at the period ``p``."""
    return [k for k, per in sd["rate"].items() if "mean" in per.get(p, {})]


def rate_verdicts(sd: dict) -> list[str]:
    """One sentence per control period of the setting ``sd``: the controller that beats every other one
    there, or that no single best is resolved, then the ordered pairs ("A beats B" only where the interval
    of A − B excludes zero) and how many pairs are not resolved."""
    out, bests = [], _rate_best(sd)
    for p, pairs in sd.get("rate_pairs", {}).items():
        scored = _scored_at(sd, p)
        head = f"T = {float(p) * 1e6:g} µs: "
        if not scored:
            out.append(head + "no rate run has a score.")
            continue
        beats = [v for v in verdicts({"pairs": pairs}) if " beats " in v]
        open_ = len(pairs) - len(beats)
        best = bests[p]
        lowest = min(scored, key=lambda k: sd["rate"][k][p]["mean"])
        lead = (f"**{best} is best** (it beats every other controller)" if best else
                f"no single best resolved (lowest mean: {lowest})")
        rest = ("; " + "; ".join(beats)) if beats else ""
        tail = f"; {open_} of {len(pairs)} pairs not resolved" if open_ else ""
        out.append(head + lead + rest + tail + ".")
    return out


def _scored(sd: dict) -> bool:
    """Whether any held-out run of the setting ``sd`` has a score."""
    return any(r.get("score") is not None for held in sd.get("heldout", {}).values()
               for runs in held.get("runs", {}).values() for r in runs)


def _rated(sd: dict) -> bool:
    """Whether any rate run of the setting ``sd`` has a score."""
    return any("mean" in cell for per in sd.get("rate", {}).values() for cell in per.values())


def _standard_plan(doc: dict) -> bool:
    from spa_mj.studies.comparison import meets_standard

    plan = doc["plan"]
    return meets_standard(len(plan["seeds"]), plan["trials"], plan["heldout_n"])


def _incomplete(sd: dict, plan: dict) -> str | None:
    """The sentence saying that a setting has not run to the plan's budget, or None when it has (or the
    document predates the per-setting budget)."""
    b = sd.get("budget")
    if b is None or b["complete"]:
        return None
    if not b["run"]:
        return f"**Not run yet** at this budget ({plan['trials']} trials per seed)."
    return (f"**Incomplete, not ranked:** {b['studies_complete']} of {b['studies']} studies hold all "
            f"{plan['trials']} trials, {b['heldout_runs']} of {b['heldout_expected']} held-out runs have run; "
            "the numbers below are of what has run.")


def pilot_markdown(pilot: dict | None, doc: dict | None) -> str:
    """The pilot's section of docs/tuning.md: its settings that the standard run ``doc`` has not completed."""
    if pilot is None:
        return "No pilot is kept.\n"
    if doc is not None and doc.get("command") == pilot.get("command"):
        return "The comparison above is the pilot itself: no standard run has been built yet.\n"
    keep = [s for s in pilot["settings"] if doc is None or not _standard_plan(doc) or s not in doc["settings"]
            or _incomplete(doc["settings"][s], doc["plan"])]
    if not keep:
        return "Every setting of the pilot has run to the standard budget above: the pilot is superseded.\n"
    sub = dict(pilot, settings={s: pilot["settings"][s] for s in keep})
    return markdown(sub, PILOT)


def _margin_cell(mg: dict | None, hi: float, unit: str = "") -> str:
    """One law's margin as written: the period (followed by ``unit``), or why there is none."""
    if mg is None:
        return "not run"
    if mg.get("own_status"):
        return f"none: {mg['own_status']} at its own period ({mg['own_period'] * 1e6:g} µs)"
    if mg.get("all_pass"):
        return f"≥ {hi:.3g}{unit} (every period passed)"
    return "none passed" if mg.get("margin") is None else f"{mg['margin']:.3g}{unit}"


def _cost(doc: dict) -> float:
    total = 0.0
    for v in doc.get("cost_s", {}).values():
        total += sum(v.values()) if isinstance(v, dict) else float(v)
    return total


def claim(doc: dict | None) -> str:
    """The README's paragraph on the comparison (below the claims table)."""
    if doc is None:
        return "**Tuned comparison:** not run yet (`python experiments/tune/comparison.py`).\n"
    parts = []
    for setting, sd in doc["settings"].items():
        if _incomplete(sd, doc["plan"]):
            parts.append(f"`{setting}`: {'not run yet' if not sd['budget']['run'] else 'incomplete'} at this budget")
            continue
        beats = [v.split(" (")[0] for v in verdicts(sd["heldout"].get("same", {})) if " beats " in v]
        parts.append(f"`{setting}`: " + ("; ".join(beats) if beats else "no difference resolved"))
    rates = []
    for setting, sd in doc["settings"].items():
        for kind, mg in sd.get("margin", {}).items():
            rates.append(f"{kind} ({setting}) {_margin_cell(mg, doc['plan']['margin_range'][1], ' s')}")
    gains = [f"{kind} ({setting}) {kd['max_loop_gain']:.3g}/s" for setting, sd in doc["settings"].items()
             for kind, kd in sd["kinds"].items() if kd.get("max_loop_gain") is not None]
    extra = ""
    if rates:
        extra += " Largest control period holding the nominal score within 10 %: " + ", ".join(rates) + "."
    if gains:
        extra += " Largest f4·K along the held-out runs: " + ", ".join(gains) + "."
    best = [f"`{setting}` " + ", ".join(f"{float(p) * 1e6:g} µs {k or 'none resolved'}" for p, k in _rate_best(sd).items())
            for setting, sd in doc["settings"].items() if _rated(sd) and not _incomplete(sd, doc["plan"])]
    if best:
        extra += (" The controller that beats every other one at each control period (nominal plant, "
                  "intervals over seeds): " + "; ".join(best) + ".")
    budget = ("" if _standard_plan(doc) else
              f"a **pilot** ({len(doc['plan']['seeds'])} seeds × {doc['plan']['trials']} trials, "
              f"{doc['plan']['heldout_n']} held-out plants per set: below the standard, not a ranking); ")
    return ("**Tuned comparison** (held-out plants of the tuning box, 95 % bootstrap intervals over seeds and "
            f"plants; a pair is named only where its interval excludes zero): {budget}" + " · ".join(parts)
            + "." + extra + f" From [comparison.json]({ARTEFACT}) ([docs/tuning.md](docs/tuning.md#the-comparison-redone)), "
            "made by `python experiments/tune/comparison.py`.\n")


def figures(doc: dict, folder: Path, prefix: str = "comparison") -> list[Path]:
    """``<prefix>_heldout.png`` and, with rate runs, ``<prefix>_rate.png`` in ``folder`` (none for a setting
    not run yet)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    settings = [s for s, sd in doc["settings"].items() if _scored(sd)]  # a setting not run yet has no panel
    if not settings:
        return written
    boxes = ["same", "wide"]
    fig, axes = plt.subplots(len(boxes), len(settings), figsize=(4.2 * len(settings), 6.5), squeeze=False)
    for j, setting in enumerate(settings):
        sd = doc["settings"][setting]
        for i, box in enumerate(boxes):
            ax = axes[i][j]
            held = sd["heldout"].get(box, {})
            kinds = list(sd["kinds"])
            for x, kind in enumerate(kinds):
                runs = held.get("runs", {}).get(kind, [])
                ys = [r["score"] for r in runs if r["score"] is not None]
                jitter = np.linspace(-0.15, 0.15, len(ys)) if ys else []
                ax.scatter(x + np.asarray(jitter), ys, s=9, alpha=0.5, color="0.4")
                k = held.get("kinds", {}).get(kind)
                if k:
                    ax.errorbar([x], [k["mean"]], yerr=[[k["mean"] - k["lo"]], [k["hi"] - k["mean"]]], fmt="o",
                                color="C3", capsize=4)
            ax.set_xticks(range(len(kinds)), kinds)
            ax.set_yscale("log")
            ax.set_title(f"{setting}, {box} box", fontsize=9)
            if j == 0:
                ax.set_ylabel("held-out score (rad)")
    fig.suptitle("Held-out scores (grey: each plant and seed; red: mean, 95 % bootstrap CI)", fontsize=10)
    fig.tight_layout()
    p = folder / f"{prefix}_heldout.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    written.append(p)
    rated = [s for s in settings if _rated(doc["settings"][s])]
    if rated:
        fig, axes = plt.subplots(1, len(rated), figsize=(5.5 * len(rated), 4), squeeze=False)
        for j, setting in enumerate(rated):
            ax = axes[0][j]
            for kind, per in doc["settings"][setting]["rate"].items():
                T = np.array([float(p) for p in per])
                mean = np.array([per[p].get("mean", np.nan) for p in per], dtype=float)
                lo = np.array([per[p].get("lo", np.nan) for p in per], dtype=float)
                hi = np.array([per[p].get("hi", np.nan) for p in per], dtype=float)
                (line,) = ax.plot(T, mean, "o-", label=kind)
                ax.fill_between(T, lo, hi, alpha=0.2, color=line.get_color())
                mg = doc["settings"][setting].get("margin", {}).get(kind, {}).get("margin")
                if mg is not None:  # the best seed's margin (spa-mj margin): dashed, in the law's colour
                    ax.axvline(mg, color=line.get_color(), ls="--", lw=1)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_xlabel("control period T (s)")
            ax.set_ylabel("score on the nominal plant (rad)")
            ax.set_title(f"laws tuned in setting {setting}; 1 rad = lost; dashed: margin", fontsize=9)
            ax.legend(fontsize=8)
        fig.tight_layout()
        p = folder / f"{prefix}_rate.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written
