"""What the controller measures: encoders, additive noise, a delay (the ``[sensor]`` section).

The plant always evolves with its true state ``x = [θ2, θ2', θ1, θ1']``; the
controller is evaluated on the *measured* state that :class:`Sensor` makes of
it (docs/drive.md). The model, per measured signal:

* **Encoders** (``encoder_counts``, counts per revolution, one number for both
  shafts or ``[load, drive]``; 0: an exact angle). An encoder counter reports
  the whole number of counts the shaft has turned, so the measured angle is
  ``q floor(θ / q)`` with ``q = 2π / counts`` (floor, not round: the count
  changes when an edge is crossed; the measurement lags the angle by half a
  count on average). In code: ``floor(θ c) q`` with ``c = counts / (2π)``,
  the same two IEEE operations in Python and in the compiled callbacks.
* **Noise** (``noise_std``, one number for both angles or four numbers for
  ``[θ2, θ2', θ1, θ1']``; ``seed``): a Gaussian sample per signal added after
  the encoder, drawn once per *noise interval* and held over it, so that the
  measurement is a deterministic function of time, identical on both engines
  and both callback paths: the interval is ``sim.record_dt`` in continuous mode,
  ``sim.control_period`` in sampled mode (one fresh sample per control
  period). The samples are drawn in one go before the run
  (``numpy.random.default_rng(seed).standard_normal((n, 4))``, row ``k`` for
  ``[k P, (k + 1) P)``).
* **Velocities** (``velocity``): ``"exact"`` passes ``θ2'``, ``θ1'`` through
  (plus their noise, if any): the ideal velocity sensor of the paper, and what
  continuous mode can offer; ``"difference"`` (sampled mode only) measures
  them as backward differences of the measured angles over one control
  period, ``(θm_k - θm_{k-1}) / T``, what a drive computes from its encoder
  counts; at the first sample, when there is no earlier count, the initial
  velocities ``x0`` are used.
* **Delay** (``delay``, whole control periods, sampled mode only): the
  controller at sample ``k`` sees the measurement taken at sample ``k - delay``
  (before the first ``delay`` samples: the one taken at ``t = 0``).

:meth:`Sensor.measure` is the memoryless part (encoder and noise);
:class:`SampledReader` adds the delay and the differenced velocities at the
sample instants of sampled mode. An ideal sensor (no encoder, no noise, no
delay, exact velocities) returns ``x`` itself, so a run without ``[sensor]``
is the same computation as before the sensor existed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spa_mj.infra.schema import Choice, Either, Integer, ListOf, Real, Section, key

__all__ = ["SensorConfig", "Sensor", "SampledReader", "make_sensor", "MAX_COUNTS"]

#: Largest accepted counts per revolution (2^40: far beyond any encoder, and exact in a double).
MAX_COUNTS = 2**40
TWO_PI = 2.0 * math.pi

_COUNT = Integer(0, MAX_COUNTS)
_STD = Real(0.0, 1e6)


@dataclass(frozen=True)
class SensorConfig(Section):
    """``[sensor]``: how the controller measures the plant (docs/drive.md). Default: exact."""

    section = "sensor"

    encoder_counts: int | tuple[int, int] = key(
        0, Either(((int,), _COUNT), ((list, tuple), ListOf(_COUNT, n=2)), expected="an integer or [load, drive]"),
        unit="counts/rev",
        doc="encoder resolution quantising θ2 and θ1 (one number for both, or [load, drive]); "
            "measured angle = floor(θ counts / 2π) 2π / counts; 0: exact angle",
    )
    noise_std: float | tuple[float, float, float, float] = key(
        0.0, Either(((int, float), _STD), ((list, tuple), ListOf(_STD, n=4)),
                    expected="a number or a list of four [θ2, θ2', θ1, θ1']"),
        unit="rad (rad/s)",
        doc="standard deviation of additive Gaussian measurement noise: one number for both angles, or "
            "four for [θ2, θ2', θ1, θ1']; held over each record interval (continuous) or control period (sampled)",
    )
    seed: int = key(0, Integer(0, 2**63 - 1), doc="seed of the measurement noise")
    delay: int = key(0, Integer(0, 10_000), unit="control periods",
                     doc="measurement delay in whole control periods (sim.control_mode = \"sampled\" only)")
    velocity: str = key(
        "exact", Choice("exact", "difference"),
        doc='"exact": the velocities pass through (plus noise); "difference": backward differences of the '
            'measured angles over one control period (sampled mode only)',
    )

    @property
    def counts(self) -> tuple[int, int]:
        """``(load, drive)`` counts per revolution (0: exact)."""
        c = self.encoder_counts
        return (c, c) if isinstance(c, int) else (int(c[0]), int(c[1]))

    @property
    def std(self) -> tuple[float, float, float, float]:
        """Noise standard deviation of ``[θ2, θ2', θ1, θ1']``."""
        n = self.noise_std
        return (n, 0.0, n, 0.0) if isinstance(n, float) else tuple(float(v) for v in n)

    @property
    def ideal(self) -> bool:
        """True when the controller sees the true state."""
        return self.counts == (0, 0) and not any(self.std) and self.delay == 0 and self.velocity == "exact"

    def problem(self, sim) -> str | None:
        """Why these keys cannot run with the sim settings ``sim``, or None (one line, dotted keys)."""
        sampled = sim.control_mode == "sampled"
        if self.delay and not sampled:
            return (f"sensor.delay = {self.delay} needs sim.control_mode = 'sampled' "
                    "(a delay is a whole number of control periods)")
        if self.velocity == "difference":
            if not sampled:
                return ("sensor.velocity = 'difference' needs sim.control_mode = 'sampled' "
                        "(differences are taken over one control period)")
            if self.std[1] or self.std[3]:
                return ("sensor.noise_std: the velocity entries must be 0 with sensor.velocity = 'difference' "
                        "(the differenced velocities carry the angles' noise)")
        return None


class Sensor:
    """The memoryless measurement: encoders and held noise.

    Parameters
    ----------
    counts : (int, int)
        ``(load, drive)`` counts per revolution (0: exact angle).
    std : sequence of 4 float
        Noise standard deviation of ``[θ2, θ2', θ1, θ1']`` (rad, rad/s).
    seed : int
    period : float
        The noise interval ``P``, s (sim.record_dt continuous, sim.control_period sampled).
    t_final : float
        The run's length, s: the table holds ``floor(t_final / P) + 2`` rows.
    delay : int
        Control periods (sampled mode; see :class:`SampledReader`).
    velocity : {"exact", "difference"}

    Attributes
    ----------
    ideal : bool
        No encoder, no noise, no delay, exact velocities: :meth:`measure` returns ``x``.
    memoryless : bool
        No delay and exact velocities: :meth:`measure` is the whole sensor.
    quantises, noisy : bool
    c, q : (float, float)
        ``counts / 2π`` and ``2π / counts`` for the load and the drive (0 when exact).
    """

    def __init__(self, counts=(0, 0), std=(0.0, 0.0, 0.0, 0.0), seed: int = 0, period: float = 1e-3,
                 t_final: float = 0.0, delay: int = 0, velocity: str = "exact"):
        self.counts = (int(counts[0]), int(counts[1]))
        self.std = tuple(float(v) for v in std)
        self.seed = int(seed)
        self.period = float(period)
        self.delay = int(delay)
        self.velocity = str(velocity)
        self.c = tuple(n / TWO_PI if n else 0.0 for n in self.counts)
        self.q = tuple(TWO_PI / n if n else 0.0 for n in self.counts)
        self.quantises = self.counts != (0, 0)
        self.noisy = any(self.std)
        self.memoryless = self.delay == 0 and self.velocity == "exact"
        self.ideal = self.memoryless and not (self.quantises or self.noisy)
        self._inv_period = 1.0 / self.period
        if self.noisy:
            rows = int(math.floor(float(t_final) / self.period)) + 2
            draw = np.random.default_rng(self.seed).standard_normal((rows, 4))
            self.table = draw * np.asarray(self.std)
        else:
            self.table = np.zeros((1, 4))

    def index(self, t: float) -> int:
        """The noise row in effect at ``t`` (s): ``floor(t / P)``, to 1e-7 of an interval.

        The tolerance makes a grid or sample instant ``k P`` (computed with
        round-off) fall into its own row ``k``; integrator stages lie at least
        half a timestep from the next instant.
        """
        k = int(math.floor(t * self._inv_period + 1e-7))
        return min(max(k, 0), self.table.shape[0] - 1)

    def quantise(self, theta: float, shaft: int) -> float:
        """Encoder reading of ``theta`` (rad) on ``shaft`` 0 (load) or 1 (drive)."""
        c = self.c[shaft]
        if not c:
            return theta
        v = theta * c
        if -4.5e15 < v < 4.5e15:
            return math.floor(v) * self.q[shaft]
        return v * self.q[shaft]  # already whole (or NaN, inf): what floor(v) q gives in compiled code

    def measure(self, t: float, x, k: int | None = None):
        """The measured ``[θ2, θ2', θ1, θ1']`` at time ``t`` for the true state ``x``.

        ``k`` forces the noise row (an engine integrating one noise interval
        at a time); default :meth:`index`. Returns ``x`` itself for an ideal sensor.
        """
        if self.ideal:
            return x
        x1, x2, x3, x4 = (float(v) for v in x)
        if self.quantises:
            x1 = self.quantise(x1, 0)
            x3 = self.quantise(x3, 1)
        if self.noisy:
            n = self.table[self.index(t) if k is None else k]
            x1 += float(n[0])
            x2 += float(n[1])
            x3 += float(n[2])
            x4 += float(n[3])
        return np.array([x1, x2, x3, x4])

    def reader(self, T: float, x0) -> "SampledReader":
        """The stateful reader of sampled mode (delay, differenced velocities)."""
        return SampledReader(self, T, x0)


class SampledReader:
    """Sampled mode's measurement at the sample instants ``t_k = k T``: delay and differences.

    Parameters
    ----------
    sensor : Sensor
    T : float
        Control period, s.
    x0 : array (4,)
        The initial state (its velocities are the first differenced reading).
    """

    def __init__(self, sensor: Sensor, T: float, x0):
        self.sensor = sensor
        self.T = float(T)
        self.x0 = np.asarray(x0, dtype=float)
        self.prev = None
        self.buffer: list = []

    def read(self, k: int, x) -> np.ndarray:
        """What the controller sees at sample ``k`` for the true state ``x`` there."""
        s = self.sensor
        m = np.array(s.measure(k * self.T, x, s.index(k * self.T)), dtype=float)
        if s.velocity == "difference":
            if self.prev is None:
                m[1], m[3] = self.x0[1], self.x0[3]
            else:
                m[1] = (m[0] - self.prev[0]) / self.T
                m[3] = (m[2] - self.prev[1]) / self.T
            self.prev = (m[0], m[2])
        if not s.delay:
            return m
        self.buffer.append(m)
        if len(self.buffer) > s.delay + 1:
            self.buffer.pop(0)
        return self.buffer[0]


def make_sensor(config: SensorConfig, sim) -> Sensor:
    """The :class:`Sensor` of ``[sensor]`` for the sim settings ``sim``."""
    sampled = sim.control_mode == "sampled"
    period = sim.control_period if sampled else sim.record_dt
    return Sensor(config.counts, config.std, config.seed, period, sim.t_final, config.delay, config.velocity)
