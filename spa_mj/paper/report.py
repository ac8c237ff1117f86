"""The claims of ``spa-mj reproduce``: each paper claim measured from the study's rows.

Every claim row names the input preset its evidence uses (``literal``,
``auto`` or ``fixed``: run 1's ``auto`` scale written out as a list, docs/equations.md §5),
the runs it reads and the command that produced them. A claim whose runs are
missing or diverged says so instead of a number.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HH_OFF", "THEOREM_RUNS", "claims", "theorem_claims", "report", "fmt"]

THEOREM_RUNS = ("run1_engaged", "run2_engaged", "run1_literal", "run2_literal")
"""The runs along which Theorem 2's bound is evaluated (docs/equations.md §6)."""

HH_OFF = 1e-12
"""Below this largest hᵀh over the steady window the network is called disengaged
(its torque -s φ̂ hᵀh/(2a²) is then nil; the literal runs reach 1e-30 and less)."""


def fmt(v, spec=".4g") -> str:
    """A number for the report; ``n/a`` for a missing or non-finite one."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        return "n/a"
    return format(v, spec)


def _cell(r: dict, key: str, spec=".4g") -> str:
    if r.get("diverged") and r.get(key) is None:
        return f"diverged (t = {fmt(r.get('diverged_at'))} s)"
    return fmt(r.get(key), spec)


def command(engine: str, quick: bool) -> str:
    return f"spa-mj reproduce --engine {engine}" + (" --quick" if quick else "")


def _rel(a, b) -> str:
    """``a`` against ``b`` as a signed relative change."""
    if b == 0:
        return "n/a"
    if a == b:
        return "identical"
    r = (a - b) / b
    if abs(r) < 1e-9:
        return f"equal to {abs(r):.1g} relative"
    return f"{100 * r:+.2g}%"


def claims(by: dict, engine: str, quick: bool) -> list[dict]:
    """The claim rows: ``{"claim", "preset", "measured", "runs", "command"}``."""
    cmd = command(engine, quick)

    def val(name, key="rms_error_ss"):
        return by.get(name, {}).get(key)

    def missing(*names):
        gone = [n for n in names if n not in by]
        bad = [n for n in names if n in by and by[n].get("diverged")]
        parts = ([f"{', '.join(gone)} not run"] if gone else []) + ([f"{', '.join(bad)} diverged"] if bad else [])
        return "not measured (" + ("; ".join(parts) or "metrics missing") + ")"

    def row(claim, preset, names, text):
        return {"claim": claim, "preset": preset, "measured": text, "runs": list(names), "command": cmd}

    def pair(claim, preset, a, b, what):
        va, vb = val(a), val(b)
        if va is None or vb is None:
            return row(claim, preset, (a, b), missing(a, b))
        ratio = f", ratio {fmt(va / vb, '.4g')}" if vb > 0 else ""
        return row(claim, preset, (a, b), f"{what}: steady rms {fmt(va)} rad against {fmt(vb)} rad "
                                          f"({_rel(va, vb)}{ratio})")

    out = []
    names = ("run1_literal", "run2_literal")
    h1, h2, u1 = val("run1_literal", "max_hh"), val("run2_literal", "max_hh"), val("run1_literal", "max_abs_u")
    if None in (h1, h2, u1):
        out.append(row("a, b chosen for the practical scope of α make the network effective", "literal", names,
                       missing(*names)))
    else:
        out.append(row("a, b chosen for the practical scope of α make the network effective", "literal", names,
                       f"never engages: max hᵀh = {fmt(h1, '.3g')} (run 1) and {fmt(h2, '.3g')} (run 2), largest "
                       f"torque {fmt(u1, '.3g')} N m, steady rms {fmt(val('run1_literal'))} rad (the load drifts)"))
    out.append(pair("run 2 (ε, η, γ) = (0.01, 100, 100) tracks better than run 1 (0.1, 10, 10)", "auto",
                    "run2_engaged", "run1_engaged", "run 2 against run 1"))
    out.append(pair("run 2 tracks better than run 1", "fixed", "fixed_run2", "fixed_run1", "run 2 against run 1"))
    a, b = val("eps_only"), val("run1_engaged")
    if a is None or b is None:
        out.append(row("smaller ε improves tracking", "auto", ("eps_only", "run1_engaged"),
                       missing("eps_only", "run1_engaged")))
    else:
        out.append(row("smaller ε improves tracking", "auto", ("eps_only", "run1_engaged"),
                       f"ε = 0.01 against 0.1: {fmt(a)} against {fmt(b)} rad ({_rel(a, b)}); under `auto` σ6 ∝ 1/ε "
                       "cancels s/ε, so ε cannot act: this tests the preset, not the claim"))
    out.append(_eps_scan(by, row))
    out.append(pair("larger γ and η improve tracking", "auto", "gamma_eta_only", "run1_engaged",
                    "γ = η = 100 against 10"))
    out.append(pair("larger γ and η improve tracking", "fixed", "fixed_run2", "fixed_eps_only",
                    "at ε = 0.01, γ = η = 100 against 10 (at ε = 0.1 the fixed scale is the auto one)"))
    out.append(pair("(testbed) what moves the result is γ/η", "auto", "ratio_10", "run1_engaged",
                    "γ/η = 10 against 1"))
    out.append(pair("(testbed) what moves the result is γ/η", "fixed", "fixed_ratio_10", "fixed_eps_only",
                    "at ε = 0.01, γ/η = 10 against 1"))
    out.append(pair("(check) the fixed scale is run 1's auto scale", "fixed and auto", "fixed_run1", "run1_engaged",
                    "fixed_run1 against run1_engaged"))
    out.append({"claim": "one adaptive parameter reduces the amount of NN computations", "preset": "auto",
                "measured": "not measured by this command: the compiled per-evaluation cost of full_rbf against SPA "
                            "at 9, 81 and 729 centres and the closed-loop cost are `spa-mj bench --only eval,analytic`",
                "runs": [], "command": "spa-mj bench --only eval,analytic"})
    return out + theorem_claims(by, cmd)


def theorem_claims(by: dict, cmd: str) -> list[dict]:
    """Theorem 2's rows for :data:`THEOREM_RUNS`: the |s| bound, the tracking-error bound, the rate.

    Each row has ``id`` (``theorem2_<run>_s``, ``_e``, ``_rate``), ``bound`` and
    ``measured`` (numbers, or None when the run gives none), ``holds`` (bool, or
    None when not measured), ``detail`` (the estimated μ0, d0, φ, c, C) and the
    usual ``claim``, ``preset``, ``runs``, ``command``.
    """
    out = []
    for name in THEOREM_RUNS:
        r = by.get(name, {})
        th = r.get("theorem")
        preset = r.get("preset", "auto" if name.endswith("engaged") else "literal")
        base = {"preset": preset, "runs": [name], "command": cmd}
        specs = (("s", f"Theorem 2: |s| stays within the ultimate bound over the steady window ({name})"),
                 ("e", f"Theorem 2: the tracking error stays within the bound |s| implies ({name})"),
                 ("rate", f"Theorem 2: V stays within the rate-c envelope toward C/c, c = min(1/ε, η) ({name}; "
                          "measured: the run's own rate)"))
        if th is None:
            why = ("not run" if name not in by else "diverged" if r.get("diverged") else "not an SPA run")
            out += [{"id": f"theorem2_{name}_{k}", "claim": text, **base, "measured": None, "bound": None,
                     "holds": None, "detail": f"not measured ({name} {why})"} for k, text in specs]
            continue
        prem = ("; premises not met: " + ", ".join(th["premises"])) if th["premises"] else ""
        ridge = "W* = 0" if th["ridge"] is None else f"ridge {fmt(th['ridge'], '.2g')}"
        est = (f"μ0 = {fmt(th['mu0'])} N m (max residual of the ideal-weight fit along the run, {ridge}; "
               f"{fmt(th['mu0_ss'])} N m over the steady window), d0 = {fmt(th['d0'])} N m, φ = ‖W*‖² = "
               f"{fmt(th['phi'])}, c = {fmt(th['c'])} 1/s, C = {fmt(th['C'])}, C/c = {fmt(th['C'] / th['c'])}, "
               f"V(0) = {fmt(th['V0'])}{prem}")
        out.append({"id": f"theorem2_{name}_s", "claim": specs[0][1], **base, "measured": th["s_measured"],
                    "bound": th["s_bound"], "holds": th["s_measured"] <= th["s_bound"],
                    "detail": f"steady max |s| = {fmt(th['s_measured'])} against the bound {fmt(th['s_bound'])} "
                              f"(ultimate {fmt(th['s_ultimate'])}); {est}"})
        out.append({"id": f"theorem2_{name}_e", "claim": specs[1][1], **base, "measured": th["e_measured"],
                    "bound": th["e_bound"], "holds": th["e_measured"] <= th["e_bound"],
                    "detail": f"steady max |e| = {fmt(th['e_measured'])} rad against {fmt(th['e_bound'])} rad "
                              f"(|e| <= free response + |g| * bound on |s|, ∫|g| = {fmt(th['g_l1'])} s³)"})
        obs = th["rate_observed"]
        env = ("the rate is not exercised: V(0) is already below C/c" if th["rate_measured"] is None
               else f"the largest rate whose envelope contains V is {fmt(th['rate_measured'])} 1/s")
        out.append({"id": f"theorem2_{name}_rate", "claim": specs[2][1], **base, "measured": obs,
                    "bound": th["c"], "holds": bool(th["rate_holds"]),
                    "detail": f"V(t) <= C/c + (V(0) - C/c) e^(-c t) at every point: "
                              f"{'yes' if th['rate_holds'] else 'no'} (largest V/envelope {fmt(th['rate_used'])}); "
                              f"{env}; measured: " + (
                                  f"the run's own rate from the peak of V ({fmt(th['V_peak'])} at "
                                  f"t = {fmt(th['t_peak'])} s) to its steady level, {fmt(obs)} 1/s against "
                                  f"c = {fmt(th['c'])} 1/s" if obs is not None else
                                  "none: V does not decay to a steady level (its steady-window maximum "
                                  f"exceeds its largest value before, {fmt(th['V_peak'])})")})
    return out


def _eps_scan(by: dict, row) -> dict:
    """ε under the fixed scale (γ = η = 10): the rms at each ε and where the network disengages."""
    scan = sorted((r for r in by.values() if r["preset"] == "fixed" and r["gamma"] == 10.0 and r["eta"] == 10.0),
                  key=lambda r: -r["eps"])
    names = [r["name"] for r in scan]
    claim = "smaller ε improves tracking"
    if len(scan) < 2 or any(r.get("rms_error_ss") is None for r in scan):
        return row(claim, "fixed", names, "not measured (" + (", ".join(
            f"{r['name']} diverged" for r in scan if r.get("diverged")) or "fewer than 2 fixed-scale ε runs") + ")")
    parts = [f"ε = {r['eps']:g}: {fmt(r['rms_error_ss'])}" + ("" if r["engaged_ss"] else " (off)") for r in scan]
    on = [r for r in scan if r["engaged_ss"]]
    off = [r for r in scan if not r["engaged_ss"]]
    text = "steady rms (rad) " + ", ".join(parts)
    if on:
        lo, hi = on[-1], on[0]
        text += (f"; engaged, ε from {hi['eps']:g} down to {lo['eps']:g} changes it by "
                 f"{_rel(lo['rms_error_ss'], hi['rms_error_ss'])}")
    if off:
        first_off = max(off, key=lambda r: r["eps"])
        above = [r["eps"] for r in on if r["eps"] > first_off["eps"]]
        again = [r["eps"] for r in on if r["eps"] < first_off["eps"]]
        text += (f"; the network disengages (steady max hᵀh < {HH_OFF:g}: no torque, the load drifts) at "
                 f"ε = {first_off['eps']:g}" + (" and below" if not again else "")
                 + (f" (still engaged at ε = {min(above):g})" if above else ""))
    else:
        text += "; the network stays engaged at every ε of the scan"
    return row(claim, "fixed", names, text)


def _md(text: str) -> str:
    """A table cell's text with its pipes escaped (``|s|`` must not split the cell)."""
    return text.replace("|", "\\|")


def _measured(c: dict) -> str:
    """A claim row's measured cell; a theorem row says holds / fails / not measured and why."""
    if "id" not in c:
        return c["measured"]
    verdict = {True: "**holds**", False: "**fails**", None: "not measured"}[c["holds"]]
    return f"{verdict}: {c['detail']}"


def report(rows: list[dict], engine: str, quick: bool, sigma: list[float]) -> str:
    """``report.md``: the table of runs and the claims; diverged runs are marked, never dropped."""
    lines = [
        f"# Reproduction of Yang and Liu (2018), Section V — engine `{engine}`{' (quick: 5 s runs)' if quick else ''}",
        "",
        f"Produced by `{command(engine, quick)}`. Input presets (docs/equations.md §5): `literal` (σ = 1), "
        "`auto` (σ_i = max(1, |α_i(0)|/b), computed from each run's own ε) and `fixed`: run 1's `auto` "
        "scale written out as a list, the same for every ε, γ, η:",
        "",
        "σ = [" + ", ".join(repr(float(s)) for s in sigma) + "]",
        "",
        f"max hᵀh is over the whole run, steady max hᵀh over the steady window; below {HH_OFF:g} the network "
        "is disengaged (no torque).",
        "",
        "| run | what it tests | ε | γ | η | input | max hᵀh | steady max hᵀh | rms e (steady) | max abs u | final φ̂ |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['role']} | {r['eps']:g} | {r['gamma']:g} | {r['eta']:g} | {r['preset']} | "
            f"{fmt(r['max_hh'], '.3g')} | {fmt(r['max_hh_ss'], '.3g')} | {_cell(r, 'rms_error_ss')} | "
            f"{_cell(r, 'max_abs_u')} | {fmt(r['final_adaptive'])} |"
        )
    div = [r for r in rows if r["diverged"]]
    if div:
        lines += ["", "Diverged: " + "; ".join(
            f"{r['name']} at t = {fmt(r['diverged_at'])} s ({r['diverged_reason']})" for r in div) + "."]
    for status, label in (("lost_track", "Lost track"), ("unresolved", "Unresolved (no verdict: the numerics "
                                                                       "could not be trusted)")):
        bad = [r for r in rows if r.get("status") == status]
        if bad:
            lines += ["", f"{label}: " + "; ".join(f"{r['name']}: {r.get('status_reason')}" for r in bad) + "."]
    lines += ["", "## Claims", "", "| the paper says | preset | measured | runs | command |", "|---|---|---|---|---|"]
    for c in claims({r["name"]: r for r in rows}, engine, quick):
        lines.append(f"| {_md(c['claim'])} | {c['preset']} | {_md(_measured(c))} | {', '.join(c['runs']) or '—'} | "
                     f"`{c['command']}` |")
    return "\n".join(lines) + "\n"
