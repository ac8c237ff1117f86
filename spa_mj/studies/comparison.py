"""The controller comparison (docs/tuning.md): its plan, its held-out and rate runs, and ``comparison.json``.

The study itself is driven by ``experiments/tune/comparison.py``; this module
holds what is tested and reused: the plan, the scenarios of the held-out and
rate runs, the score of a held-out run, the bootstrap over seeds and plant
variants, and the document ``comparison.json``.

Statistics (:func:`bootstrap`). For one setting and one held-out set, each
controller has a table ``value[seed, variant]``. Its figure is the mean of
the table. A bootstrap resample draws the seeds with replacement,
independently per controller (each controller was tuned by its own seeds),
and the variants with replacement, the same draw for every controller (the
plants are shared, so a difference is paired on them). The interval is the
2.5 and 97.5 percentiles of the resampled means (and of the resampled
differences, for a pair). A sentence "A beats B" is written only when the
interval of ``A - B`` excludes zero.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

__all__ = ["SETTINGS", "KINDS", "RATE_PERIODS", "HELDOUT_BOXES", "STANDARD", "meets_standard", "Plan", "score",
           "heldout_jobs", "rate_jobs", "margin_problems", "bootstrap", "build"]

SETTINGS = ("limit10", "effort", "sampled")
"""The tuning settings (``experiments/tune/comparison/<setting>.toml``)."""
KINDS = ("spa", "full_rbf", "lqr", "pid")
"""The controllers compared."""
RATE_PERIODS = (1e-5, 4e-5, 1e-4, 1e-3)
"""Control periods of the rate runs, s (10 µs to 1 ms; each a whole multiple of the MuJoCo step used)."""
RATE_STEP = 1e-4
"""The MuJoCo step of a rate run is ``min(RATE_STEP, T)``, s: as in the sampled setting, where h = T = 1e-4 s
moved the steady rms by at most 0.17 % from h = 2e-5 s (experiments/tune/comparison/sampled.toml)."""
MARGIN_STEP = 2e-5
"""The MuJoCo step of the margin runs, s: every period the margin tries from 20 µs on is a whole multiple."""

#: The held-out plant sets: the tuning box (new draws) and a wider one (extrapolation). Seeds 2 and 3;
#: the tuning variants use seed 1, so no held-out plant is a tuning plant.
HELDOUT_BOXES = {
    "same": {"seed": 2, "plant.k": [6.0, 11.0], "plant.Jl": [0.25, 0.45], "plant.backlash": [0.0, 0.004],
             "plant.drive_friction": [0.0, 0.05], "plant.load_friction": [0.0, 0.05]},
    "wide": {"seed": 3, "plant.k": [4.5, 13.0], "plant.Jl": [0.18, 0.55], "plant.backlash": [0.0, 0.008],
             "plant.drive_friction": [0.0, 0.1], "plant.load_friction": [0.0, 0.1]},
}
HELDOUT_T = (20.0, 10.0)
"""(t_final, t_steady) of the held-out and rate runs, s."""
LOST_SCORE = 1.0
"""The score of a held-out run that lost the reference, diverged or failed: the loss threshold, rad
(``sim.max_tracking_error`` of the settings): no tracking counts as well as standing still."""
EFFORT_WEIGHT = 1e-3
"""Weight of ``rms_u`` in the effort setting's score, rad/(N m): 10 N m rms torque weighs as 10 mrad rms error."""


STANDARD = {"seeds": 3, "trials": 48, "heldout_n": 8}
"""The reviewer's standard budget: TPE seeds per controller and setting, trials per seed, plants per held-out set."""


def meets_standard(n_seeds: int, trials: int, heldout_n: int) -> bool:
    """Whether a plan's budget is at least :data:`STANDARD`."""
    return n_seeds >= STANDARD["seeds"] and trials >= STANDARD["trials"] and heldout_n >= STANDARD["heldout_n"]


@dataclass(frozen=True)
class Plan:
    """What one comparison runs (recorded in comparison.json)."""

    settings: tuple = SETTINGS
    kinds: tuple = KINDS
    seeds: tuple = (0, 1, 2)
    trials: int = 48
    heldout_n: int = 8
    rate_settings: tuple = SETTINGS
    rate_periods: tuple = RATE_PERIODS
    margin_settings: tuple = ()
    margin_range: tuple = (2e-5, 2e-3)
    margin_coarse: int = 5
    margin_tol: float = 2e-5
    margin_factor: float = 1.1
    n_boot: int = 4000
    boot_seed: int = 0


def score(setting: str, row: dict) -> float | None:
    """The held-out score of one run: rms_error_ss (rad), plus ``EFFORT_WEIGHT * rms_u`` in the effort
    setting; :data:`LOST_SCORE` for a lost, diverged or failed run; None for an unresolved one (no verdict)."""
    status = row.get("status")
    if status == "unresolved":
        return None
    if status != "ok":
        return LOST_SCORE
    v = row.get("rms_error_ss")
    if setting == "effort":
        u = row.get("rms_u")
        return None if v is None or u is None else float(v) + EFFORT_WEIGHT * float(u)
    return None if v is None else float(v)


def _variants(box: str, n: int) -> list[dict]:
    from spa_mj.studies.design import random_points

    spec = dict(HELDOUT_BOXES[box])
    return random_points(Path(f"heldout-{box}"), {"n": n, **spec})[0]


def _scenario(best: Path, pairs: list):
    from spa_mj.infra.tomlfile import read_toml
    from spa_mj.scenario import scenario_from_dict

    return scenario_from_dict(read_toml(best, "scenario file"), str(best), pairs)


def heldout_jobs(plan: Plan, study: Path, folder: Path) -> list:
    """The executor jobs of one study's held-out runs: ``best.toml`` on every plant of both boxes."""
    t_final, t_steady = HELDOUT_T
    jobs = []
    for box in HELDOUT_BOXES:
        for i, v in enumerate(_variants(box, plan.heldout_n)):
            pairs = [("sim.t_final", t_final), ("sim.t_steady", t_steady), *v.items()]
            jobs.append((len(jobs), {"box": box, "variant": i}, _scenario(study / "best.toml", pairs),
                         folder / f"{box}-{i}", False))
    return jobs


def rate_jobs(plan: Plan, study: Path, folder: Path) -> list:
    """One study's rate runs: ``best.toml`` on the nominal plant, MuJoCo, sampled at each period."""
    setting = study.name.split("-", 1)[0]
    if setting not in plan.rate_settings:
        return []
    t_final, t_steady = HELDOUT_T
    jobs = []
    for T in plan.rate_periods:
        pairs = [("sim.t_final", t_final), ("sim.t_steady", t_steady), ("sim.engine", "mujoco"),
                 ("sim.control_mode", "sampled"), ("sim.control_period", T), ("sim.timestep", min(RATE_STEP, T))]
        jobs.append((len(jobs), {"period": T}, _scenario(study / "best.toml", pairs), folder / f"T{T:.0e}", False))
    return jobs


def _best_studies(plan: Plan, out: Path) -> dict:
    """``{(setting, kind): study folder}``: the seed whose study has the lowest best value."""
    best = {}
    for setting in plan.settings:
        for kind in plan.kinds:
            cands = []
            for seed in plan.seeds:
                t = _trials(out / "tune" / f"{setting}-{kind}-s{seed}", plan.trials)
                if t["best"] is not None:
                    cands.append((t["best"]["value"], seed))
            if cands:
                best[(setting, kind)] = out / "tune" / f"{setting}-{kind}-s{min(cands)[1]}"
    return best


def _own_rate(study: Path, out: Path) -> tuple[float, dict | None]:
    """``(T, metrics)``: the law's own control period (its setting's, 100 µs sampled; 40 µs for a law tuned in
    continuous time) and the metrics of its rate run there (None before it has run)."""
    from spa_mj.infra.tomlfile import read_toml

    sim = read_toml(study / "best.toml", "scenario file").get("sim", {})
    own = sim.get("control_period", 1e-4) if sim.get("control_mode") == "sampled" else 4e-5
    return own, _metrics(out / "rate" / study.name / f"T{own:.0e}")


def _anchor(m: dict | None) -> float | None:
    """The steady rms (rad) of a law's own-period rate run ``m`` that its margin's limit is drawn from, or
    None: not run yet, or not ok there (a law lost at its own period has no margin to find)."""
    ok = m is not None and m.get("status") == "ok"
    return m.get("rms_error_ss") if ok else None


def margin_problems(plan: Plan, out: Path) -> list:
    """``[(name, scenario file, limit)]``: ``spa-mj margin`` of the best study of each (setting, kind) of
    ``plan.margin_settings`` on sim.control_period; the limit is ``margin_factor`` times the nominal rate run
    at the setting's own period (100 µs sampled; 40 µs for a continuous setting, inside the bracket)."""
    probs = []
    for (setting, kind), study in _best_studies(plan, out).items():
        if setting not in plan.margin_settings:
            continue
        own, m = _own_rate(study, out)
        rms = _anchor(m)
        if rms is None:
            continue
        scen = out / "margin" / f"{study.name}.toml"
        scen.parent.mkdir(parents=True, exist_ok=True)
        t_final, t_steady = HELDOUT_T
        from spa_mj.scenario.write import to_toml

        pairs = [("sim.engine", "mujoco"), ("sim.control_mode", "sampled"), ("sim.control_period", own),
                 ("sim.timestep", MARGIN_STEP), ("sim.t_final", t_final), ("sim.t_steady", t_steady)]
        scen.write_text(to_toml(_scenario(study / "best.toml", pairs)))
        probs.append((study.name, scen, plan.margin_factor * float(rms)))
    return probs


# ----------------------------------------------------------------------------------------- reading back


def _metrics(folder: Path) -> dict | None:
    f = folder / "metrics.json"
    return json.loads(f.read_text()) if f.is_file() else None


def _num(text: str):
    if text in ("", None):
        return None
    try:
        return float(text)
    except ValueError:
        return text


def _trials(folder: Path, cap: int | None = None) -> dict:
    """A tuning study's trials.csv summarised: counts by status, finite trials, the best trial; only the
    trials numbered below ``cap`` when given (the plan's budget: a resumed study may hold more)."""
    f = folder / "trials.csv"
    out = {"trials": 0, "finite": 0, "status": {}, "best": None}
    if not f.is_file():
        return out
    with f.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        if cap is not None and int(r["number"]) >= cap:
            continue
        out["trials"] += 1
        out["status"][r["status"]] = out["status"].get(r["status"], 0) + 1
        v = _num(r["value"])
        if isinstance(v, float) and math.isfinite(v):
            out["finite"] += 1
            if out["best"] is None or v < out["best"]["value"]:
                params = {k: _num(r[k]) for k in r if k.startswith("controller.")}
                out["best"] = {"number": int(r["number"]), "value": v, "params": params}
    return out


def _on_bounds(tuning_file: Path, params: dict) -> list[str]:
    """The parameters of ``params`` within 2 % (of the range, in the parameter's own scale) of a bound."""
    from spa_mj.studies.tune.spec import load_tuning

    spec = load_tuning(tuning_file)
    hits = []
    for p in spec.space:
        v = params.get(p.name)
        if p.kind == "choice" or not isinstance(v, float):
            continue
        f = (lambda x: math.log(x)) if p.log else (lambda x: x)
        lo, hi = f(p.low), f(p.high)
        pos = (f(v) - lo) / (hi - lo)
        if pos < 0.02 or pos > 0.98:
            hits.append(f"{p.name} = {v:.4g} at its {'low' if pos < 0.5 else 'high'} bound")
    return hits


def bootstrap(tables: dict, n_boot: int = 4000, seed: int = 0) -> dict:
    """Means and 95 % percentile intervals of each controller's table and of every pairwise difference.

    Parameters
    ----------
    tables : dict
        ``{kind: array (seeds, variants)}``, NaN where a run has no score
        (unresolved); every table has the same variants (columns).
    n_boot : int
        Resamples.
    seed : int
        Seed of the resampling (the intervals are reproducible).

    Returns
    -------
    dict
        ``{"kinds": {kind: {"mean", "lo", "hi", "n_scored", "n_unscored"}},
        "pairs": {"A-B": {"diff", "lo", "hi", "excludes_zero"}}}``; a kind
        with no score at all is left out.
    """
    rng = np.random.default_rng(seed)
    kinds = [k for k, t in tables.items() if np.isfinite(np.asarray(t, float)).any()]
    arrays = {k: np.asarray(tables[k], float) for k in kinds}
    n_var = next(iter(arrays.values())).shape[1] if arrays else 0
    var_draw = rng.integers(0, n_var, size=(n_boot, n_var)) if n_var else None
    boots = {}
    for k in kinds:
        a = arrays[k]
        seed_draw = rng.integers(0, a.shape[0], size=(n_boot, a.shape[0]))
        sub = a[seed_draw[:, :, None], var_draw[:, None, :]]  # (n_boot, seeds, variants)
        with warnings.catch_warnings():  # a resample of unscored runs only has no mean: NaN, dropped below
            warnings.simplefilter("ignore", RuntimeWarning)
            boots[k] = np.nanmean(sub.reshape(n_boot, -1), axis=1)
    out = {"kinds": {}, "pairs": {}}
    for k in kinds:
        a = arrays[k]
        b = boots[k][np.isfinite(boots[k])]
        out["kinds"][k] = {"mean": float(np.nanmean(a)), "lo": float(np.percentile(b, 2.5)),
                           "hi": float(np.percentile(b, 97.5)), "n_scored": int(np.isfinite(a).sum()),
                           "n_unscored": int((~np.isfinite(a)).sum())}
    for i, ka in enumerate(kinds):
        for kb in kinds[i + 1:]:
            d = boots[ka] - boots[kb]
            d = d[np.isfinite(d)]
            lo, hi = float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))
            out["pairs"][f"{ka}-{kb}"] = {"diff": out["kinds"][ka]["mean"] - out["kinds"][kb]["mean"], "lo": lo,
                                          "hi": hi, "excludes_zero": bool(lo > 0 or hi < 0)}
    return out


def _table(plan: Plan, out: Path, setting: str, kind: str, box: str):
    """``(value[seed, variant], per-run records)`` of one controller's held-out runs in one box."""
    table = np.full((len(plan.seeds), plan.heldout_n), np.nan)
    runs = []
    for si, seed in enumerate(plan.seeds):
        study = out / "tune" / f"{setting}-{kind}-s{seed}"
        if _no_law(study):
            table[si, :] = LOST_SCORE
            runs += [{"seed": seed, "variant": i, "status": "no_tuned_law", "score": LOST_SCORE}
                     for i in range(plan.heldout_n)]
            continue
        for i in range(plan.heldout_n):
            m = _metrics(out / "heldout" / f"{setting}-{kind}-s{seed}" / f"{box}-{i}")
            if m is None:
                continue
            s = score(setting, m)
            table[si, i] = np.nan if s is None else s
            runs.append({"seed": seed, "variant": i, "status": m["status"], "score": s,
                         "rms_error_ss": m.get("rms_error_ss"), "rms_u": m.get("rms_u"),
                         "saturated_fraction": m.get("saturated_fraction"),
                         "max_loop_gain": m.get("max_loop_gain"),
                         "timestep_used": (m.get("numerics") or {}).get("timestep_used")})
    return table, runs


def build(plan: Plan, out: Path, cost: dict, command: str) -> dict:
    """comparison.json from the study folder ``out`` (what exists of it: a stage not run is absent)."""
    root = Path(__file__).resolve().parents[2]
    doc = {"plan": asdict(plan), "command": command, "cost_s": cost, "settings": {}}
    standard = meets_standard(len(plan.seeds), plan.trials, plan.heldout_n)
    best = _best_studies(plan, out)
    for setting in plan.settings:
        sd = {"kinds": {}, "heldout": {}, "rate": {}, "margin": {}}
        held = {(kind, box): _table(plan, out, setting, kind, box) for kind in plan.kinds for box in HELDOUT_BOXES}
        for kind in plan.kinds:
            kd = {"seeds": {}}
            tuning_file = root / "experiments" / "tune" / "comparison" / setting / f"{kind}.toml"
            for seed in plan.seeds:
                t = _trials(out / "tune" / f"{setting}-{kind}-s{seed}", plan.trials)
                if t["best"] is not None and tuning_file.is_file():
                    t["best"]["on_bounds"] = _on_bounds(tuning_file, t["best"]["params"])
                kd["seeds"][str(seed)] = t
            kd["trials_per_seed"] = plan.trials
            runs = [r for box in HELDOUT_BOXES for r in held[(kind, box)][1]]
            gains = [r["max_loop_gain"] for r in runs if isinstance(r.get("max_loop_gain"), float)]
            kd["max_loop_gain"] = max(gains) if gains else None
            sat = [r["saturated_fraction"] for r in runs if isinstance(r.get("saturated_fraction"), float)]
            kd["saturated_fraction_mean"] = float(np.mean(sat)) if sat else None
            sd["kinds"][kind] = kd
        sd["budget"] = _budget(plan, sd["kinds"], held, standard)
        for box in HELDOUT_BOXES:
            tabs = {kind: held[(kind, box)][0] for kind in plan.kinds}
            runs = {kind: held[(kind, box)][1] for kind in plan.kinds}
            stats = bootstrap(tabs, plan.n_boot, plan.boot_seed)
            sd["heldout"][box] = {"runs": runs, **stats}
        if setting in plan.rate_settings:
            sd["rate"], sd["rate_pairs"] = _rate(plan, out, setting)
        for (s2, kind), study in best.items():
            f = out / "margin" / study.name / "margin.json"
            if s2 == setting and f.is_file():
                m = json.loads(f.read_text())
                sd["margin"][kind] = {k: m.get(k) for k in ("limit", "margin", "all_pass", "bracket", "first_failure",
                                                            "unresolved", "monotone", "wall_time_s")}
                sd["margin"][kind]["study"] = study.name
            elif s2 == setting and setting in plan.margin_settings:
                own, m = _own_rate(study, out)
                if m is not None and _anchor(m) is None:  # margin_problems left it out: no margin to find
                    sd["margin"][kind] = {"margin": None, "study": study.name, "own_period": own,
                                          "own_status": m.get("status")}
        doc["settings"][setting] = sd
    doc["standard_met"] = standard and all(sd["budget"]["complete"] for sd in doc["settings"].values())
    return doc


def _no_law(study: Path) -> bool:
    """Whether the seed's tuning ran and found no law that tracks (no ``best.toml``): the controller as
    tuned by that seed tracks no plant, and scores :data:`LOST_SCORE` on every held-out and rate run."""
    return (study / "trials.csv").is_file() and not (study / "best.toml").is_file()


def _rate(plan: Plan, out: Path, setting: str) -> tuple[dict, dict]:
    """One setting's rate runs read back: ``({kind: {period: {"values", "mean", "lo", "hi", ...}}},
    {period: pairs})``. At each period the controllers are bootstrapped together (:func:`bootstrap`, one
    plant, the seeds resampled per controller), so that every pair has its interval."""
    tabs = {kind: np.full((len(plan.seeds), len(plan.rate_periods)), np.nan) for kind in plan.kinds}
    for kind, tab in tabs.items():
        for si, seed in enumerate(plan.seeds):
            if _no_law(out / "tune" / f"{setting}-{kind}-s{seed}"):  # as in the held-out table
                tab[si, :] = LOST_SCORE
                continue
            for j, T in enumerate(plan.rate_periods):
                m = _metrics(out / "rate" / f"{setting}-{kind}-s{seed}" / f"T{T:.0e}")
                s = None if m is None else score(setting, m)
                tab[si, j] = np.nan if s is None else s
    rate = {kind: {} for kind in plan.kinds}
    pairs = {}
    for j, T in enumerate(plan.rate_periods):
        b = bootstrap({kind: tab[:, j:j + 1] for kind, tab in tabs.items()}, plan.n_boot, plan.boot_seed)
        for kind, tab in tabs.items():
            rate[kind][repr(T)] = {"values": [None if not np.isfinite(v) else float(v) for v in tab[:, j]],
                                   **b["kinds"].get(kind, {})}
        pairs[repr(T)] = b["pairs"]
    return rate, pairs


def _budget(plan: Plan, kinds: dict, held: dict, standard: bool) -> dict:
    """What of one setting's plan has run: trials per study (counted up to the plan's budget), studies
    holding the whole budget, held-out runs present; ``complete`` when every study and held-out run is."""
    trials = {f"{kind}-s{seed}": kd["seeds"][str(seed)]["trials"] for kind, kd in kinds.items()
              for seed in plan.seeds}
    full = sum(1 for n in trials.values() if n >= plan.trials)
    runs = sum(len(r) for _, r in held.values())
    expected = len(held) * len(plan.seeds) * plan.heldout_n
    return {"trials": trials, "studies": len(trials), "studies_complete": full, "heldout_runs": runs,
            "heldout_expected": expected, "run": any(trials.values()),
            "complete": full == len(trials) and runs == expected, "standard": standard}
