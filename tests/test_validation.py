"""The validation plugin (``pytest --spa-mj``) and ``spa-mj check``, end to end.

Each test writes a scenario and a ``validate_*.toml`` into pytester's folder
and runs pytest (or ``spa-mj check``) on it. The limits are set from a
reference run measured here through the runner, slightly above (passes) or
below (fails) the measured value, so that each check's outcome and the value
its message reports are known independently of the plugin.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from spa_mj.cli import main as spa_mj_main

pytest_plugins = ["pytester"]

# A short PID run on the analytic engine (about 0.3 s): the paper's plant, xd = sin t, d = sin t.
SCENARIO = """
[controller]
kind = "pid"
[sim]
t_final = 1.0
t_steady = 0.5
"""


def _measure(tmp: Path, engine: str = "analytic", *over) -> dict:
    from spa_mj.validation.runner import run_case

    scen = tmp / "scenario.toml"
    scen.write_text(SCENARIO, encoding="utf-8")
    return run_case(scen, list(over), engine, tmp / f"{engine}-{len(over)}").metrics


@pytest.fixture(scope="module")
def ref(tmp_path_factory) -> dict:
    """The reference metrics: the scenario on the analytic engine, and with zero PID gains."""
    tmp = tmp_path_factory.mktemp("ref")
    zero = [("controller.kp", 0.0), ("controller.ki", 0.0), ("controller.kd", 0.0)]
    return {"analytic": _measure(tmp), "zero": _measure(tmp, "analytic", *zero)}


@pytest.fixture(scope="module")
def ref_mujoco(tmp_path_factory) -> dict:
    """The scenario's metrics on MuJoCo."""
    return _measure(tmp_path_factory.mktemp("ref_mujoco"), "mujoco")


def _files(pytester, cases: str, name: str = "validate_demo.toml") -> Path:
    pytester.path.joinpath("scenario.toml").write_text(SCENARIO, encoding="utf-8")
    p = pytester.path / name
    p.write_text(cases, encoding="utf-8")
    return p


def _case(name: str, expect: str, engines='["analytic"]', extra: str = "") -> str:
    return (f'[[case]]\nname = "{name}"\nscenario = "scenario.toml"\nengines = {engines}\n'
            f"expect = {{ {expect} }}\n{extra}\n")


def test_a_passing_case(pytester, ref):
    m = ref["analytic"]["rms_error_ss"]
    _files(pytester, _case("tracks", f'rms_error_ss = "<= {1.01 * m!r}"'))
    res = pytester.runpytest("--spa-mj", "-q")
    res.assert_outcomes(passed=1)


def test_without_the_option_nothing_is_collected(pytester, ref):
    _files(pytester, _case("tracks", 'rms_error_ss = "<= 1"'))
    res = pytester.runpytest("-q")
    assert res.ret == pytest.ExitCode.NO_TESTS_COLLECTED


def test_a_failing_case_names_metric_limit_value_margin_folder_status(pytester, ref):
    m = ref["analytic"]["rms_error_ss"]
    limit = 0.99 * m
    _files(pytester, _case("tracks", f'rms_error_ss = "<= {limit!r}", max_abs_u = "< 1e9"'))
    res = pytester.runpytest("--spa-mj", "-q", "--spa-mj-out", "out")
    res.assert_outcomes(failed=1)
    text = res.stdout.str()
    assert f"rms_error_ss <= {limit!r}: measured {m:.6g}, margin {limit - m:+.3g}" in text
    assert "max_abs_u" not in text.split("short test summary")[0].split("FAILURES")[1]  # only the failed check
    folder = pytester.path / "out" / "validate_demo" / "tracks" / "analytic"
    assert f"results: {folder}" in text
    assert "status: ok" in text
    assert json.loads((folder / "metrics.json").read_text())["rms_error_ss"] == m
    assert "Traceback" not in text and "spa_mj/validation" not in text and "raise " not in text


def test_a_broken_controller_fails_readably(pytester, ref):
    """The PID gains set to zero through ``set``: no torque at all, and the tracking limit of the
    working controller fails with the broken run's measured error."""
    ok, zero = ref["analytic"]["rms_error_ss"], ref["zero"]["rms_error_ss"]
    limit = 1.2 * ok
    extra = 'set = { "controller.kp" = 0.0, "controller.ki" = 0.0, "controller.kd" = 0.0 }'
    _files(pytester, _case("pid_tracks", f'rms_error_ss = "<= {limit!r}"') +
           _case("pid_zero_gains", f'rms_error_ss = "<= {limit!r}"', extra=extra))
    res = pytester.runpytest("--spa-mj", "-q", "--spa-mj-out", "out")
    res.assert_outcomes(passed=1, failed=1)
    text = res.stdout.str()
    assert f"rms_error_ss <= {limit!r}: measured {zero:.6g}" in text
    assert zero > limit
    doc = json.loads((pytester.path / "out/validate_demo/pid_zero_gains/analytic/metrics.json").read_text())
    assert doc["max_abs_u"] == 0.0  # zero gains: the motor never pushed
    from spa_mj.run.pipeline import status_line

    assert f"status: {status_line(ref['zero']) or 'ok'}" in text  # the run's own status line
    if ref["zero"]["status"] != "ok":
        assert f"status == 'ok' (implied): measured '{ref['zero']['status']}'" in text
    assert "Traceback" not in text


@pytest.mark.slow
def test_agreement_failure(pytester, ref, ref_mujoco):
    a, b = ref["analytic"]["rms_error_ss"], ref_mujoco["rms_error_ss"]
    d = abs(a - b) / max(abs(a), abs(b))
    assert d > 0
    extra = f"agree = {{ rms_error_ss = {d / 10!r}, max_error_ss = 1.0 }}"
    _files(pytester, _case("both", 'rms_error_ss = "<= 1"', engines='["analytic", "mujoco"]', extra=extra))
    res = pytester.runpytest("--spa-mj", "-v", "--spa-mj-out", "out")
    res.assert_outcomes(passed=2, failed=1)
    text = res.stdout.str()
    res.stdout.fnmatch_lines(["*both?agree? FAILED*"])
    assert f"agree rms_error_ss relative difference <= {d / 10:g}: measured analytic {a:.6g}, mujoco {b:.6g}, " \
           f"relative difference {d:.3g}" in text
    assert "agree max_error_ss" not in text  # it held
    # the agreement reused the two runs: no extra folders
    assert sorted(p.name for p in (pytester.path / "out/validate_demo/both").iterdir()) == ["analytic", "mujoco"]


@pytest.mark.slow
def test_agreement_alone_runs_both_engines(pytester, ref_mujoco):
    extra = "agree = { rms_error_ss = 0.5 }"
    _files(pytester, _case("both", 'rms_error_ss = "<= 1"', engines='["analytic", "mujoco"]', extra=extra))
    res = pytester.runpytest("--spa-mj", "-q", "--spa-mj-out", "out", "-k", "agree")
    res.assert_outcomes(passed=1, deselected=2)
    runs = pytester.path / "out/validate_demo/both"
    assert sorted(p.name for p in runs.iterdir()) == ["agree-analytic", "agree-mujoco"]
    got = json.loads((runs / "agree-mujoco" / "metrics.json").read_text())["rms_error_ss"]
    assert got == ref_mujoco["rms_error_ss"]  # deterministic


@pytest.mark.slow
def test_baseline_update_then_regression(pytester, ref):
    extra = 'baseline = "baselines/demo.json"\nbaseline_rtol = 1e-9'
    p = _files(pytester, _case("tracks", 'rms_error_ss = "<= 1"', extra=extra))
    base = pytester.path / "baselines" / "demo.json"
    res = pytester.runpytest("--spa-mj", "-q")
    res.assert_outcomes(failed=1)
    assert "does not exist; write it with --spa-mj-update-baseline" in res.stdout.str()
    assert not base.exists()

    res = pytester.runpytest("--spa-mj", "-q", "--spa-mj-update-baseline")
    res.assert_outcomes(passed=1)
    doc = json.loads(base.read_text())
    entry = doc["engines"]["analytic"]
    assert entry["status"] == "ok"
    assert entry["metrics"]["rms_error_ss"] == ref["analytic"]["rms_error_ss"]
    assert entry["metrics"]["control_energy"] == ref["analytic"]["control_energy"]
    assert not [f for f in base.parent.iterdir() if f.name != "demo.json"]  # nothing temporary left

    res = pytester.runpytest("--spa-mj", "-q")
    res.assert_outcomes(passed=1)

    # a changed controller (a smaller proportional gain) is a regression against the baseline
    p.write_text(p.read_text().replace(extra, extra + '\nset = { "controller.kp" = 1.5 }'))
    res = pytester.runpytest("--spa-mj", "-q")
    res.assert_outcomes(failed=1)
    text = res.stdout.str()
    assert f"baseline rms_error_ss within rtol 1e-09 of {ref['analytic']['rms_error_ss']:.6g}" in text
    assert json.loads(base.read_text()) == doc  # checking never writes


def test_a_bad_file_is_one_collection_error(pytester):
    _files(pytester, _case("tracks", 'rms_eror_ss = "<= 1"'))
    res = pytester.runpytest("--spa-mj", "-q")
    assert res.ret == pytest.ExitCode.INTERRUPTED  # 2: errors during collection
    text = res.stdout.str()
    assert "validate_demo.toml: case 'tracks': expect.rms_eror_ss: unknown metric 'rms_eror_ss'" in text
    assert "Traceback" not in text and "spa_mj/validation" not in text


def test_a_foreign_out_folder_is_a_usage_error(pytester):
    _files(pytester, _case("tracks", 'rms_error_ss = "<= 1"'))
    mine = pytester.path / "out/validate_demo/tracks/analytic"
    mine.mkdir(parents=True)
    (mine / "keep.txt").write_text("mine")
    res = pytester.runpytest("--spa-mj", "--spa-mj-out", "out")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    assert "not an earlier spa-mj output" in res.stderr.str()
    assert (mine / "keep.txt").read_text() == "mine" and not (mine / "metrics.json").exists()


@pytest.mark.slow
def test_a_sweep_case_with_statistics(pytester, ref):
    """Two points (kp = 2 and kp = 1.5): the study's max and mean are those of the two runs."""
    from spa_mj.validation.runner import run_case

    pytester.path.joinpath("sweep.toml").write_text(
        'base = "scenario.toml"\n[grid]\n"controller.kp" = [2.0, 1.5]\n', encoding="utf-8")
    other = run_case(_files(pytester, "").parent / "scenario.toml", [("controller.kp", 1.5)], "analytic",
                     pytester.path / "ref15").metrics["rms_error_ss"]
    values = [ref["analytic"]["rms_error_ss"], other]
    hi, mean = max(values), sum(values) / 2
    cases = ('[[case]]\nname = "study"\nscenario = "sweep.toml"\nengines = ["analytic"]\n'
             f'expect = {{ "stats.rms_error_ss.max" = "<= {1.01 * hi!r}", divergence_rate = "== 0" }}\n'
             '[[case]]\nname = "study_mean"\nscenario = "sweep.toml"\nengines = ["analytic"]\n'
             f'expect = {{ "stats.rms_error_ss.mean" = ">= {1.01 * mean!r}" }}\n')
    _files(pytester, cases)
    res = pytester.runpytest("--spa-mj", "-q", "--spa-mj-out", "out")
    res.assert_outcomes(passed=1, failed=1)
    text = res.stdout.str()
    assert f"stats.rms_error_ss.mean >= {1.01 * mean!r}: measured {mean:.6g}" in text
    assert "2 points: 2 ok" in text
    summary = json.loads((pytester.path / "out/validate_demo/study/analytic/summary.json").read_text())
    assert summary["stats"]["rms_error_ss"]["max"] == pytest.approx(hi, rel=1e-12)


@pytest.mark.slow
def test_junitxml_markers_x_and_last_failed(pytester, ref):
    m = ref["analytic"]["rms_error_ss"]
    _files(pytester, _case("good", f'rms_error_ss = "<= {1.01 * m!r}"') +
           _case("bad", f'rms_error_ss = "<= {0.99 * m!r}"') + _case("bad2", 'rms_error_ss = "<= 0"'))
    res = pytester.runpytest("--spa-mj", "-q", "--junitxml", "j.xml", "-W", "error::pytest.PytestUnknownMarkWarning")
    res.assert_outcomes(passed=1, failed=2)
    root = ET.parse(pytester.path / "j.xml").getroot()
    cases = {tc.get("name"): tc for tc in root.iter("testcase")}
    assert set(cases) == {"good[analytic]", "bad[analytic]", "bad2[analytic]"}
    assert cases["good[analytic]"].find("failure") is None
    failure = cases["bad[analytic]"].find("failure")
    assert f"measured {m:.6g}" in failure.text and "rms_error_ss <=" in failure.text
    props = {p.get("name"): p.get("value") for p in cases["bad[analytic]"].iter("property")}
    assert props["results"].endswith("validate_demo/bad/analytic")

    res = pytester.runpytest("--spa-mj", "-q", "-x")
    res.assert_outcomes(passed=1, failed=1)  # stopped at the first failure
    res = pytester.runpytest("--spa-mj", "-q", "--lf")
    res.assert_outcomes(failed=2)  # only the two that failed ran
    res = pytester.runpytest("--spa-mj", "-q", "-m", "mujoco")
    res.assert_outcomes(deselected=3)
    res = pytester.runpytest("--spa-mj", "-q", "-m", "pid and analytic", "-k", "good")
    res.assert_outcomes(passed=1, deselected=2)


@pytest.mark.slow
def test_xdist_workers(pytester, ref):
    pytest.importorskip("xdist")
    m = ref["analytic"]["rms_error_ss"]
    _files(pytester, _case("one", f'rms_error_ss = "<= {1.01 * m!r}"') +
           _case("two", f'rms_error_ss = "<= {1.01 * m!r}"', extra='set = { "controller.kd" = 0.05 }'))
    res = pytester.runpytest_subprocess("--spa-mj", "-q", "-n", "2", "--spa-mj-out", "out")
    res.assert_outcomes(passed=2)
    for case in ("one", "two"):
        doc = json.loads((pytester.path / f"out/validate_demo/{case}/analytic/metrics.json").read_text())
        assert doc["rms_error_ss"] == m  # kd = 0.05 is the default: the same run, in its own folder
    res = pytester.runpytest_subprocess("--spa-mj", "-n", "2", "--spa-mj-update-baseline")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    assert "cannot be used with pytest-xdist" in res.stderr.str()


# ------------------------------------------------------------------ spa-mj check


def test_check_exit_codes_junit_and_markdown(tmp_path, ref, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "scenario.toml").write_text(SCENARIO, encoding="utf-8")
    m = ref["analytic"]["rms_error_ss"]
    good = tmp_path / "validate_good.toml"
    good.write_text(_case("good", f'rms_error_ss = "<= {1.01 * m!r}"'), encoding="utf-8")
    bad = tmp_path / "validate_bad.toml"
    bad.write_text(_case("bad", f'rms_error_ss = "<= {0.99 * m!r}"'), encoding="utf-8")

    assert spa_mj_main(["check", str(good), "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "PASS" in out and "1 passed, 0 failed" in out

    code = spa_mj_main(["check", str(good), str(bad), "--junit", "j.xml", "--markdown", "m.md", "--quiet",
                        "--out", "res"])
    assert code == 1
    out = capsys.readouterr().out
    assert f"measured {m:.6g}" in out and "1 passed, 1 failed" in out
    root = ET.parse(tmp_path / "j.xml").getroot()
    suites = {s.get("name"): s for s in root.iter("testsuite")}
    assert suites[str(bad)].get("failures") == "1" and suites[str(good)].get("failures") == "0"
    (tc,) = suites[str(bad)].iter("testcase")
    assert tc.get("name") == "bad[analytic]"
    assert "rms_error_ss <=" in tc.find("failure").get("message")
    md = (tmp_path / "m.md").read_text()
    assert "## Validation: 1 passed, 1 failed" in md and "| **FAIL** |" in md and "| pass |" in md
    assert (tmp_path / "res/validate_bad/bad/analytic/metrics.json").exists()

    # --case: only that case runs; an unknown one is refused before anything runs
    assert spa_mj_main(["check", str(good), str(bad), "--case", "good", "--quiet", "--out", "only"]) == 0
    assert "1 passed, 0 failed" in capsys.readouterr().out
    assert [p.name for p in (tmp_path / "only").iterdir()] == ["validate_good"]
    assert spa_mj_main(["check", str(good), "--case", "nope", "--out", "none"]) == 2
    assert "--case nope: no such case" in capsys.readouterr().err and not (tmp_path / "none").exists()

    # a results folder that is not an earlier output: refused before anything runs
    (tmp_path / "mine/validate_good/good/analytic").mkdir(parents=True)
    (tmp_path / "mine/validate_good/good/analytic/notes.txt").write_text("my notes")
    assert spa_mj_main(["check", str(good), "--out", "mine"]) == 2
    assert "not an earlier spa-mj output" in capsys.readouterr().err
    assert (tmp_path / "mine/validate_good/good/analytic/notes.txt").read_text() == "my notes"

    # a bad file: exit 2, one line on stderr, nothing run or written
    broken = tmp_path / "validate_broken.toml"
    broken.write_text(_case("x", 'rms_error_ss = "<= banana"'), encoding="utf-8")
    assert spa_mj_main(["check", str(good), str(broken), "--out", "never", "--junit", "k.xml"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "banana" in err and "validate_broken.toml" in err
    assert not (tmp_path / "never").exists() and not (tmp_path / "k.xml").exists()
    # a bad output path: exit 2 before anything runs
    assert spa_mj_main(["check", str(good), "--junit", "nowhere/j.xml"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert spa_mj_main(["check", "missing_dir/validate_none.toml"]) == 2
    assert "validate_none.toml" in capsys.readouterr().err
