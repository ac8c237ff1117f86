"""spa_mj.infra.progress.Progress: plain lines off a terminal, a tqdm bar on one, nothing when quiet."""

from __future__ import annotations

import io
import re

import pytest

from spa_mj import cli
from spa_mj.infra.progress import Progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_plain_lines_when_the_stream_is_not_a_terminal():
    s = io.StringIO()
    with Progress(4, "sweep", stream=s) as bar:
        bar.update("resumed")
        bar.update("ok")
        bar.update("lost_track")  # a status of its own
        bar.update("failed")
        assert bar.counts == {"ok": 1, "lost_track": 1, "diverged": 0, "unresolved": 0, "failed": 1,
                              "resumed": 1} and bar.done == 4
    lines = s.getvalue().splitlines()
    assert len(lines) == 5
    assert lines[0].startswith("sweep: 1/4 (ok 0, lost_track 0, diverged 0, unresolved 0, failed 0, resumed 1), ?")  # no point run yet: no rate
    assert lines[3].startswith("sweep: 4/4 (ok 1, lost_track 1, diverged 0, unresolved 0, failed 1, resumed 1), ")
    assert re.search(r", [0-9.e+]+ pt/s, ETA 0 s$", lines[3]), lines[3]
    assert re.fullmatch(r"sweep: finished, 4/4 points \(ok 1, lost_track 1, diverged 0, unresolved 0, failed 1, resumed 1\) in \d+ s", lines[4])


def test_rate_and_eta_count_only_points_that_ran(monkeypatch):
    import spa_mj.infra.progress as progress

    clock = [100.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: clock[0])
    s = io.StringIO()
    with Progress(10, "study", stream=s) as bar:
        bar.update("resumed", 4)
        clock[0] += 3.0
        bar.update("ok", 2)  # 2 points in 3 s: 0.667 pt/s, 4 left: 6 s
        assert bar.rate_eta() == pytest.approx((2 / 3, 6.0))
    assert "study: 6/10 (ok 2, lost_track 0, diverged 0, unresolved 0, failed 0, resumed 4), 0.667 pt/s, ETA 6 s" in s.getvalue()


def test_a_bar_on_a_terminal_and_nothing_when_quiet():
    s = _Tty()
    with Progress(3, "sweep", stream=s) as bar:
        bar.update("ok", 2)
        bar.write("a message")
    text = s.getvalue()
    assert "a message" in text and "3/3" not in text and "2/3" in text and "ok 2, lost_track 0, diverged 0, unresolved 0, failed 0" in text
    assert "pt/s" in text or "pt/s" in text.replace("\r", "")
    q = _Tty()
    with Progress(3, "sweep", quiet=True, stream=q) as bar:
        bar.update("ok")
        bar.write("hidden")
    assert q.getvalue() == "" and bar.counts["ok"] == 1


def test_bad_status_or_count_is_refused():
    with Progress(1, "x", stream=io.StringIO()) as bar:
        with pytest.raises(ValueError, match="ok, lost_track, diverged, unresolved, failed, resumed"):
            bar.update("done")
        with pytest.raises(ValueError):
            bar.update("ok", -1)
    with pytest.raises(ValueError):
        Progress(-1, "x")


def test_sweep_progress_on_stderr_and_quiet(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[set]\n"sim.t_final" = 0.2\n"sim.t_steady" = 0.1\n[grid]\n"plant.k" = [8.0, 9.0]\n',
                 encoding="utf-8")
    assert cli.main(["sweep", str(f), "--executor", "serial", "--out", str(tmp_path / "a")]) == 0
    cap = capsys.readouterr()
    err = cap.err.splitlines()
    assert err[0] == "sweep: 2 points (2 distinct), 0 already done, 2 to run (serial executor)"
    assert err[1].startswith("sweep: 1/2 (ok 1, lost_track 0, diverged 0, unresolved 0, failed 0, resumed 0), ")
    assert err[-1].startswith("sweep: finished, 2/2 points (ok 2, lost_track 0, diverged 0, unresolved 0, failed 0, resumed 0) in ")
    assert "sweep:" not in cap.out and "summary" in cap.out
    assert cli.main(["sweep", str(f), "--executor", "serial", "--out", str(tmp_path / "a"), "--quiet"]) == 0
    cap = capsys.readouterr()
    assert cap.err == "" and "summary" in cap.out


def test_resumed_points_stay_out_of_the_bars_rate(monkeypatch):
    """tqdm: 40 resumed points at the start count as done but not in the rate."""
    s = _Tty()
    with Progress(50, "sweep", stream=s) as bar:
        bar.update("resumed", 40)
        assert bar._bar.n == 40 and bar._bar.format_dict["initial"] == 40
        bar.update("ok")
        assert bar._bar.n == 41
        d = bar._bar.format_dict
        assert d["n"] - d["initial"] == 1
