"""``spa-mj reproduce --quick``: the study folder and its report."""

from __future__ import annotations

import json

from spa_mj import cli
from spa_mj.reproduce import RUNS


def test_reproduce_quick_writes_report(tmp_path, capsys):
    out = tmp_path / "rep"
    assert cli.main(["reproduce", "--quick", "--no-plots", "--out", str(out)]) == 0
    rows = json.loads((out / "summary.json").read_text())
    assert [r["name"] for r in rows] == [r.name for r in RUNS]
    by = {r["name"]: r for r in rows}
    # the paper's literal settings never engage the network (docs/equations.md §5)
    assert by["run1_literal"]["max_hh"] < 1e-20 and by["run2_literal"]["max_hh"] < 1e-20
    assert by["run1_engaged"]["max_hh"] > 1e-3
    for r in rows:
        assert (out / r["name"] / "metrics.json").exists()
    report = (out / "report.md").read_text()
    assert "run1_engaged" in report and "Claims" in report
