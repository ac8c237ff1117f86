"""Validation files without running pytest inside pytest: conditions, the metric names, the file checks.

The conditions are parsed strictly (no eval) and judged as the docs say; the
metric names a condition may use are exactly the keys real runs write; a bad
file is one line naming the file, the case and the key.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from spa_mj.validation.conditions import (RUN_METRICS, ValidationError, check_run_path, check_study_path,
                                          parse_condition, study_counts)
from spa_mj.validation.evaluate import _within, rel_difference
from spa_mj.validation.spec import load_file, units

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("text, value, holds", [
    ("<= 0.02", 0.02, True), ("<= 0.02", 0.0200001, False), ("< 0.02", 0.02, False), ("< 500", 499.9, True),
    (">= 10", 10.0, True), ("> 10", 10.0, False), ("== 3", 3, True), ("!= 3", 3.5, True),
    ("<= 1e-50", 6.8e-62, True), ("<= -1", -1.5, True), ("<=.5", 0.25, True),
])
def test_number_conditions(text, value, holds):
    c = parse_condition(text, "here")
    assert c.holds(value) is holds
    # the margin is the signed distance to the limit, positive inside
    inside = c.value - value if c.op in ("<=", "<") else value - c.value
    if c.op in ("<=", "<", ">=", ">"):
        assert c.margin(value) == pytest.approx(inside)
    else:
        assert c.margin(value) is None


@pytest.mark.parametrize("measured", [None, float("nan"), float("inf"), "0.01", True, [0.01]])
def test_a_non_number_never_meets_an_ordering(measured):
    assert not parse_condition("<= 1", "here").holds(measured)
    assert not parse_condition(">= -1", "here").holds(measured)


def test_text_and_bool_conditions():
    assert parse_condition("== 'ok'", "x", "text").holds("ok")
    assert not parse_condition("== 'ok'", "x", "text").holds("lost_track")
    assert parse_condition('!= "ok"', "x", "text").holds("diverged")
    assert parse_condition("lost_track", "x", "text").holds("lost_track")  # a bare word for text
    assert parse_condition("== false", "x", "bool").holds(False)
    assert not parse_condition("== false", "x", "bool").holds(0)  # a number is not a boolean
    assert parse_condition(True, "x", "bool").holds(True)
    assert parse_condition(0, "x", "number").holds(0.0)


@pytest.mark.parametrize("text, kind, says", [
    ("=< 1", "number", "expected OP VALUE"),
    ("<= abc", "number", "not a number"),
    ("<= 1; import os", "number", "not a number"),
    ("<= __import__('os')", "number", "not a number"),
    ("<= 'x'", "number", "compares numbers"),
    ("<= 1e400", "number", "finite"),
    ("<= nan", "number", "not a number"),
    ("<=", "number", "needs a value"),
    ("== 'ok'", "number", "holds a number"),
    ("== 0.5", "text", "holds a quoted string"),
    ("== 'it''s'", "text", "may not hold quotes"),
    ([1, 2], "number", "a condition is a string"),
    ("ok", "number", "expected OP VALUE"),
])
def test_bad_conditions_are_one_line(text, kind, says):
    with pytest.raises(ValidationError) as exc:
        parse_condition(text, "f.toml: case 'c': expect.m", kind)
    msg = str(exc.value)
    assert says in msg and "\n" not in msg and msg.startswith("f.toml: case 'c': expect.m")


def test_metric_names():
    assert check_run_path("rms_error_ss", "w") == "number"
    assert check_run_path("status", "w") == "text"
    assert check_run_path("step_check.converged", "w") == "any"
    for bad, says in (("rms_err", "unknown metric 'rms_err'"), ("step_check", "is a table"),
                      ("rms_error_ss.p95", "not a table"), ("divergence_rate", "study statistic")):
        with pytest.raises(ValidationError, match=says):
            check_run_path(bad, "w")
    assert check_study_path("stats.rms_error_ss.p95", "w") == ("rms_error_ss.p95", "number")
    assert check_study_path("divergence_rate", "w") == ("divergence_rate", "number")
    for bad, says in (("stats.rms_error_ss.p96", "unknown statistic"), ("rms_error_ss", "names a statistic"),
                      ("stats.wall_time_s.max", "unknown study statistic")):
        with pytest.raises(ValidationError, match=says):
            check_study_path(bad, "w")


def _run_metrics(tmp_path, engine, *over):
    from spa_mj.validation.runner import run_case

    res = run_case(None, [("sim.t_final", 0.05), ("sim.t_steady", 0.0), *over], engine, tmp_path / engine)
    on_disk = json.loads((tmp_path / engine / "metrics.json").read_text())
    return res, on_disk


@pytest.mark.parametrize("engine", ["analytic", pytest.param("mujoco", marks=pytest.mark.slow)])
def test_the_metric_table_is_what_a_run_writes(tmp_path, engine):
    """Every key of a real metrics.json is in RUN_METRICS with the kind of its value, and every
    always-written metric is there (the conditional ones need MuJoCo or sim.step_check)."""
    res, doc = _run_metrics(tmp_path, engine, ("sim.step_check", True))
    keys = set(doc)
    assert keys <= set(RUN_METRICS), keys - set(RUN_METRICS)
    conditional = {"callbacks", "callbacks_fallback", "integrator", "timestep", "mujoco_warnings", "step_check",
                   "diverged_reason"}
    assert set(RUN_METRICS) - conditional <= keys
    python_kind = {"number": (int, float, type(None)), "bool": (bool,), "text": (str, type(None)),
                   "table": (dict, list)}
    for k, v in doc.items():
        assert isinstance(v, python_kind[RUN_METRICS[k]]), (k, v)
    assert res.status == "ok" and res.status_line is None


def test_relative_difference_and_baseline_rule():
    assert rel_difference(0.0, 0.0) == 0.0
    assert rel_difference(1.0, 0.0) == 1.0
    assert rel_difference(1.0, 1.1) == pytest.approx(0.1 / 1.1)
    assert rel_difference(2.0, -2.0) == 2.0
    assert _within(1.0 + 1e-7, 1.0, 1e-6) == (True, pytest.approx(1e-7))
    assert _within(1.1, 1.0, 1e-6)[0] is False
    assert _within(0.0, 0.0, 1e-6) == (True, 0.0)
    assert _within(1e-300, 0.0, 1e-6)[0] is False  # a zero baseline is met exactly
    assert _within([1.0, 2.0], [1.0, 2.0 * (1 + 1e-9)], 1e-6)[0] is True
    assert _within([1.0], [1.0, 2.0], 1e-6)[0] is False
    assert _within(None, None, 1e-6)[0] is True and _within(None, 1.0, 1e-6)[0] is False


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


GOOD = """
[[case]]
name = "a"
scenario = "s.toml"
engines = ["analytic", "mujoco"]
set = { "sim.t_final" = 0.05, "sim.t_steady" = 0.0 }
expect = { rms_error_ss = "<= 1", max_error_ss = "< 2" }
agree = { rms_error_ss = 1e-3 }
"""


def test_a_good_file_and_its_units(tmp_path):
    _write(tmp_path / "s.toml", '[controller]\nkind = "lqr"\n')
    cases = load_file(_write(tmp_path / "validate_x.toml", GOOD))
    (c,) = cases
    assert c.expect[0][0] == "status" and c.expect[0][1].holds("ok")  # implied
    assert [u.name for u in units(cases)] == ["a[analytic]", "a[mujoco]", "a[agree]"]
    assert c.kinds == {"analytic": ("lqr",), "mujoco": ("lqr",)}
    assert c.overrides == (("sim.t_final", 0.05), ("sim.t_steady", 0.0))


@pytest.mark.parametrize("change, says", [
    (("expect = { rms_error_ss", "expectt = { rms_error_ss"), "unknown key 'expectt'"),
    (('rms_error_ss = "<= 1"', 'rms_eror_ss = "<= 1"'), "unknown metric 'rms_eror_ss'"),
    (('"<= 1"', '"<= one"'), "expect.rms_error_ss: the limit 'one' is not a number"),
    (('engines = ["analytic", "mujoco"]', 'engines = ["analytic", "bullet"]'), "engines must be a list"),
    (('engines = ["analytic", "mujoco"]', 'engines = ["analytic"]'), "agree compares the engines"),
    (('name = "a"', 'name = "a b"'), "name must be"),
    (('"s.toml"', '"missing.toml"'), "missing.toml"),
    (('"sim.t_final" = 0.05', '"sim.t_final" = -1.0'), "sim.t_final"),
    (('"sim.t_final" = 0.05', '"sim.t_finl" = 1.0'), "sim.t_finl"),
    (('"sim.t_final" = 0.05', '"sim.engine" = "mujoco"'), "the engines come from engines"),
    (("agree = { rms_error_ss = 1e-3 }", "agree = { rms_error_ss = 0 }"), "relative tolerance must be in (0, 2)"),
    (("agree = { rms_error_ss = 1e-3 }", 'baseline = "b.txt"'), "baseline must be the path of a .json file"),
    (("agree = { rms_error_ss = 1e-3 }", "baseline_rtol = 1e-3"), "baseline_rtol without a baseline"),
    (('rms_error_ss = "<= 1"', 'status = "== \'fine\'"'), "'fine' is not a status"),
])
def test_bad_files_are_one_line_naming_the_key(tmp_path, change, says):
    _write(tmp_path / "s.toml", '[controller]\nkind = "lqr"\n')
    old, new = change
    assert old in GOOD
    p = _write(tmp_path / "validate_x.toml", GOOD.replace(old, new, 1))
    with pytest.raises(ValidationError) as exc:
        load_file(p)
    msg = str(exc.value)
    assert says in msg, msg
    assert "\n" not in msg and str(p) in msg


def test_duplicate_names_and_empty_files(tmp_path):
    _write(tmp_path / "s.toml", "")
    with pytest.raises(ValidationError, match="used twice"):
        load_file(_write(tmp_path / "validate_d.toml", GOOD + GOOD))
    twice = GOOD.replace("agree = { rms_error_ss = 1e-3 }", 'baseline = "b.json"')
    with pytest.raises(ValidationError, match="is another case's"):
        load_file(_write(tmp_path / "validate_b.toml", twice + twice.replace('name = "a"', 'name = "b"')))
    with pytest.raises(ValidationError, match="no \\[\\[case\\]\\] tables"):
        load_file(_write(tmp_path / "validate_e.toml", "# nothing\n"))
    with pytest.raises(ValidationError, match="unknown key 'title'"):
        load_file(_write(tmp_path / "validate_t.toml", 'title = "x"\n' + GOOD))


def test_a_sweep_case_names_statistics(tmp_path):
    _write(tmp_path / "sw.toml", '[set]\n"sim.t_final" = 0.05\n"sim.t_steady" = 0.0\n[grid]\n"controller.gamma" = [5.0, 10.0]\n')
    text = ('[[case]]\nname = "s"\nscenario = "sw.toml"\nengines = ["analytic"]\n'
            'expect = { "stats.rms_error_ss.p95" = "<= 1", divergence_rate = "== 0" }\n')
    (c,) = load_file(_write(tmp_path / "validate_s.toml", text))
    assert c.study
    assert [p for p, _ in c.expect] == (["stats.failed"] if "failed" in study_counts() else []) + [
        "stats.rms_error_ss.p95", "stats.divergence_rate"]
    bad = text.replace('"stats.rms_error_ss.p95"', "rms_error_ss")
    with pytest.raises(ValidationError, match="names a statistic of rms_error_ss"):
        load_file(_write(tmp_path / "validate_s.toml", bad))
    clash = text.replace('engines = ["analytic"]', 'engines = ["analytic"]\nset = { "controller.gamma" = 3.0 }')
    with pytest.raises(ValidationError, match="the sweep varies controller.gamma"):
        load_file(_write(tmp_path / "validate_s.toml", clash))


def test_the_shipped_validation_files_load():
    files = sorted((REPO / "experiments" / "validation").glob("validate_*.toml"))
    assert files
    names = [u.name for f in files for u in units(load_file(f))]
    for claim in ("run1_tracks[analytic]", "run1_tracks[mujoco]", "run1_tracks[agree]", "run2_tracks[analytic]",
                  "literal_loses_track[analytic]", "sampled_1ms_loses_loop[mujoco]",
                  "sampled_10us_tracks[mujoco]", "backlash_margin[analytic]"):
        assert claim in names
