"""Tracking loss (``sim.max_tracking_error``): flagged, timed, exit 1, the run goes on to t_final."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from spa_mj import cli
from spa_mj.run.assemble import assemble
from spa_mj.engines import analytic as A
from spa_mj.engines.outcome import lost_track_at
from spa_mj.run.metrics import compute_metrics
from spa_mj.scenario import ScenarioError, load_scenario

RUN1 = str(Path(__file__).resolve().parents[1] / "experiments" / "paper" / "run1_engaged.toml")
SHORT = ["sim.t_final=1", "sim.t_steady=0.5"]


def test_lost_track_at_is_the_first_window_point_beyond_the_bound():
    t = np.arange(11) * 0.1
    e = np.array([5.0, 0, 0, 0, 0, 0.05, 0.2, -0.3, 0.0, 0.0, 0.0])  # the t = 0 spike is before t_steady
    assert lost_track_at(t, e, 0.3, 0.1) == pytest.approx(0.6)
    assert lost_track_at(t, e, 0.3, 0.5) is None
    assert lost_track_at(t, e, 0.3, 0.0) is None  # 0: not checked
    e[9] = np.nan
    assert lost_track_at(t, e, 0.75, 0.5) == pytest.approx(0.9)  # a NaN error is lost


def test_a_run_beyond_the_bound_is_flagged_and_complete():
    """Run 1's steady error is about 1e-3..1e-1 rad: a bound of 1e-6 rad is lost at the first
    window point where |e| > 1e-6, recomputed from the tape; the tape still reaches t_final."""
    sc = load_scenario(RUN1, [*SHORT, "sim.max_tracking_error=1e-6"])
    r = A.simulate(assemble(sc))
    assert not r.diverged and r.t[-1] == sc.sim.t_final
    window = r.t >= sc.sim.t_steady
    first = r.t[window][np.argmax(np.abs(r.e[window]) > 1e-6)]
    assert r.lost_track and r.lost_track_at == first
    m = compute_metrics(r, sc.sim.t_steady)
    assert m["lost_track"] is True and m["lost_track_at"] == first
    assert m["rms_error_ss"] is not None  # the whole-run metrics are still there


def test_a_run_within_the_bound_is_not_flagged():
    sc = load_scenario(RUN1, [*SHORT, "sim.max_tracking_error=10"])
    r = A.simulate(assemble(sc))
    assert np.max(np.abs(r.e[r.t >= 0.5])) < 10 and not r.lost_track
    m = compute_metrics(r, sc.sim.t_steady)
    assert m["lost_track"] is False and m["lost_track_at"] is None


def test_simulate_exits_1_with_one_line_when_track_is_lost(tmp_path, capsys):
    out = tmp_path / "lost"
    rc = cli.main(["simulate", RUN1, *sum((["--set", s] for s in SHORT), []),
                   "--set", "sim.max_tracking_error=1e-6", "--out", str(out), "--no-plots"])
    said = capsys.readouterr().out
    assert rc == 1
    lines = [ln for ln in said.splitlines() if ln.startswith("LOST TRACK")]
    assert len(lines) == 1 and "sim.max_tracking_error = 1e-06" in lines[0]
    doc = json.loads((out / "metrics.json").read_text(encoding="utf-8"))
    assert doc["lost_track"] is True and doc["diverged"] is False
    rc = cli.main(["simulate", RUN1, *sum((["--set", s] for s in SHORT), []),
                   "--set", "sim.max_tracking_error=10", "--out", str(tmp_path / "kept"), "--no-plots"])
    assert rc == 0 and "LOST TRACK" not in capsys.readouterr().out


def test_bad_bound_is_refused():
    with pytest.raises(ScenarioError, match="sim.max_tracking_error must be >= 0"):
        load_scenario(None, ["sim.max_tracking_error=-0.1"])
