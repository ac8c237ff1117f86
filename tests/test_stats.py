"""spa_mj.studies.stats: the study statistics against independent numpy computations and hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spa_mj.studies.stats import cvar, metric_stats, study_stats, tail_size, value_label


def test_cvar95_hand_made_cases():
    twenty = [float(i) for i in range(1, 21)]  # 5 % of 20 is exactly 1: the single largest
    assert cvar(twenty) == 20.0
    forty = [float(i) for i in range(1, 41)]  # 5 % of 40 is 2: the two largest
    assert cvar(forty) == (39.0 + 40.0) / 2
    thirty = [float(i) for i in range(1, 31)]  # 5 % of 30 is 1.5: ceil, the two largest
    assert cvar(thirty) == (29.0 + 30.0) / 2
    assert cvar([3.0]) == 3.0 and cvar([1.0, 7.0, 2.0]) == 7.0  # at least one value
    assert cvar([5.0, None, float("nan"), float("inf"), 1.0]) == 5.0  # only finite values count
    assert cvar([]) is None and cvar([None, float("nan")]) is None
    assert cvar(forty, alpha=0.9) == np.mean([37.0, 38.0, 39.0, 40.0])  # 10 % of 40 = 4
    with pytest.raises(ValueError):
        cvar(forty, alpha=1.0)


@pytest.mark.parametrize("n,k", [(1, 1), (19, 1), (20, 1), (21, 2), (40, 2), (41, 3), (60, 3), (100, 5),
                                 (101, 6), (2000, 100)])
def test_tail_size_is_the_ceiling_of_five_percent(n, k):
    """Integers are not pushed up by 1 - 0.95 = 0.05000000000000004 (20 -> 1, 100 -> 5)."""
    assert tail_size(n) == k == max(1, -(-n * 5 // 100))


def test_metric_stats_match_numpy():
    rng = np.random.default_rng(3)
    x = rng.lognormal(-3.0, 1.0, size=137)
    s = metric_stats(list(x))
    order = np.sort(x)
    k = math.ceil(137 * 0.05)  # 6.85 -> 7
    assert s["n"] == 137
    assert s["mean"] == pytest.approx(x.sum() / 137, rel=1e-14)
    assert s["median"] == order[68]
    # p95 by hand: linear interpolation at rank 0.95 (n - 1) = 129.2
    assert s["p95"] == pytest.approx(order[129] + 0.2 * (order[130] - order[129]), rel=1e-13)
    assert s["max"] == order[-1]
    assert s["cvar95"] == pytest.approx(order[-k:].sum() / k, rel=1e-14)
    assert s["cvar95"] >= s["p95"]
    assert metric_stats([None, float("nan")]) == {"n": 0, "mean": None, "median": None, "p95": None, "max": None,
                                                  "cvar95": None}


def _rows():
    """A 2 x 3 grid: backlash x friction; one point diverged, one failed."""
    rows, i = [], 0
    for b in (0.0, 0.002):
        for f in (0.0, 0.01, 0.05):
            rows.append({"index": i, "plant.backlash": b, "plant.drive_friction": f, "status": "ok",
                         "rms_error_ss": 0.01 + 3 * b + f / 10, "iae": 1.0 + i})
            i += 1
    rows[4].update(status="diverged", rms_error_ss=None, iae=None)
    rows[5] = {k: v for k, v in rows[5].items() if k not in ("rms_error_ss", "iae")}
    rows[5].update(status="failed", error="RuntimeError: boom")
    return rows


def test_study_stats_rates_and_ok_points_only():
    rows = _rows()
    st = study_stats(rows, ["rms_error_ss", "iae"])
    assert (st["points"], st["ok"], st["diverged"], st["failed"]) == (6, 4, 1, 1)
    assert st["failure_rate"] == 1 / 6 and st["divergence_rate"] == 1 / 6
    ok = [r["rms_error_ss"] for r in rows if r["status"] == "ok"]
    assert st["rms_error_ss"]["n"] == 4 and st["rms_error_ss"]["mean"] == pytest.approx(np.mean(ok), rel=1e-15)
    assert st["iae"]["max"] == 4.0 and st["iae"]["cvar95"] == 4.0
    assert "marginals" not in st


def test_grid_marginals_per_value_of_each_key():
    rows = _rows()
    st = study_stats(rows, ["rms_error_ss"], keys=["plant.backlash", "plant.drive_friction"])
    mb = st["marginals"]["plant.backlash"]
    assert list(mb) == [value_label(0.0), value_label(0.002)] == ["0.0", "0.002"]
    assert mb["0.0"]["points"] == 3 and mb["0.0"]["failure_rate"] == 0.0
    assert mb["0.0"]["rms_error_ss"]["mean"] == pytest.approx(np.mean([0.01, 0.011, 0.015]), rel=1e-14)
    assert mb["0.002"]["rms_error_ss"]["n"] == 1 and mb["0.002"]["rms_error_ss"]["max"] == 0.016
    assert mb["0.002"]["divergence_rate"] == 1 / 3 and mb["0.002"]["failure_rate"] == 1 / 3
    mf = st["marginals"]["plant.drive_friction"]
    assert list(mf) == ["0.0", "0.01", "0.05"]
    assert mf["0.05"]["rms_error_ss"]["n"] == 1 and mf["0.05"]["failed"] == 1
    assert mf["0.01"]["rms_error_ss"]["median"] == pytest.approx(0.011, rel=1e-14)
    tables = study_stats([{"status": "ok", "controller": {"kind": "lqr", "lqr_r": 2.0}, "iae": 1.0}], ["iae"],
                         keys=["controller"])
    assert list(tables["marginals"]["controller"]) == ['{"kind": "lqr", "lqr_r": 2.0}']
    with pytest.raises(ValueError, match="reserved"):
        study_stats(rows, ["points"])
