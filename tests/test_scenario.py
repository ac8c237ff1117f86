"""Scenario schema: round trips, kinds, ranges, limits and hostile files (no engine runs)."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from spa_mj.controllers import CONTROLLERS
from spa_mj.scenario import (
    LIMITS,
    SECTIONS,
    Scenario,
    ScenarioError,
    SimConfig,
    apply_overrides,
    load_scenario,
    parse_override,
    scenario_from_dict,
    to_toml,
)
from spa_mj import docgen
from spa_mj.scenario.docs import markdown
from spa_mj.infra.schema import Boolean, Choice, Either, Integer, ListOf, Real, is_subsection, keys_of
from spa_mj.model.signals import DISTURBANCES
from spa_mj.infra.tomlfile import MAX_BYTES, MAX_DEPTH, read_toml

DOCS = os.path.join(os.path.dirname(__file__), "..", "docs", "scenario.md")


def refused(*overrides, path=None) -> str:
    """The one-line message of a refused scenario."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, list(overrides))
    msg = str(info.value)
    assert "\n" not in msg, msg
    return msg


# ------------------------------------------------------------ random valid scenarios


def _draw(check, rng):
    """A random value the check accepts (kept in a numerically tame part of its range)."""
    if isinstance(check, Real):
        lo, hi = check.lo, check.hi
        if lo >= 0.0 and hi > 10 * max(lo, 1e-12):
            a, b = max(lo, 1e-3, 1e-12), min(hi, 1e3)
            return float(np.exp(rng.uniform(np.log(a), np.log(b)))) if b > a else float(hi) * 0.5
        return float(rng.uniform(max(lo, -100.0), min(hi, 100.0)))
    if isinstance(check, Integer):
        return int(rng.integers(check.lo, min(check.hi, 2**62)))
    if isinstance(check, Choice):
        return str(rng.choice(check.allowed))
    if isinstance(check, Boolean):
        return bool(rng.integers(2))
    if isinstance(check, ListOf):
        n = check.n if check.n is not None else int(rng.integers(1, 12))
        return [_draw(check.elem, rng) for _ in range(n)]
    if isinstance(check, Either):
        return _draw(check.options[int(rng.integers(len(check.options)))][1], rng)
    raise AssertionError(f"no sampler for {check!r}")


def _section_values(cls, rng, p_key=0.6) -> dict:
    out = {}
    for f in keys_of(cls):
        if f.name == "kind" or rng.random() > p_key:
            continue
        out[f.name] = _section_values(f.metadata["section"], rng) if is_subsection(f) else _draw(f.metadata["check"], rng)
    return out


def random_raw(rng) -> dict:
    """A random valid scenario in the file layout: random keys, then the rules between keys made true."""
    raw = {}
    for name, f in SECTIONS.items():
        meta = f.metadata
        if "table" in meta:
            raw[name] = _section_values(meta["table"], rng)
        elif "nominal" in meta:
            raw[name] = {k: v for k, v in _section_values(meta["nominal"], rng).items() if k in
                         ("Jd", "Jl", "c11", "c12", "gr", "k")}
        else:
            kind = str(rng.choice(meta["registry"].kinds()))
            raw[name] = {"kind": kind, **_section_values(meta["registry"].get(kind).config, rng)}
    # rules between keys: Hurwitz c from three stable roots
    roots = -np.exp(rng.uniform(np.log(0.5), np.log(20.0), size=3))
    r1, r2, r3 = roots
    raw["controller"]["c"] = [float(-r1 * r2 * r3), float(r1 * r2 + r1 * r3 + r2 * r3), float(-(r1 + r2 + r3))]
    rbf = raw["controller"].get("rbf", {})
    if isinstance(rbf.get("width"), list):
        rbf["width"] = rbf["width"][:1] * len(rbf.get("centers", [0] * 9))
    if raw["controller"]["kind"] == "lqr":
        q = raw["controller"].setdefault("lqr_q", [1.0, 0.0, 0.0, 0.0])
        q[0] = 1.0 + q[0]  # a weight on the load angle: the LQR gain exists
    sim = raw["sim"]
    n = int(rng.integers(1, 2000))
    sim["record_dt"] = float(rng.choice([1e-3, 2e-3, 5e-3, 0.01, 0.05]))
    sim["t_final"] = n * sim["record_dt"]
    sim["t_steady"] = float(rng.uniform(0, sim["t_final"]) * 0.99)
    for sec in ("reference", "disturbance"):
        if "frequency" in raw[sec]:
            raw[sec]["frequency"] = float(rng.uniform(0, 50.0))
    if "dt" in raw["disturbance"]:
        raw["disturbance"]["dt"] = float(rng.uniform(1e-3, 1.0))
    if raw["controller"].get("estimator") == "observer":
        # an observer on a random nominal model with random poles or noise intensities need not
        # exist (its own rules: tests/test_observer.py); the keys are still drawn and round-trip
        raw["controller"]["estimator"] = "state"
    sensor = raw["sensor"]
    if sim.get("control_mode") != "sampled":  # delay and differenced velocities need sampled control
        sensor.pop("delay", None)
        sensor.pop("velocity", None)
    if sensor.get("velocity") == "difference" and isinstance(sensor.get("noise_std"), list):
        sensor["noise_std"][1] = sensor["noise_std"][3] = 0.0
    return raw


@pytest.mark.slow
def test_random_scenarios_round_trip(tmp_path):
    rng = np.random.default_rng(20240607)
    kinds_seen = set()
    for i in range(200):
        raw = random_raw(rng)
        sc = scenario_from_dict(raw, f"random-{i}")
        kinds_seen.add((sc.controller.kind, sc.disturbance.kind))
        # the values asked for are the values held
        for sec, body in raw.items():
            for k, v in body.items():
                if isinstance(v, dict):
                    continue
                held = getattr(getattr(sc, sec), k)
                assert (list(held) if isinstance(held, tuple) else held) == v, (sec, k)
        f = tmp_path / f"s{i}.toml"
        f.write_text(to_toml(sc), encoding="utf-8")
        again = load_scenario(f)
        assert again == sc and again.source == str(f)
        assert scenario_from_dict(sc.to_dict(), "dict") == sc
        assert to_toml(again).splitlines()[1:] == to_toml(sc).splitlines()[1:]
    assert len({c for c, _ in kinds_seen}) == len(CONTROLLERS.kinds())
    assert len({d for _, d in kinds_seen}) == len(DISTURBANCES.kinds())


def test_defaults_are_the_paper():
    sc = load_scenario(None)
    assert sc == Scenario()
    assert (sc.controller.kind, sc.controller.c, sc.controller.eps) == ("spa", (27.0, 27.0, 9.0), 0.1)
    assert (sc.disturbance.kind, sc.disturbance.amplitude, sc.disturbance.frequency) == ("sine", 1.0, 1.0)
    assert sc.controller.rbf.centers == tuple(np.round(np.arange(-0.2, 0.2001, 0.05), 10))


# ------------------------------------------------------------------------- kinds


@pytest.mark.parametrize("section,registry", [("controller", CONTROLLERS), ("disturbance", DISTURBANCES)])
def test_every_kind_takes_its_own_keys_and_refuses_the_others(section, registry):
    all_keys = {f.name for k in registry.kinds() for f in keys_of(registry.get(k).config)}
    rng = np.random.default_rng(7)
    for kind in registry.kinds():
        cls = registry.get(kind).config
        own = {f.name: f for f in keys_of(cls)}
        for name, f in own.items():
            if name in ("kind", "c") or is_subsection(f):
                continue
            value = _draw(f.metadata["check"], rng)
            sc = load_scenario(None, [(f"{section}", {"kind": kind, name: value})])
            held = getattr(getattr(sc, section), name)
            assert (list(held) if isinstance(held, tuple) else held) == value
        for name in sorted(all_keys - set(own)):
            msg = refused((section, {"kind": kind, name: 1}))
            assert f"unknown key '{section}.{name}' for {section}.kind = '{kind}'" in msg, msg


def test_rbf_table_belongs_to_the_network_kinds_only():
    for kind in ("ideal", "lqr", "pid"):
        msg = refused(f"controller.kind={kind}", "controller.rbf.width=3")
        assert "unknown key 'controller.rbf.width'" in msg and f"'{kind}'" in msg
        assert "'controller.rbf'" in refused(f"controller={{kind = '{kind}', rbf = {{}}}}")
    for kind in ("spa", "full_rbf"):
        assert load_scenario(None, [f"controller.kind={kind}", "controller.rbf.width=3"]).controller.rbf.width == 3.0


def test_phi0_is_foreign_to_full_rbf_and_kp_to_spa():
    msg = refused("controller.kind=full_rbf", "controller.phi0=1")
    assert "controller.phi0" in msg and "'full_rbf'" in msg and "belongs to kind 'spa'" in msg
    msg = refused("controller.kp=1")
    assert "controller.kp" in msg and "'spa'" in msg and "belongs to kind 'pid'" in msg
    msg = refused("disturbance.seed=3")
    assert "disturbance.seed" in msg and "'sine'" in msg and "belongs to kind 'noise'" in msg


def test_whole_section_override_replaces_the_table(tmp_path):
    f = tmp_path / "spa.toml"
    f.write_text('[controller]\nkind = "spa"\neps = 0.05\n[controller.rbf]\ninput_scale = "auto"\n', encoding="utf-8")
    # changing the kind alone keeps the file's spa keys, which lqr does not have
    msg = refused("controller.kind=lqr", path=f)
    assert str(f) in msg and "controller.eps" in msg and "'lqr'" in msg and "replaces the whole section" in msg
    sc = load_scenario(f, ['controller={kind = "lqr", lqr_r = 2.0}'])
    assert type(sc.controller).__name__ == "LQRConfig" and sc.controller.lqr_r == 2.0
    assert sc.controller == CONTROLLERS.config("lqr", lqr_r=2.0)
    assert load_scenario(f, ["controller={}"]).controller == load_scenario(None).controller
    sc = load_scenario(f, ["controller.rbf={}"])
    assert sc.controller.eps == 0.05 and sc.controller.rbf.input_scale == "literal"
    nested = load_scenario(None, [("controller", {"kind": "full_rbf", "rbf": {"width": [2.0] * 9}})])
    assert nested.controller.rbf.width == (2.0,) * 9
    assert apply_overrides({"controller": {"eps": 1.0}}, ['controller={kind = "pid", kp = 3}']) == {
        "controller": {"kind": "pid", "kp": 3}
    }


def test_section_configs_check_their_fields_in_python_too():
    with pytest.raises(ScenarioError, match=r"sim.t_final must be > 0, got -1"):
        SimConfig(t_final=-1)
    with pytest.raises(ScenarioError, match="build the config of that kind"):
        CONTROLLERS.get("spa").config(kind="lqr")
    assert SimConfig(x0=[1, 2, 3, 4]).x0 == (1.0, 2.0, 3.0, 4.0)


def test_engine_capabilities_are_not_scenario_rules():
    """Friction and sampled control on the analytic engine are valid scenarios (the engine decides)."""
    sc = load_scenario(None, ["plant.drive_friction=0.1", "sim.control_mode=sampled", "sim.timestep=3e-4"])
    assert sc.plant.model.has_friction and sc.sim.engine == "analytic"


# ------------------------------------------------------------------ bad values


@pytest.mark.parametrize("override,key,word", [
    ("plant.k=1" + "0" * 400, "plant.k", "finite number"),
    ("sim.x0=[0, 1" + "0" * 400 + ", 0, 0]", "sim.x0", "entry 1"),
    ("controller.eps=inf", "controller.eps", "finite"),
    ("controller.eps=nan", "controller.eps", "finite"),
    ("plant.Jd=1e-308", "plant.Jd", "[1e-09, 1e+09]"),
    ("plant.gr=1e308", "plant.gr", "[1e-09, 1e+09]"),
    ("nominal.gr=1e-308", "nominal.gr", "[1e-09, 1e+09]"),
    ("plant.c11=0", "plant.c11", "> 0"),
    ("controller.a=1e-308", "controller.a", "[1e-06, 1e+06]"),
    ("controller.a=1e308", "controller.a", "[1e-06, 1e+06]"),
    ("controller.eps=1e-300", "controller.eps", "[1e-06, 1e+06]"),
    ("controller.gamma=1e300", "controller.gamma", "[1e-09, 1e+09]"),
    ("controller.c=[1e300, 27, 9]", "controller.c", "entry 0"),
    ("controller.rbf.centers=[1e300]", "controller.rbf.centers", "entry 0"),
    ("controller.rbf.width=1e-300", "controller.rbf.width", "[1e-06, 1e+06]"),
    ("controller.rbf.input_scale=[1, 1, 1, 1, 1, 1, 0]", "controller.rbf.input_scale", "> 0"),
    ("sim.t_final=1e308", "sim.t_final", "(0, 100000]"),
    ("sim.divergence_bound=0", "sim.divergence_bound", "> 0"),
    ("sim.atol=1", "sim.atol", "(0, 1)"),
    ("reference.frequency=-1", "reference.frequency", ">= 0"),
    ("reference.amplitude=1e301", "reference.amplitude", "[-1e+300, 1e+300]"),
    ("sim.engine=true", "sim.engine", "one of"),
    ("sim.x0=[0, 0, 0, true]", "sim.x0", "number"),
])
def test_out_of_range_values_are_refused_naming_the_key(override, key, word):
    msg = refused(override)
    assert msg.startswith(f"--set {key}:") and key in msg and word in msg, msg
    assert len(msg) < 400


def test_rbf_node_count_is_bounded():
    n = LIMITS["rbf_nodes"]
    assert len(load_scenario(None, [("controller.rbf.centers", [0.0] * n)]).controller.rbf.centers) == n
    assert "1 to 1000 entries" in refused(("controller.rbf.centers", [0.0] * (n + 1)))


def test_seeds_are_non_negative_int64():
    noise = ["disturbance.kind=noise"]
    assert load_scenario(None, noise + [f"disturbance.seed={2**63 - 1}"]).disturbance.seed == 2**63 - 1
    for bad in (-1, 2**63):
        assert "disturbance.seed must be an integer in [0, 9223372036854775807]" in refused(*noise, f"disturbance.seed={bad}")
    assert "integer" in refused(*noise, "disturbance.seed=1.5")


def test_huge_integers_in_a_file(tmp_path):
    f = tmp_path / "big.toml"
    f.write_text("[plant]\nk = 1" + "0" * 400 + "\n", encoding="utf-8")
    msg = refused(path=f)
    assert str(f) in msg and "plant.k must be a finite number" in msg and "401 digits" in msg
    digits = sys.get_int_max_str_digits()
    f.write_text("[plant]\nk = 1" + "0" * digits + "\n", encoding="utf-8")
    msg = refused(path=f)
    assert str(f) in msg and f"more than {digits} digits" in msg
    assert "digit limit" in refused("plant.k=1" + "0" * digits)


# ------------------------------------------------------------------- work limits


def test_work_limits_are_checked_before_anything_runs():
    # record points: exactly at the limit passes, just over is refused
    n = LIMITS["record_points"]
    ok = load_scenario(None, ["sim.t_final=2", "sim.t_steady=1", f"sim.record_dt={2 / n!r}"])
    assert ok.sim.t_final / ok.sim.record_dt == pytest.approx(n)
    msg = refused("sim.t_final=2", "sim.t_steady=1", f"sim.record_dt={2 / (2 * n)!r}")
    assert "sim.record_dt" in msg and "record points" in msg and "record_points" in msg
    assert "sim.record_dt" in refused("sim.record_dt=1e-12")
    # noise samples
    msg = refused("disturbance.kind=noise", "disturbance.dt=1e-9")
    assert "disturbance.dt" in msg and "noise samples" in msg
    # periods of the reference and the disturbance: an analytic run at 1e6 rad/s would never end
    cycles = LIMITS["cycles"]
    w_max = cycles * 2 * math.pi / 20.0
    assert load_scenario(None, [f"reference.frequency={w_max * 0.999!r}"]).reference.frequency > 3000
    assert "reference.frequency" in refused(f"reference.frequency={w_max * 1.001!r}")
    assert "disturbance.frequency" in refused("disturbance.frequency=1e6")
    # MuJoCo steps: only for the MuJoCo engine, asked of the engine after assembly (the run pipeline)
    from spa_mj.run.pipeline import validate

    validate(load_scenario(None, ["sim.timestep=1e-9"]))
    with pytest.raises(ScenarioError) as info:
        validate(load_scenario(None, ["sim.engine=mujoco", "sim.timestep=1e-9", "sim.t_final=100", "sim.t_steady=1"]))
    msg = str(info.value)
    assert "sim.timestep" in msg and "MuJoCo steps" in msg and "\n" not in msg
    assert "sim.t_final" in refused("sim.t_final=1e6")


# ------------------------------------------------------------------ hostile files


def test_file_edges(tmp_path):
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf[sim]\nt_final = 5.0\nt_steady = 1.0\n")
    assert load_scenario(bom).sim.t_final == 5.0
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'[sim]\nengine = "caf\xe9"\n')
    assert "not UTF-8" in refused(path=latin)
    assert "is a directory" in refused(path=tmp_path)
    assert "no such scenario file" in refused(path=tmp_path / "missing.toml")
    assert "not a regular file" in refused(path="/dev/zero")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert "not a regular file" in refused(path=fifo)  # and does not block
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * MAX_BYTES)
    assert load_scenario(big) == Scenario()  # exactly the cap: a valid, empty scenario
    big.write_bytes(b"#" * (MAX_BYTES + 1))
    assert f"larger than {MAX_BYTES} bytes" in refused(path=big)
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\n", encoding="utf-8")
    assert "not valid TOML" in refused(path=bad)


@pytest.mark.parametrize("levels", [MAX_DEPTH, 200, 100_000])
def test_deep_nesting_is_refused(tmp_path, levels):
    f = tmp_path / "deep.toml"
    f.write_text("[sim]\nx0 = " + "[" * levels + "]" * levels + "\n", encoding="utf-8")
    msg = refused(path=f)
    assert str(f) in msg and f"nested deeper than {MAX_DEPTH}" in msg
    with pytest.raises(ScenarioError, match="nested deeper than"):
        read_toml(f, "scenario file")
    assert "nested deeper than" in refused("sim.x0=" + "[" * levels + "]" * levels)


def test_nesting_below_the_cap_reads():
    key, value = parse_override("sim.x0=" + "[" * 5 + "]" * 5)
    assert key == "sim.x0" and value == [[[[[]]]]]
    assert "entry 0" in refused("sim.x0=[[1], 2, 3, 4]")


def test_parse_override_forms():
    assert parse_override("sim.engine=mujoco") == ("sim.engine", "mujoco")
    assert parse_override(" sim.t_final = 5 ") == ("sim.t_final", 5)
    assert parse_override('controller={kind = "lqr"}') == ("controller", {"kind": "lqr"})
    for bad, word in [("novalue", "KEY=VALUE"), ("=5", "dotted KEY"), ("sim..x=1", "dotted KEY"),
                      ("sim.t_final=5\n[plant]", "one line")]:
        with pytest.raises(ScenarioError, match=word):
            parse_override(bad)
    assert "unknown key 'bogus.x'" in refused("bogus.x=1")
    assert "sim must be a table" in refused("sim=5")
    assert "controller.rbf must be a table" in refused("controller.rbf=5")
    assert "single value" in refused("sim.x0.a=1")


def test_messages_name_where_the_value_came_from(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[controller]\neps = 0\n", encoding="utf-8")
    assert refused(path=f).startswith(f"{f}: controller.eps")
    f.write_text("[sim]\nt_final = 5.0\n", encoding="utf-8")
    assert refused("sim.t_steady=6", path=f).startswith("--set sim.t_steady: sim.t_steady = 6 must be < sim.t_final = 5")
    assert refused(path=f).startswith(f"{f}: sim.t_steady = 10 must be < sim.t_final")


# -------------------------------------------------------------------------- docs


def test_docs_scenario_md_is_generated_from_the_fields():
    """Every generated doc (spa_mj.docgen, docs/scenario.md among them) is in sync."""
    root = Path(DOCS).resolve().parents[1]
    gen = docgen.GENERATORS["scenario"]
    assert (gen.path, gen.section) == ("docs/scenario.md", False) and gen.text() == markdown()
    assert docgen.out_of_date(root) == [], "regenerate: spa-mj docs"
    with open(DOCS, encoding="utf-8") as fh:
        on_disk = fh.read()
    for name, f in SECTIONS.items():
        assert f"## [{name}]" in on_disk
    for registry in (CONTROLLERS, DISTURBANCES):
        for kind in registry.kinds():
            assert f'### `kind = "{kind}"`' in on_disk
            for g in keys_of(registry.get(kind).config):
                assert f"| `{g.name}` |" in on_disk
    for name in LIMITS:
        assert f"| `{name}` |" in on_disk
