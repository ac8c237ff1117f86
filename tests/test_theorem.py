"""Theorem 2's bound along a run (spa_mj.paper.theorem, docs/equations.md §6)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from spa_mj.model.rbf import PAPER_CENTERS, PAPER_WIDTH, RBFLayer
from spa_mj.paper import theorem as T
from spa_mj.paper.report import THEOREM_RUNS, theorem_claims
from tests.conftest import run_analytic, scenario

QUICK = ("controller.kind=spa", "controller.rbf.input_scale=auto", "sim.t_final=5", "sim.t_steady=2.5")


def _inputs(n=400, seed=1):
    """Network inputs spread over a few widths of the paper's centres."""
    return np.random.default_rng(seed).normal(0.0, 2.0, size=(n, 7))


def test_network_matrix_is_the_layer():
    layer = RBFLayer(PAPER_CENTERS, PAPER_WIDTH, np.arange(1.0, 8.0))
    a = _inputs(20)
    H = T.network_matrix(layer, a)
    assert H.shape == (20, len(PAPER_CENTERS))
    for k in range(20):
        np.testing.assert_allclose(H[k], layer.h_direct(a[k]), rtol=1e-12)
        np.testing.assert_allclose(H[k], layer.h(a[k]), rtol=1e-12)


def test_representable_function_gives_mu0_zero():
    """y = W ᵀ h exactly: the fit reproduces it (μ0 ≈ 0 against max|y|)."""
    layer = RBFLayer(PAPER_CENTERS, PAPER_WIDTH)
    H = T.network_matrix(layer, _inputs())
    W = np.random.default_rng(2).normal(size=H.shape[1])
    y = H @ W
    fit = T.fit_ideal_weights(H, y)
    assert fit.ridge == 0.0
    assert fit.mu0 <= 1e-9 * np.abs(y).max()
    np.testing.assert_allclose(H @ fit.W, y, atol=1e-9 * np.abs(y).max())


def test_residual_outside_the_network_is_mu0():
    """y = H W + q with q orthogonal to every column: least squares leaves exactly q, μ0 = max|q|."""
    layer = RBFLayer(PAPER_CENTERS, PAPER_WIDTH)
    H = T.network_matrix(layer, _inputs())
    q = np.random.default_rng(3).normal(size=H.shape[0])
    Q, _ = np.linalg.qr(H)
    q -= Q @ (Q.T @ q)
    y = H @ np.ones(H.shape[1]) + 0.3 * q
    fit = T.fit_ideal_weights(H, y, ridges=[0.0])
    assert fit.mu0 == pytest.approx(0.3 * np.abs(q).max(), rel=1e-6)


def test_a_silent_network_gives_zero_weights():
    """hᵀh ≈ 1e-30 (the literal preset): no weight pays for itself in C, W* = 0 and μ0 = max|y|."""
    H = np.full((50, 9), 1e-15) * np.random.default_rng(4).uniform(size=(50, 9))
    y = np.sin(np.linspace(0.0, 3.0, 50))
    fit = T.fit_ideal_weights(H, y, cost=lambda mu0, phi: mu0 + phi**2)
    assert fit.ridge is None and fit.phi == 0.0 and fit.mu0 == np.abs(y).max()


def test_bound_constant_by_hand():
    # c = min(1/0.5, 4) = 2; C = 1/2 + (4/(2*2)) * 2² + (0.5*3/2) * (1 + 1)² = 0.5 + 4 + 3
    c, C = T.bound_constant(mu0=1.0, d0=1.0, phi=2.0, eps=0.5, eta=4.0, gamma=2.0, a=1.0, f4=3.0)
    assert c == 2.0 and C == pytest.approx(7.5)
    assert T.bound_constant(0, 0, 0, 0.01, 10.0, 1.0, 1.0, 1.0)[0] == 10.0


def test_envelope_solves_the_comparison_equation():
    t = np.linspace(0.0, 5.0, 5001)
    V = T.envelope(t, 5.0, 3.0, 1.5)
    assert V[0] == pytest.approx(5.0) and V[-1] == pytest.approx(0.5, rel=1e-2)
    np.testing.assert_allclose(np.gradient(V, t)[1:-1], (-3.0 * V + 1.5)[1:-1], rtol=1e-4, atol=1e-6)
    assert T.envelope_rate(t, V, 0.5) == pytest.approx(3.0, rel=1e-9)
    assert T.envelope_rate(t, V, 6.0) is None


def test_error_filter_l1_norm():
    """(p + 3)³: impulse response t² e^{-3t}/2 >= 0, so ∫|g| = G(0) = 1/27; an oscillatory one exceeds 1/c1."""
    t = np.linspace(0.0, 1.0, 11)
    _, l1 = T.error_envelope(t, np.zeros(11), (0.0, 0.0, 0.0), (27.0, 27.0, 9.0))
    assert l1 == pytest.approx(1.0 / 27.0, rel=1e-6)
    # (p + 1)(p² + 0.2 p + 25): lightly damped pair, |g| integrates to more than 1/c1 = 1/25
    _, l1 = T.error_envelope(t, np.zeros(11), (0.0, 0.0, 0.0), (25.0, 25.2, 1.2))
    assert l1 > 1.5 / 25.0


def test_bound_holds_without_disturbance():
    """d = 0, engaged run: the premises hold, so V' <= -c V + C along the run, V stays within its
    envelope, and |s|, |e| stay within their bounds; the filter bound with the measured |s| holds too."""
    a, rec = run_analytic(*QUICK, "disturbance.kind=none")
    sc = a.scenario
    th = T.check(rec, sc, a)
    assert th.premises == [] and th.d0 == 0.0 and th.mu0 > 0.0
    # ū is the desired control: s' = -s/ε + f4 (u - ū) along the run (d = 0; central
    # differences on the 1 ms grid, past the first fast transient)
    ctrl = a.controller
    rhs = -rec.s / ctrl.eps + ctrl.surface.f4 * (rec.u - T.desired_control(ctrl, rec.t, rec.x))
    late = rec.t > 0.5
    err = np.abs(np.gradient(rec.s, rec.t) - rhs)[late][:-1]
    assert err.max() <= 1e-3 * np.abs(rhs[late]).max()
    assert th.c == min(1.0 / sc.controller.eps, sc.controller.eta)
    assert th.s_measured <= th.s_bound and th.e_measured <= th.e_bound and th.rate_holds
    f4 = a.controller.surface.f4
    V = rec.s**2 / (2 * f4) + (th.phi - rec.adaptive[:, 0]) ** 2 / (2 * sc.controller.gamma)
    assert V[0] == pytest.approx(th.V0)
    dV = np.gradient(V, rec.t)
    assert np.all(dV[1:-1] <= -th.c * V[1:-1] + th.C)
    # |e| <= free response + |g| * |s| with the measured |s| (this one is tight)
    e0 = a.controller.surface.state(0.0, rec.x[0]).e
    bound, _ = T.error_envelope(rec.t, np.abs(rec.s), e0[:3], a.controller.surface.c)
    assert np.all(np.abs(rec.e) <= bound + 1e-6)
    assert np.max(np.abs(rec.e) / np.maximum(bound, 1e-12)) > 0.5


def test_law_reading_the_network_target_leaves_out_the_eps_term():
    """eps_law = "law": the law applies -s/(ε f4) itself, so the network's target is ū + s/(ε f4), the
    surface identity s' = -s/ε + f4 (u_net - ū_net) holds with u_net = u + s/(ε f4), and the bound
    V' <= -c V + C holds with μ0 measured against that target."""
    a, rec = run_analytic(*QUICK, "disturbance.kind=none", "controller.eps_law=law")
    ctrl, sc = a.controller, a.scenario
    f4 = ctrl.surface.f4
    a_in, _ = run_analytic(*QUICK, "disturbance.kind=none", "sim.t_final=0.01", "sim.t_steady=0.005")
    target = T.desired_control(ctrl, rec.t, rec.x)
    whole = T.desired_control(a_in.controller, rec.t, rec.x)  # same surface and ε, the default reading
    assert np.allclose(target - whole, rec.s / (ctrl.eps * f4), rtol=1e-12, atol=1e-12)
    u_net = rec.u + rec.s / (ctrl.eps * f4)
    rhs = -rec.s / ctrl.eps + f4 * (u_net - target)
    late = rec.t > 0.5
    err = np.abs(np.gradient(rec.s, rec.t) - rhs)[late][:-1]
    assert err.max() <= 1e-3 * np.abs(rhs[late]).max()
    th = T.check(rec, sc, a)
    assert th.premises == [] and th.mu0 > 0.0
    V = rec.s**2 / (2 * f4) + (th.phi - rec.adaptive[:, 0]) ** 2 / (2 * sc.controller.gamma)
    dV = np.gradient(V, rec.t)
    assert np.all(dV[1:-1] <= -th.c * V[1:-1] + th.C)


def test_disturbance_bound_and_premises():
    a, rec = run_analytic(*QUICK, "sim.t_final=3", "sim.t_steady=1", "disturbance.kind=step",
                          "disturbance.amplitude=0.3", "disturbance.on=load")
    th = T.check(rec, a.scenario, a)
    assert th.d0 == pytest.approx(0.3)
    assert th.premises == ["the disturbance acts on the load"]
    assert T.premises(scenario(*QUICK, "plant.torque_limit=2", "plant.backlash=0.01"), rec) == [
        "backlash", "a torque limit"]


def test_not_an_spa_run():
    a, rec = run_analytic("controller.kind=ideal", "sim.t_final=1", "sim.t_steady=0.5")
    assert T.check(rec, a.scenario, a) is None


def test_missing_runs_are_not_measured():
    rows = theorem_claims({}, "spa-mj reproduce --engine analytic")
    assert len(rows) == 3 * len(THEOREM_RUNS)
    assert all(r["holds"] is None and "not run" in r["detail"] and r["id"].startswith("theorem2_") for r in rows)


@pytest.mark.slow
def test_reproduce_summary_carries_the_theorem_rows(tmp_path):
    from spa_mj import cli

    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--no-plots", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    rows = [c for c in summary["claims"] if c.get("id", "").startswith("theorem2")]
    assert sorted(r["id"] for r in rows) == sorted(f"theorem2_{n}_{k}" for n in THEOREM_RUNS
                                                    for k in ("s", "e", "rate"))
    by = {r["name"]: r for r in summary["runs"]}
    for r in rows:
        assert isinstance(r["holds"], bool) and r["runs"] and r["command"].startswith("spa-mj reproduce")
        th = by[r["runs"][0]]["theorem"]
        assert th["premises"] == []
        if not r["id"].endswith("_rate"):
            assert r["holds"] == (r["measured"] <= r["bound"])
            # the premises hold: the bound must hold
            assert r["holds"]
        else:
            assert r["bound"] == th["c"] and r["holds"] == th["rate_holds"]
    report = (out / "report.md").read_text(encoding="utf-8")
    lines = [ln for ln in report.splitlines() if "Theorem 2:" in ln]
    assert len(lines) == len(rows)
    # |s| and |e| are escaped: every row keeps its five cells
    assert all(len(re.findall(r"(?<!\\)\|", ln)) == 6 for ln in lines)
