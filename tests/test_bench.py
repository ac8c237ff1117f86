"""``spa-mj bench``: the measurement core on a fake clock, the JSON document, the command line.

No speed is asserted anywhere (the machines are shared): the core's logic is
checked with scripted durations, and the end-to-end run only checks that
every figure is present, measured and well-formed.
"""

from __future__ import annotations

import json
import math
import statistics

import pytest

from spa_mj import cli
from spa_mj.bench import Goal, Pair, Plan, Side, core, measure_pair, run_plan
from spa_mj.bench.report import document, figure_lines


class FakeClock:
    """A clock that only moves when a side says how long it took."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def scripted(name, durations, clock, log):
    """A side whose i-th call lasts ``durations[i]`` fake seconds and logs its name."""
    it = iter(durations)

    def fn():
        log.append(name)
        clock.now += next(it)

    return fn


def test_interleaving_order_medians_and_ratios():
    clock, log = FakeClock(), []
    # one warm-up call each, then 3 rounds; units: A does 2 units per block, B 1
    a = Side("a", scripted("A", [50.0, 2.0, 4.0, 18.0], clock, log), units=2.0)
    b = Side("b", scripted("B", [50.0, 1.0, 4.0, 3.0], clock, log), units=1.0)
    r = measure_pair(a, b, 3, swap=True, warmup=1, clock=clock)
    assert log == ["A", "B", "A", "B", "B", "A", "A", "B"]  # warm-up A B, then AB, BA, AB
    assert r.order == ["A", "B", "B", "A", "A", "B"]
    assert r.a == [1.0, 2.0, 9.0] and r.b == [1.0, 4.0, 3.0]  # the warm-up is not counted
    assert r.ratios == [1.0, 0.5, 3.0]
    assert r.median_a == 2.0 and r.median_b == 3.0
    assert r.median_ratio == 1.0  # median of the per-round ratios ...
    assert r.ratio_of_medians == pytest.approx(2.0 / 3.0)  # ... is not the ratio of the medians
    assert r.ratio_range == (0.5, 3.0)


def test_no_swap_and_self_timed_sides():
    clock, log = FakeClock(), []
    a = Side("a", lambda: (log.append("A"), 7.0)[1])  # measures itself: the clock is ignored
    b = Side("b", scripted("B", [1.0, 2.0, 4.0, 8.0], clock, log), units=4.0)
    r = measure_pair(a, b, 4, swap=False, warmup=0, clock=clock)
    assert r.order == list("ABABABAB") and log == r.order
    assert r.a == [7.0] * 4 and r.b == [0.25, 0.5, 1.0, 2.0]
    assert r.median_b == statistics.median([0.25, 0.5, 1.0, 2.0])
    with pytest.raises(ValueError):
        measure_pair(a, b, 0)


def test_zero_cost_reference_gives_no_ratio_and_valid_json():
    clock, log = FakeClock(), []
    plan = Plan("k", "g", "a title", lambda: Pair(Side("a", scripted("A", [1.0] * 3, clock, log)),
                                                 Side("b", scripted("B", [0.0] * 3, clock, log))),
                Goal("<=", 1.3))
    fig = run_plan(plan, 2, clock=clock)
    assert math.isnan(fig.ratio) and fig.met is None and fig.error is None
    doc = document("quick", 2, True, {"cpu_count": 2}, (math.nan, 0.5), 1.0, [fig])
    text = json.dumps(doc, allow_nan=False)  # NaN would raise
    f = json.loads(text)["figures"]["k"]
    assert f["ratio"] is None and f["met"] is None and f["b"]["median_s_per_unit"] == 0.0
    assert json.loads(text)["load_1min"] == {"before": None, "after": 0.5}
    assert any("a title" in line for line in figure_lines(fig))


def test_other_processes_cpu(monkeypatch):
    """Busy time of the machine less this process's own, over the wall time, in CPUs."""
    clock = {"wall": 10.0, "busy": 500.0, "own": 3.0}
    monkeypatch.setattr(core.time, "monotonic", lambda: clock["wall"])
    monkeypatch.setattr(core, "_busy_seconds", lambda: clock["busy"])
    monkeypatch.setattr(core, "_own_seconds", lambda: clock["own"])
    meter = core.OtherCpu()
    clock.update(wall=12.0, busy=503.0, own=4.0)  # 3 CPU-s busy in 2 s, 1 of them ours
    assert meter.read() == 1.0
    clock.update(wall=14.0, busy=507.0, own=7.0)  # since the start: 7 CPU-s busy in 4 s, 4 ours
    assert meter.read() == 0.75
    clock.update(own=11.0)  # ours (8 CPU-s) exceed the machine's 7 (tick rounding): clipped at 0
    assert meter.read() == 0.0
    monkeypatch.setattr(core, "_busy_seconds", lambda: math.nan)  # no /proc/stat
    assert math.isnan(meter.read()) and core.finite_or_none(meter.read()) is None


def test_goals():
    assert Goal("<=", 1.3).met(1.3) is True and Goal("<=", 1.3).met(1.31) is False
    assert Goal(">=", 1.8).met(1.9) is True and Goal(">=", 1.8).met(1.0) is False
    assert Goal(">=", 1.8).met(math.nan) is None and str(Goal("<=", 1.5)) == "<= 1.5"


def test_a_failing_figure_is_reported_and_released():
    closed = []

    def broken_side():
        raise RuntimeError("no MuJoCo here\nsecond line")

    fig = run_plan(Plan("bad", "g", "t", lambda: Pair(Side("a", broken_side), Side("b", lambda: None),
                                                      close=lambda: closed.append(1)), Goal(">=", 1.8)), 3)
    assert fig.result is None and fig.met is None and closed == [1]
    assert fig.error == "RuntimeError: no MuJoCo here second line"
    fig2 = run_plan(Plan("bad2", "g", "t", lambda: 1 / 0), 3)
    assert fig2.error.startswith("ZeroDivisionError") and fig2.to_dict()["rounds"] == 0
    json.dumps(fig2.to_dict(), allow_nan=False)


@pytest.mark.parametrize("argv, what", [
    (["--repeat", "0"], "--repeat"), (["--repeat", "51"], "--repeat"), (["--repeat", "x"], "--repeat"),
    (["--only", "step,gpu"], "gpu"), (["--only", ""], "--only"), (["--fast"], "--fast"),
])
def test_bad_options_one_line_exit_2(argv, what, capsys):
    assert cli.main(["bench", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and what in err and "Traceback" not in err


# every figure the bench reports, with its goal (None: reported without a goal)
FIGURES = {
    **{f"step_native_{k}_{i}": g for k, g in (("spa", 1.3), ("full_rbf", 1.5)) for i in ("Euler", "RK4")},
    **{f"step_python_{k}_{i}": None for k in ("spa", "full_rbf") for i in ("Euler", "RK4")},
    "paper_run1_mujoco": 1.5,
    "verdict_overhead": 1.05,
    "cold_start_mujoco": 1.5,
    "threads_2_over_1": 1.8,
    "batch_2_over_1": None,
    "threads_plain_2_over_1": None,
    **{f"eval_{how}_{m}": None for how in ("compiled", "python") for m in (9, 81, 729)},
    "analytic_full_rbf_over_spa": None,
}


@pytest.mark.slow
def test_quick_json_end_to_end(capsys):
    """``spa-mj bench --quick --json`` (one round): one JSON object, every figure measured."""
    status = cli.main(["bench", "--quick", "--json", "--repeat", "1"])
    out, err = capsys.readouterr()
    assert err == ""
    doc = json.loads(out)
    errors = {k: f["error"] for k, f in doc["figures"].items() if f["error"]}
    assert status == 0 and not errors, errors
    assert set(doc["figures"]) == set(FIGURES)
    assert doc["mode"] == "quick" and doc["repeat"] == 1 and doc["machine"]["cpu_count"] >= 1
    assert set(doc["load_1min"]) == {"before", "after"} and "other_cpu" in doc
    for key, goal in FIGURES.items():
        f = doc["figures"][key]
        assert f["rounds"] == 1 and f["order"] == "AB" and f["warmup"] == (key != "paper_run1_mujoco")
        assert len(f["load_1min"]) == 2 and "other_cpu" in f
        assert f["ratio"] > 0 and f["a"]["median_s_per_unit"] > 0 and f["b"]["median_s_per_unit"] > 0
        if goal is None:
            assert f["goal"] is None and f["met"] is None
        else:
            assert f["goal"]["value"] == goal and isinstance(f["met"], bool)
    assert "callbacks that ran: native" in " ".join(doc["figures"]["paper_run1_mujoco"]["notes"])
    assert "verdicts: ok" in " ".join(doc["figures"]["verdict_overhead"]["notes"])  # a run that does not trip
    cold = " ".join(doc["figures"]["cold_start_mujoco"]["notes"])
    assert "callbacks that ran: native" in cold and "setup_time_s" in cold and "kernel cache:" in cold
    assert doc["goals"]["total"] == sum(g is not None for g in FIGURES.values())
