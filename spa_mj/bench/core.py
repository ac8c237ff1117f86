"""The measurement core of ``spa-mj bench``: two sides timed alternately, medians and ratios.

A shared machine's speed drifts over seconds (other jobs start and stop), so
a ratio of two costs measured one after the other can be wrong by more than
the effect it measures. :func:`measure_pair` therefore runs the two sides A
and B *alternately*, ``repeat`` rounds of ``A B`` (with ``swap``, every
other round ``B A``, so that neither side always runs first after the
other), and reports

* the median cost of each side (seconds per unit of work, e.g. per step);
* the median of the per-round ratios ``a_i / b_i`` (the headline figure: A
  and B of one round ran moments apart, under the same load);
* the ratio of the two medians, and the smallest and largest per-round ratio.

A side is a callable that does one block of work. It returns ``None`` (the
core times the call with ``clock``) or the seconds it measured itself (e.g.
an engine's ``record.wall_time_s``, which leaves out setup that the figure
must not count).
"""

from __future__ import annotations

import math
import os
import platform
import statistics
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

__all__ = ["Side", "Pair", "Plan", "PairResult", "Goal", "Figure", "measure_pair", "run_plan", "load_1min",
           "OtherCpu", "machine", "finite_or_none"]


@dataclass(frozen=True)
class Side:
    """One side of a comparison.

    Attributes
    ----------
    label : str
        What it is, for the table (e.g. ``"native"``, ``"bare mj_step"``).
    fn : callable () -> float or None
        One block of work; returns None (timed by the core) or its own
        measured duration in seconds.
    units : float
        Units of work per block (steps, evaluations, runs): costs are
        reported per unit.
    unit : str
        The unit's name (``"step"``, ``"evaluation"``, ``"run"``, ``"batch"``).
    """

    label: str
    fn: Callable[[], float | None]
    units: float = 1.0
    unit: str = "call"


@dataclass
class Pair:
    """Two sides ready to measure, built by a :class:`Plan`.

    Attributes
    ----------
    a, b : Side
        The figure is ``a / b`` (cost per unit).
    checks : list of callable () -> list of str
        Called after the rounds: notes for the table (what ran, and anything
        that makes the numbers meaningless, e.g. a run that diverged).
    close : callable, optional
        Releases what the sides hold (threads); called on every exit.
    """

    a: Side
    b: Side
    checks: list = field(default_factory=list)
    close: Callable[[], None] | None = None


@dataclass
class PairResult:
    """What :func:`measure_pair` measured.

    Attributes
    ----------
    a, b : list of float
        Seconds per unit of each round, in round order.
    order : list of str
        ``"A"``/``"B"`` in the order the timed blocks ran (warm-up excluded).
    ratios : list of float
        ``a[i] / b[i]`` per round (NaN where ``b[i]`` is 0).
    """

    a: list[float]
    b: list[float]
    order: list[str]
    ratios: list[float]

    @property
    def median_a(self) -> float:
        """Median seconds per unit of side A."""
        return statistics.median(self.a)

    @property
    def median_b(self) -> float:
        """Median seconds per unit of side B."""
        return statistics.median(self.b)

    @property
    def median_ratio(self) -> float:
        """Median of the per-round ratios ``a_i / b_i`` (the headline figure)."""
        finite = [r for r in self.ratios if math.isfinite(r)]
        return statistics.median(finite) if finite else math.nan

    @property
    def ratio_of_medians(self) -> float:
        """``median(a) / median(b)``."""
        mb = self.median_b
        return self.median_a / mb if mb > 0 else math.nan

    @property
    def ratio_range(self) -> tuple[float, float]:
        """Smallest and largest per-round ratio."""
        finite = [r for r in self.ratios if math.isfinite(r)]
        return (min(finite), max(finite)) if finite else (math.nan, math.nan)


def measure_pair(a: Side, b: Side, repeat: int, *, swap: bool = True, warmup: int = 1,
                 clock: Callable[[], float] = time.perf_counter) -> PairResult:
    """Time ``a`` and ``b`` alternately for ``repeat`` rounds.

    Parameters
    ----------
    a, b : Side
    repeat : int
        Rounds, >= 1; each round times one block of each side.
    swap : bool
        Run round ``i`` as ``B A`` when ``i`` is odd (``A B`` otherwise);
        False: ``A B`` every round.
    warmup : int
        Untimed ``A B`` blocks before the first round (JIT compilation,
        caches, the first touch of memory).
    clock : callable () -> float
        Seconds (``time.perf_counter``; tests pass a fake clock).

    Returns
    -------
    PairResult
    """
    if repeat < 1:
        raise ValueError("repeat must be >= 1")
    for _ in range(warmup):
        a.fn()
        b.fn()
    ta: list[float] = []
    tb: list[float] = []
    order: list[str] = []

    def timed(side: Side) -> float:
        t0 = clock()
        own = side.fn()
        t1 = clock()
        return (float(own) if own is not None else t1 - t0) / side.units

    for i in range(repeat):
        seq = ("B", "A") if swap and i % 2 == 1 else ("A", "B")
        for name in seq:
            (ta if name == "A" else tb).append(timed(a if name == "A" else b))
            order.append(name)
    ratios = [x / y if y > 0 else math.nan for x, y in zip(ta, tb)]
    return PairResult(ta, tb, order, ratios)


@dataclass(frozen=True)
class Goal:
    """A target for a ratio: ``ratio <op> value`` with ``op`` in ``"<="``, ``">="``."""

    op: str
    value: float

    def met(self, ratio: float) -> bool | None:
        """Whether ``ratio`` meets the goal (None when it is not a number)."""
        if not math.isfinite(ratio):
            return None
        return ratio <= self.value if self.op == "<=" else ratio >= self.value

    def __str__(self) -> str:
        return f"{self.op} {self.value:g}"


def finite_or_none(v):
    """``v`` as a float, or None when it is not a finite number (JSON has no NaN)."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


@dataclass
class Figure:
    """One measured ratio ``a / b`` with its sides, goal, load and notes.

    ``result`` is None when the figure could not be measured; ``error``
    then says why in one line.
    """

    key: str
    group: str
    title: str
    goal: Goal | None = None
    a: Side | None = None
    b: Side | None = None
    result: PairResult | None = None
    load: tuple[float, float] | None = None
    other_cpu: float | None = None
    notes: list[str] = field(default_factory=list)
    error: str | None = None
    warmup: int = 1

    @property
    def ratio(self) -> float:
        """The headline ratio (median of per-round ratios), NaN when not measured."""
        return self.result.median_ratio if self.result is not None else math.nan

    @property
    def met(self) -> bool | None:
        """Whether the goal is met; None without a goal or without a number."""
        return self.goal.met(self.ratio) if self.goal is not None else None

    def to_dict(self) -> dict:
        """Every figure as plain JSON values (None for anything not a finite number)."""
        r = self.result

        def side(s: Side | None, times) -> dict | None:
            if s is None:
                return None
            return {
                "label": s.label,
                "unit": s.unit,
                "units_per_block": finite_or_none(s.units),
                "median_s_per_unit": finite_or_none(statistics.median(times)) if times else None,
                "rounds_s_per_unit": [finite_or_none(t) for t in times],
            }

        lo, hi = r.ratio_range if r is not None else (math.nan, math.nan)
        return {
            "group": self.group,
            "title": self.title,
            "a": side(self.a, r.a if r else []),
            "b": side(self.b, r.b if r else []),
            "ratio": finite_or_none(self.ratio),
            "ratio_of_medians": finite_or_none(r.ratio_of_medians) if r else None,
            "ratio_min": finite_or_none(lo),
            "ratio_max": finite_or_none(hi),
            "rounds": len(r.a) if r else 0,
            "warmup": self.warmup,
            "order": "".join(r.order) if r else "",
            "goal": {"op": self.goal.op, "value": self.goal.value} if self.goal else None,
            "met": self.met,
            "load_1min": [finite_or_none(x) for x in self.load] if self.load else None,
            "other_cpu": finite_or_none(self.other_cpu),
            "notes": list(self.notes),
            "error": self.error,
        }


@dataclass(frozen=True)
class Plan:
    """A figure to measure: ``build() -> Pair`` is called only when it runs."""

    key: str
    group: str
    title: str
    build: Callable[[], Pair]
    goal: Goal | None = None
    warmup: int = 1
    """Untimed A B blocks before the rounds (0 where the sides time themselves past any setup)."""


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return f"{type(exc).__name__}: {text}"[:300]


def run_plan(plan: Plan, repeat: int, *, swap: bool = True,
             clock: Callable[[], float] = time.perf_counter) -> Figure:
    """Build and measure one figure (``plan.warmup`` warm-up blocks); the 1-min load is read
    before and after, and the CPU other processes used meanwhile (:class:`OtherCpu`).

    An exception while building or measuring does not propagate: the figure
    is returned unmeasured with ``error`` set to one line (KeyboardInterrupt
    does propagate).
    """
    fig = Figure(plan.key, plan.group, plan.title, plan.goal, warmup=plan.warmup)
    before = load_1min()
    meter = OtherCpu()
    try:
        pair = plan.build()
        fig.a, fig.b = pair.a, pair.b
        try:
            fig.result = measure_pair(pair.a, pair.b, repeat, swap=swap, warmup=plan.warmup, clock=clock)
            for check in pair.checks:
                fig.notes.extend(check())
        finally:
            if pair.close is not None:
                pair.close()
    except Exception as exc:  # one figure failing must not lose the others
        fig.result = None
        fig.error = _one_line(exc)
    fig.load = (before, load_1min())
    fig.other_cpu = meter.read()
    return fig


def load_1min() -> float:
    """The 1-minute load average (runnable processes), NaN where the OS has none."""
    try:
        return float(os.getloadavg()[0])
    except (OSError, AttributeError):
        return math.nan


class OtherCpu:
    """CPU time used by *other* processes since creation, in CPUs (0 = nobody else ran).

    The 1-min load average counts the bench itself (about 1 while it runs)
    and lags by a minute; this reads the machine's busy time from
    the system's counters (user, nice, system, irq, softirq, and steal: time a
    hypervisor gave to other guests; ``psutil.cpu_times``) and subtracts this
    process's own CPU time (``os.times``, all its threads), over the wall time
    elapsed; NaN where psutil cannot tell.
    """

    def __init__(self):
        self._t0 = time.monotonic()
        self._busy0 = _busy_seconds()
        self._own0 = _own_seconds()

    def read(self) -> float:
        """Average number of CPUs busy with other work since creation."""
        busy = _busy_seconds()
        wall = time.monotonic() - self._t0
        if not (math.isfinite(busy) and math.isfinite(self._busy0)) or wall <= 0:
            return math.nan
        return max(0.0, (busy - self._busy0) - (_own_seconds() - self._own0)) / wall


def _busy_seconds() -> float:
    try:
        import psutil

        c = psutil.cpu_times()
        return sum(getattr(c, k, 0.0) for k in ("user", "nice", "system", "irq", "softirq", "steal"))
    except (ImportError, OSError, AttributeError):
        return math.nan


def _own_seconds() -> float:
    t = os.times()
    return t.user + t.system


def _version(name: str) -> str | None:
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:  # not installed, or no metadata
        return None


def machine() -> dict:
    """CPU count, platform and the versions of what the figures depend on."""
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    from spa_mj import __version__

    return {
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "platform": platform.platform(),
        "processor": platform.machine(),
        "python": sys.version.split()[0],
        "spa_mj": __version__,
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "mujoco": _version("mujoco"),
        "numba": _version("numba"),
    }
