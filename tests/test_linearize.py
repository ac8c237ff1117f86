"""Linearization cross-checks: three routes, transitionFD, Hurwitz, ideal closed loop (docs/linearize.md).

Every expected value here is derived independently of spa_mj.model.plant: the CMD's
matrices from its energy form (M q'' + Cd q' + K q = F u, K from ½ k (θ1/gr − θ2)²),
its poles from det(M s² + Cd s + K) expanded by hand, the rigid-body velocity
gain from the steady-state torque balance.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from spa_mj import linearize as L
from spa_mj.model.plant import CMDParams, Plant
from spa_mj.scenario import ScenarioError, load_scenario

PAPER = dict(Jd=0.000425, Jl=0.3575, c11=0.004, c12=0.05, gr=4.0, k=8.45)
OTHER = dict(Jd=0.0011, Jl=0.9, c11=0.02, c12=0.3, gr=2.5, k=31.0)


def _sc(*overrides):
    return load_scenario(None, list(overrides))


def _plant_sets(vals):
    return [f"plant.{k}={v!r}" for k, v in vals.items()]


def independent_AB(Jd, Jl, c11, c12, gr, k):
    """A, B in paper order from the energy form, q = (θ2, θ1)."""
    M = np.diag([Jl, Jd])
    Cd = np.diag([c12, c11])
    K = k * np.array([[1.0, -1.0 / gr], [-1.0 / gr, 1.0 / gr**2]])  # Hessian of ½ k (θ1/gr − θ2)²
    F = np.array([[0.0], [1.0]])  # Td acts on θ1
    Minv = np.linalg.inv(M)
    Aqv = np.block([[np.zeros((2, 2)), np.eye(2)], [-Minv @ K, -Minv @ Cd]])  # [q; q']
    Bqv = np.vstack([np.zeros((2, 1)), Minv @ F])
    P = np.zeros((4, 4))  # x = P [θ2, θ1, θ2', θ1']
    P[0, 0] = P[1, 2] = P[2, 1] = P[3, 3] = 1.0
    return P @ Aqv @ P.T, P @ Bqv


def independent_poles(Jd, Jl, c11, c12, gr, k):
    """Roots of det(M s² + Cd s + K) = s · cubic (expanded by hand)."""
    cubic = [
        Jl * Jd,
        Jl * c11 + Jd * c12,
        c11 * c12 + k * Jd + k * Jl / gr**2,
        k * (c11 + c12 / gr**2),
    ]
    return np.concatenate([[0.0], np.roots(cubic)])


def _matched(got, expected):
    return L.match_poles(np.array([complex(*p) for p in got]), np.asarray(expected, dtype=complex))


@pytest.fixture(scope="module")
def paper_doc():
    return L.report(_sc())


@pytest.fixture(scope="module")
def other_doc():
    return L.report(_sc(*_plant_sets(OTHER)))


# ------------------------------------------------------------- round trips


@pytest.mark.parametrize("vals", [PAPER, OTHER], ids=["paper", "other"])
def test_analytic_route_is_the_independent_closed_form(vals):
    A, B = independent_AB(**vals)
    sys_ = L.analytic_system(CMDParams(**vals))
    assert L.rel_entry_error(sys_.A, A) < 1e-14
    assert L.rel_entry_error(sys_.B, B) < 1e-14
    np.testing.assert_array_equal(sys_.C, [[1, 0, 0, 0]])
    np.testing.assert_array_equal(sys_.D, [[0]])


@pytest.mark.parametrize("vals", [PAPER, OTHER], ids=["paper", "other"])
def test_python_control_route_equals_closed_form(vals):
    A, B = independent_AB(**vals)
    sys_ = L.python_control_system(CMDParams(**vals))
    assert L.rel_entry_error(sys_.A, A) < 1e-10
    assert L.rel_entry_error(sys_.B, B) < 1e-10
    np.testing.assert_array_equal(sys_.C, [[1, 0, 0, 0]])


@pytest.mark.parametrize("doc", ["paper_doc", "other_doc"])
def test_report_routes_agree_to_stated_tolerances(doc, request):
    d = request.getfixturevalue(doc)
    vals = {k: d["plant"][k] for k in PAPER}
    A, B = independent_AB(**vals)
    for route, tol in (("analytic", 1e-14), ("python_control", 1e-10), ("mujoco", 1e-8)):
        r = d["routes"][route]
        assert L.rel_entry_error(r["A"], A) < tol, route
        assert L.rel_entry_error(r["B"], B) < tol, route
    assert d["max_rel_error"]["python_control"] < 1e-10
    assert d["max_rel_error"]["mujoco"] < 1e-8
    # the reported error is the one of the documented definition
    an = d["routes"]["analytic"]
    mj = d["routes"]["mujoco"]
    assert d["max_rel_error"]["mujoco"] == pytest.approx(
        max(L.rel_entry_error(mj["A"], an["A"]), L.rel_entry_error(mj["B"], an["B"])), rel=1e-12, abs=1e-300
    )


def test_mujoco_route_native_order_is_mapped():
    """MuJoCo's order is [qpos(drive, load), qvel(drive, load)]; the mapping is a permutation."""
    sys_, info = L.mujoco_system(_sc())
    assert info["native_order"] == ["qpos[drive]", "qpos[load]", "qvel[drive]", "qvel[load]"]
    An = np.array(info["A_native"])
    perm = [1, 3, 0, 2]  # paper x_i = native[perm[i]]
    np.testing.assert_array_equal(np.asarray(sys_.A), An[np.ix_(perm, perm)])
    assert info["actuator_force_max"] == 0.0


def test_other_plant_moves_all_routes_the_same_way(paper_doc, other_doc):
    A_p, _ = independent_AB(**PAPER)
    A_o, B_o = independent_AB(**OTHER)
    expected = independent_poles(**OTHER)
    for route in ("analytic", "python_control", "mujoco"):
        r = other_doc["routes"][route]
        # moved: far from the paper's matrices ...
        assert L.rel_entry_error(r["A"], A_p) > 0.1
        # ... to the other plant's, with its poles
        assert L.rel_entry_error(r["A"], A_o) < 1e-8
        assert _matched(r["poles"], expected) < 1e-8 * np.max(np.abs(expected))
        shift = np.array(r["poles"]) - np.array(paper_doc["routes"][route]["poles"])
        shift_an = np.array(other_doc["routes"]["analytic"]["poles"]) - np.array(paper_doc["routes"]["analytic"]["poles"])
        np.testing.assert_allclose(shift, shift_an, atol=1e-7)


# ------------------------------------------------------------------ poles


def test_paper_poles(paper_doc):
    expected = independent_poles(**PAPER)
    wn0 = math.sqrt(PAPER["k"] * (1 / PAPER["Jl"] + 1 / (PAPER["gr"] ** 2 * PAPER["Jd"])))
    for route in ("analytic", "python_control", "mujoco"):
        r = paper_doc["routes"][route]
        assert _matched(r["poles"], expected) < 1e-9 * np.max(np.abs(expected)), route
        pc = r["pole_classes"]
        assert len(pc["rigid_body"]) == 1 and abs(complex(*pc["rigid_body"][0])) < 1e-9
        assert len(pc["real"]) == 1 and len(pc["torsional"]) == 1
        t = pc["torsional"][0]
        assert t["pole"][0] == pytest.approx(-4.619, abs=5e-3)
        assert t["pole"][1] == pytest.approx(35.261, abs=5e-3)
        # Damping moves the undamped frequency only at second order in ζ
        # (first-order eigenvalue perturbation by a symmetric damping matrix is
        # real): |wn/ω0 − 1| ≤ ζ².
        assert abs(t["wn"] / wn0 - 1.0) <= t["zeta"] ** 2
        assert t["zeta"] == pytest.approx(-t["pole"][0] / t["wn"])
        assert pc["real"][0] == pytest.approx(-0.3133, abs=1e-4)


def test_undamped_torsional_pair_is_exactly_the_formula():
    """With c11 = c12 = 0 the torsional pair is ±j sqrt(k (1/Jl + 1/(gr² Jd))) for every route."""
    # c11 = c12 = 0 is outside the scenario's ranges (damping > 0), so the plant is
    # built directly; the MuJoCo route reads only scenario.plant.model, .sim, .disturbance
    base = _sc(*_plant_sets(OTHER))
    p = CMDParams(**{**OTHER, "c11": 0.0, "c12": 0.0})
    sc = SimpleNamespace(plant=SimpleNamespace(model=Plant(p)), sim=base.sim, disturbance=base.disturbance)
    w0 = math.sqrt(p.k * (1 / p.Jl + 1 / (p.gr**2 * p.Jd)))
    systems = {
        "analytic": L.analytic_system(p),
        "python_control": L.python_control_system(p),
        "mujoco": L.mujoco_system(sc)[0],
    }
    for name, s in systems.items():
        tors = L.classify_poles(s.poles(), zero_tol=1e-7)["torsional"]
        assert len(tors) == 1, name
        assert tors[0]["wn"] == pytest.approx(w0, rel=1e-9), name
        assert abs(tors[0]["pole"][0]) < 1e-7 * w0, name


def test_zeros_and_dc_behaviour(paper_doc, other_doc):
    for d in (paper_doc, other_doc):
        p = d["plant"]
        K = p["gr"] / (p["c11"] * p["gr"] ** 2 + p["c12"])  # steady speed θ2' per N m
        for route in ("analytic", "python_control", "mujoco"):
            r = d["routes"][route]
            assert r["zeros"] == [] and r["transfer_identically_zero"] is False
            assert r["dc"]["integrators"] == 1
            assert r["dc"]["velocity_gain"] == pytest.approx(K, rel=1e-8)


def test_classify_poles_pure():
    pc = L.classify_poles([0.0, -2.0, -1 + 10j, -1 - 10j])
    assert pc["rigid_body"] == [[0.0, 0.0]] and pc["real"] == [-2.0]
    assert pc["time_constants"] == [0.5]
    t = pc["torsional"][0]
    assert t["wn"] == pytest.approx(math.hypot(1, 10)) and t["zeta"] == pytest.approx(1 / math.hypot(1, 10))


def test_rel_entry_error_definition():
    ref = np.array([[0.0, 2.0], [-4.0, 0.0]])
    assert L.rel_entry_error(ref, ref) == 0.0
    # a non-zero entry: relative to itself
    assert L.rel_entry_error(ref + [[0, 0.02], [0, 0]], ref) == pytest.approx(0.01)
    # a zero entry: relative to the largest entry (4)
    assert L.rel_entry_error(ref + [[0.02, 0], [0, 0]], ref) == pytest.approx(0.005)


# ------------------------------------------------------------- transitionFD


def test_transition_fd_against_c2d_at_stated_order(paper_doc):
    tf = paper_doc["transition_fd"]
    assert tf["available"] and tf["expected_order"] == 1
    oc = tf["order_check"]
    h1, h2 = oc["timesteps"]
    assert h1 / h2 == pytest.approx(10.0)
    # O(h): ten times smaller step, ten times smaller relative difference
    assert oc["measured_order_A"] == pytest.approx(1.0, abs=0.05)
    assert oc["measured_order_B"] == pytest.approx(1.0, abs=0.05)
    # not trivially zero: the scheme really differs from zoh at first order
    assert oc["rel_error_A"][1] > 1e-6 and tf["rel_error_A_vs_c2d"] > 1e-6
    # and MuJoCo's step is exactly the semi-implicit Euler map (implicit damping)
    assert tf["rel_error_vs_scheme"]["A"] < 1e-8
    assert tf["rel_error_vs_scheme"]["B"] < 1e-8


def test_semi_implicit_map_is_first_order_against_expm():
    from scipy.linalg import expm

    A, B = independent_AB(**PAPER)
    errs = []
    for h in (1e-4, 1e-5):
        Ad, _ = L.semi_implicit_map(A, B, h)
        E = expm(A * h)
        errs.append(np.max(np.abs(Ad - E)) / np.max(np.abs(E - np.eye(4))))
    assert math.log10(errs[0] / errs[1]) == pytest.approx(1.0, abs=0.05)


def test_transition_fd_refuses_rk4():
    tf = L.mujoco_transition(_sc("sim.integrator=RK4", "sim.engine=mujoco"))
    assert tf["available"] is False and "RK4" in tf["reason"]


# ------------------------------------------------------------------ Hurwitz


def test_paper_gains_triple_root(paper_doc):
    hz = paper_doc["hurwitz"]
    assert hz["c"] == [27.0, 27.0, 9.0] and hz["is_hurwitz"] and hz["roots_agree"]
    np.testing.assert_allclose(np.array(hz["roots"]), [[-3.0, 0.0]] * 3, atol=1e-12)
    # the unrefined eigenvalues of a triple root are only good to ~ 3 eps^(1/3)
    assert _matched(hz["roots_raw"], [-3, -3, -3]) < 3 * 3 * np.finfo(float).eps ** (1 / 3)


def test_hurwitz_roots_match_polynomial_and_routh_randomized():
    rng = np.random.default_rng(4)
    for _ in range(200):
        c = rng.uniform(-5, 30, size=3)
        hz = L.hurwitz_check(c)
        c1, c2, c3 = c
        r = np.roots([1.0, c3, c2, c1])
        assert _matched(hz["roots"], r) < 1e-6 * max(1, np.max(np.abs(r)))
        assert hz["is_hurwitz"] == bool(np.all(r.real < 0))
        assert hz["roots_agree"]


@pytest.mark.parametrize(
    "c, word", [((27, 1, 1), "c3*c2 > c1"), ((-27, 27, 9), "c1 > 0"), ((27, 27, -9), "c3 > 0")]
)
def test_non_hurwitz_refused_with_routh_reason(c, word, tmp_path):
    hz = L.hurwitz_check(c)
    assert not hz["is_hurwitz"] and word in hz["reason"]
    assert any(r["condition"] == word and not r["ok"] for r in hz["routh"])
    with pytest.raises(ScenarioError, match="Routh"):
        load_scenario(None, [f"controller.c={list(c)}"])
    f = tmp_path / "bad.toml"
    f.write_text(f"[controller]\nc = {list(c)}\n")
    with pytest.raises(ScenarioError, match=word.replace("*", r"\*")):
        load_scenario(f)


# -------------------------------------------------------------- closed loop


@pytest.mark.parametrize("eps", [0.1, 0.01])
@pytest.mark.parametrize(
    "c, roots",
    [((27.0, 27.0, 9.0), (-3, -3, -3)), ((6.0, 11.0, 6.0), (-1, -2, -3))],  # (λ+3)³; (λ+1)(λ+2)(λ+3)
    ids=["paper", "distinct"],
)
def test_closed_loop_ideal_poles(eps, c, roots):
    sc = _sc(f"controller.eps={eps}", f"controller.c={list(c)}")
    cl = L.closed_loop_ideal(sc)
    c1, c2, c3 = c
    np.testing.assert_allclose(np.poly(roots), [1, c3, c2, c1])  # the exact factorisation
    expected_poly = np.polymul([1, c3, c2, c1], [1, 1 / eps])
    np.testing.assert_allclose(cl["charpoly"], expected_poly, rtol=1e-9)
    expected = np.array(list(roots) + [-1 / eps], dtype=complex)
    assert _matched(cl["poles"], expected) < 1e-6
    # the raw eigenvalues, with the triple root's cube-root sensitivity
    assert _matched(cl["poles_raw"], expected) < 1e-3
    assert cl["nominal_equals_plant"] is True


def test_closed_loop_mismatch_is_flagged():
    sc = _sc("nominal.k=9.0")
    cl = L.closed_loop_ideal(sc)
    assert cl["nominal_equals_plant"] is False
    assert cl["max_rel_charpoly_error"] > 1e-3
    assert any("nominal" in c for c in L.caveats(sc))


# --------------------------------------------------------------- caveats


def test_backlash_caveat_and_uncoupled_linearization():
    d = L.report(_sc("plant.backlash=0.01"))
    assert any("dead band" in c for c in d["caveats"])
    for route in ("python_control", "mujoco"):
        A = np.array(d["routes"][route]["A"])
        # inside the band the spring has no slope: no k-terms
        assert A[1, 0] == A[1, 2] == A[3, 0] == A[3, 2] == 0.0
        assert d["routes"][route]["transfer_identically_zero"] is True
    assert d["routes"]["analytic"]["transfer_identically_zero"] is False


def test_friction_caveat_stick_regime():
    d = L.report(_sc("plant.drive_friction=0.01", "sim.engine=mujoco"))
    assert any("stick regime" in c for c in d["caveats"])
    assert L.report(_sc())["caveats"] == []


# --------------------------------------------------------- document, main


def test_report_json_minimum_keys(paper_doc):
    d = json.loads(json.dumps(paper_doc, allow_nan=False))
    assert d["operating_point"] == {"x": [0.0, 0.0, 0.0, 0.0], "u": 0.0}
    for route in ("analytic", "python_control", "mujoco"):
        r = d["routes"][route]
        assert np.shape(r["A"]) == (4, 4) and np.shape(r["B"]) == (4, 1) and np.shape(r["poles"]) == (4, 2)
    assert set(d["max_rel_error"]) == {"python_control", "mujoco"}
    assert set(d["hurwitz"]) >= {"c", "roots", "is_hurwitz"}
    assert d["closed_loop_ideal"]["eps"] == 0.1 and np.shape(d["closed_loop_ideal"]["poles"]) == (4, 2)


def test_main_writes_json_and_bode(tmp_path, capsys):
    out = tmp_path / "lin"
    assert L.main(_sc(), as_json=True, out=out) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == ["bode.png", "linearize.json", "manifest.json"]
    assert json.loads((out / "linearize.json").read_text(encoding="utf-8"))["hurwitz"] == doc["hurwitz"]
    png = (out / "bode.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", png[16:24])
    assert w > 300 and h > 300
    assert L.main(_sc(), as_json=False, out=None) == 0
    text = capsys.readouterr().out
    for word in ("analytic", "python_control", "mujoco", "Routh", "torsional", "transitionFD", "closed loop"):
        assert word in text


# -------------------------------------------------------------- CLI (subprocess)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "spa_mj.cli", "linearize", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_cli_json_only_stdout():
    r = _cli("--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["max_rel_error"]["mujoco"] < 1e-8


@pytest.mark.slow  # a subprocess each; the same refusal in process: test_cli.py, test_linearize.py above
@pytest.mark.parametrize("how", ["set", "file"])
def test_cli_refuses_non_hurwitz(how, tmp_path):
    if how == "set":
        r = _cli("--set", "controller.c=[27,1,1]")
        word = "c3*c2 > c1"
    else:
        f = tmp_path / "neg.toml"
        f.write_text("[controller]\nc = [-27.0, -27.0, -9.0]\n", encoding="utf-8")
        r = _cli(str(f))
        word = "c1 > 0"
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "Routh" in err[0] and word in err[0]
    assert r.stdout == ""


# ------------------------------------------------- the report object, its files


DOCS = Path(__file__).resolve().parents[1] / "docs" / "linearize.md"


@pytest.fixture(scope="module")
def paper_rep():
    return L.build_report(_sc())


def test_report_object_json_round_trip_and_text(paper_rep):
    doc = paper_rep.to_json()
    text = json.dumps(doc, allow_nan=False)  # strict JSON: no NaN or inf literals
    back = json.loads(text)
    assert back == doc
    # the text is a function of the document alone: the same from a reloaded linearize.json
    assert L.format_report(back) == paper_rep.to_text()
    assert doc == L.report(_sc())  # deterministic
    # every route's max_rel_error is printed, in route order, on the "max rel error" row
    row = next(line for line in paper_rep.to_text().splitlines() if line.startswith("max rel error"))
    cells = row[len("max rel error"):].split()
    assert cells == ["(reference)"] + [f"{doc['routes'][r]['max_rel_error']:.2e}" for r in ("python_control", "mujoco")]
    assert paper_rep.max_rel_error == doc["max_rel_error"]
    # the systems are the ones reported
    assert list(paper_rep.systems) == list(L.ROUTES)
    for name, sys_ in paper_rep.systems.items():
        np.testing.assert_array_equal(np.asarray(sys_.A), doc["routes"][name]["A"])
        np.testing.assert_array_equal(np.asarray(sys_.B), doc["routes"][name]["B"])
    cl = doc["closed_loop_ideal"]
    assert f"eps = {cl['eps']:g} s (from {cl['eps_source']})" in paper_rep.to_text()


def test_non_finite_values_are_strict_json():
    """An integrator's static gain is inf: written as the string "inf", never as a bare Infinity."""
    rep = L.build_report(_sc())
    dc = rep.to_json()["routes"]["analytic"]["dc"]
    assert dc["static_gain"] == "inf"
    assert L.numerics.jsonable({"a": [math.nan, -math.inf, np.float64(2.0), np.bool_(True)]}) == {"a": [None, "-inf", 2.0, True]}


def _keys(o, out):
    """Every dict key anywhere in ``o``."""
    if isinstance(o, dict):
        for k, v in o.items():
            out.add(k)
            _keys(v, out)
    elif isinstance(o, list):
        for v in o:
            _keys(v, out)
    return out


def test_docs_mention_every_key(paper_rep, tmp_path):
    docs = DOCS.read_text(encoding="utf-8")
    rep = dataclasses.replace(paper_rep, figure=str(tmp_path / "bode.png"))
    doc = rep.to_json()
    failed = L.Route("mujoco", "m", None, error="RuntimeError: x").to_json()
    rk4 = L.transition_check(_sc("sim.integrator=RK4", "sim.engine=mujoco"))
    top = set(doc)
    per_route = set().union(*(set(r) for r in doc["routes"].values()), failed)
    nested = _keys([doc, failed, rk4], set())
    assert {"routes", "transition_fd", "figure", "caveats"} <= top and {"A_native", "available", "error"} <= per_route
    for group in (top, per_route, nested):
        missing = sorted(k for k in group if f"`{k}`" not in docs)
        assert not missing, f"keys not described in docs/linearize.md: {missing}"


@pytest.mark.slow
def test_main_writes_a_linearize_results_folder(tmp_path, capsys):
    from spa_mj.run.results import read_manifest

    out = tmp_path / "lin"
    assert L.main(_sc(), as_json=False, out=out) == 0
    text = capsys.readouterr().out
    man = read_manifest(out)
    assert man["kind"] == "linearize" and man["files"] == ["bode.png", "linearize.json"]
    doc = json.loads((out / "linearize.json").read_text(encoding="utf-8"))
    assert doc["figure"] == str(out / "bode.png") and f"Bode figure: {out / 'bode.png'}" in text
    # an earlier linearize output is replaced; nothing temporary is left beside it
    assert L.main(_sc("plant.k=9.0"), as_json=True, out=out) == 0
    assert json.loads((out / "linearize.json").read_text(encoding="utf-8"))["plant"]["k"] == 9.0
    assert sorted(p.name for p in tmp_path.iterdir() if not p.name.endswith("spa-mj-lock")) == ["lin"]


@pytest.mark.parametrize("what", ["user folder", "regular file"])
def test_main_refuses_out_before_anything_runs(what, tmp_path, monkeypatch):
    from spa_mj.linearize import command
    from spa_mj.run.results import OutFolderError

    def ran(*a, **k):
        raise AssertionError("the report was computed before --out was checked")

    monkeypatch.setattr(command, "build_report", ran)
    out = tmp_path / "out"
    if what == "user folder":
        out.mkdir()
        (out / "thesis.tex").write_text("mine", encoding="utf-8")
    else:
        out.write_text("mine", encoding="utf-8")
    with pytest.raises(OutFolderError):
        L.main(_sc(), out=out)
    kept = out / "thesis.tex" if what == "user folder" else out
    assert kept.read_text(encoding="utf-8") == "mine"


# ------------------------------------------- linearize runs no engine, any kind


def test_linearize_never_asks_for_engine_support(monkeypatch, capsys):
    """Engine capability checks (analytic + friction, ...) are not linearize's business."""
    import spa_mj.engines

    def refuse(*a, **k):
        raise AssertionError("linearize called spa_mj.engines.check_supported")

    monkeypatch.setattr(spa_mj.engines, "check_supported", refuse, raising=False)
    assert L.main(_sc("plant.drive_friction=0.01", "sim.engine=mujoco"), as_json=True) == 0
    assert any("Coulomb friction" in c for c in json.loads(capsys.readouterr().out)["caveats"])


@pytest.mark.slow
def test_cli_linearize_accepts_friction_on_the_default_engine():
    r = _cli("--set", "plant.drive_friction=0.01")
    assert r.returncode == 0, r.stderr
    assert "CAVEAT: Coulomb friction (drive 0.01 N m" in r.stdout and "stick regime" in r.stdout


def test_mujoco_route_refuses_installed_callbacks():
    import mujoco

    from spa_mj.engines.mujoco.callbacks import HOOKS

    for name in HOOKS:
        get, put = getattr(mujoco, f"get_mjcb_{name}"), getattr(mujoco, f"set_mjcb_{name}")
        before = get()
        put(lambda *a: None)
        try:
            with pytest.raises(RuntimeError, match=f"mjcb_{name}"):
                L.mujoco_system(_sc())
            rep = L.build_report(_sc())
            assert not rep.routes["mujoco"].available and f"mjcb_{name}" in rep.routes["mujoco"].error
            assert "transition_fd" not in rep.to_json() and rep.to_json()["max_rel_error"]["mujoco"] is None
        finally:
            put(before)


@pytest.mark.parametrize("section, eps, source", [
    ('controller={kind="ideal", eps=0.05}', 0.05, "controller.eps, kind 'ideal'"),
    ('controller={kind="lqr"}', None, "the ideal controller's default: kind 'lqr' has no eps"),
    ('controller={kind="pid"}', None, "the ideal controller's default: kind 'pid' has no eps"),
])
def test_closed_loop_eps_per_controller_kind(section, eps, source):
    from spa_mj.controllers.ideal import IdealConfig

    sc = _sc(section)
    e = IdealConfig().eps if eps is None else eps
    cl = L.closed_loop_ideal(sc)
    assert cl["eps"] == e and cl["eps_source"] == source
    c1, c2, c3 = sc.controller.c
    np.testing.assert_allclose(cl["charpoly"], np.polymul([1, c3, c2, c1], [1, 1 / e]), rtol=1e-9)
