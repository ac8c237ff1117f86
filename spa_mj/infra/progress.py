"""Progress of a study on stderr: a tqdm bar on a terminal, plain lines otherwise.

Used by ``spa-mj sweep``, ``reproduce``, ``margin`` and ``tune``
(docs/studies.md#progress)::

    with Progress(len(jobs), "sweep") as bar:
        for row in rows:
            bar.update(row["status"])        # a run's status, or "resumed"

On a terminal the bar shows points done out of the total, the counts of each
status, the rate (points per second) and the estimated time left. When the
stream is not a terminal (a log file, a pipe, CI) every event is one plain
line of the same information, and closing writes a final line with the
totals and the elapsed time. With ``quiet=True`` nothing is written.
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["Progress", "STATUSES"]

STATUSES = ("ok", "lost_track", "diverged", "unresolved", "failed", "resumed")
"""The statuses :meth:`Progress.update` counts: a run's (docs/results.md), or a point resumed from disk."""


def _duration(seconds: float) -> str:
    """``seconds`` as ``12 s``, ``3 min 04 s`` or ``2 h 05 min``."""
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Counter of finished points, shown on ``stream`` (default ``sys.stderr``).

    Parameters
    ----------
    total : int
        Number of points expected (>= 0).
    desc : str
        Short label of the study (``"sweep"``, ``"reproduce"``, ...).
    quiet : bool
        Write nothing at all.
    stream : file-like, optional
        Where to write; ``sys.stderr`` at the time the context is entered when
        None. A tqdm bar when ``stream.isatty()``, else plain lines.

    Attributes
    ----------
    counts : dict
        ``{status: number}`` for every status of :data:`STATUSES`.
    done : int
        Points finished so far (every status).
    """

    def __init__(self, total: int, desc: str, quiet: bool = False, stream=None):
        if not isinstance(total, int) or isinstance(total, bool) or total < 0:
            raise ValueError(f"Progress total must be an integer >= 0, got {total!r}")
        self.total, self.desc, self.quiet, self._stream = total, str(desc), bool(quiet), stream
        self.counts = dict.fromkeys(STATUSES, 0)
        self.done = 0
        self._bar = None
        self._t0 = time.monotonic()

    # ------------------------------------------------------------ context

    def __enter__(self) -> "Progress":
        self._t0 = time.monotonic()
        if self.quiet:
            return self
        self.stream = self._stream if self._stream is not None else sys.stderr
        if _isatty(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=self.desc, file=self.stream, unit="pt", dynamic_ncols=True,
                             leave=True, postfix=self._counts_text())
        return self

    def __exit__(self, exc_type, exc, tb):
        if self.quiet:
            return False
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        else:
            state = "finished" if exc_type is None else "stopped"
            self._line(f"{self.desc}: {state}, {self.done}/{self.total} points ({self._counts_text()}) "
                       f"in {_duration(time.monotonic() - self._t0)}")
        return False

    # ------------------------------------------------------------- events

    def update(self, status: str, n: int = 1) -> None:
        """Count ``n`` points finished with ``status`` (one of :data:`STATUSES`)."""
        if status not in self.counts:
            raise ValueError(f"Progress status must be one of {', '.join(STATUSES)}, got {status!r}")
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise ValueError(f"Progress n must be an integer >= 0, got {n!r}")
        self.counts[status] += n
        self.done += n
        if self.quiet or n == 0:
            return
        if self._bar is not None:
            self._bar.set_postfix_str(self._counts_text(), refresh=False)
            if status == "resumed":  # no time taken: counted as tqdm's initial, out of the rate and ETA
                bar = self._bar
                bar.initial += n
                bar.n += n
                bar.last_print_n += n
                bar.refresh()
            else:
                self._bar.update(n)
        else:
            rate, eta = self.rate_eta()
            rate_text = "?" if rate is None else f"{rate:.3g} pt/s"
            self._line(f"{self.desc}: {self.done}/{self.total} ({self._counts_text()}), {rate_text}, "
                       f"ETA {_duration(eta) if eta is not None else '?'}")

    def write(self, text: str) -> None:
        """One message line (above the bar on a terminal); nothing when quiet."""
        if self.quiet:
            return
        if self._bar is not None:
            self._bar.write(str(text), file=self.stream)
        else:
            self._line(str(text))

    def rate_eta(self) -> tuple[float | None, float | None]:
        """Points per second over the points actually run (resumed points take no time)
        and the seconds left at that rate; None when not known yet."""
        ran = self.done - self.counts["resumed"]
        elapsed = time.monotonic() - self._t0
        if ran <= 0 or elapsed <= 0:
            return None, None
        rate = ran / elapsed
        return rate, max(self.total - self.done, 0) / rate

    # ------------------------------------------------------------ helpers

    def _counts_text(self) -> str:
        return ", ".join(f"{k} {v}" for k, v in self.counts.items())

    def _line(self, text: str) -> None:
        try:
            print(text, file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed or broken stream must not stop the study
            pass


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, OSError, ValueError):
        return False
