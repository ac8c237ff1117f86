"""Reference and disturbance signals (docs/equations.md §1, §2) and the disturbance kinds.

Every signal is a deterministic function of time, so that an adaptive ODE
solver and MuJoCo's RK4 stages can evaluate it at any instant (a disturbance
is never frozen per step). The signals themselves are pure math (NumPy only).

Each disturbance kind has a config dataclass (derived from
:class:`DisturbanceConfig`: the common keys ``kind`` and ``on``) and a factory
``factory(sc) -> Disturbance``, registered in :data:`DISTURBANCES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from spa_mj.infra.registry import Registry
from spa_mj.infra.schema import Choice, Integer, Real, Section, key, kind_key

__all__ = [
    "SineReference",
    "Disturbance",
    "NoDisturbance",
    "SineDisturbance",
    "StepDisturbance",
    "NoiseDisturbance",
    "DISTURBANCES",
    "DisturbanceConfig",
    "NoDisturbanceConfig",
    "SineDisturbanceConfig",
    "StepDisturbanceConfig",
    "NoiseDisturbanceConfig",
    "AMPLITUDE_BOUND",
    "FREQUENCY_BOUND",
    "SEED_MAX",
]

#: Largest accepted ``|amplitude|`` of a reference or disturbance (only finiteness
#: matters: a huge value makes a diverged run, reported as such).
AMPLITUDE_BOUND = 1e300
#: Largest accepted frequency of a reference or disturbance, rad/s.
FREQUENCY_BOUND = 1e6
#: Largest accepted noise seed (the int64 range, what TOML can hold).
SEED_MAX = 2**63 - 1

#: ``disturbance.kind`` -> (config class, factory ``(sc) -> Disturbance``).
DISTURBANCES = Registry("disturbance.kind")


class SineReference:
    """Desired output ``xd(t) = A sin(w t)`` with its first four derivatives.

    Parameters
    ----------
    amplitude : float
        ``A`` in rad.
    frequency : float
        ``w`` in rad/s.
    """

    kind = "sine"

    def __init__(self, amplitude: float = 1.0, frequency: float = 1.0):
        self.amplitude = float(amplitude)
        self.frequency = float(frequency)

    def derivatives(self, t: float) -> tuple[float, float, float, float, float]:
        """Return ``(xd, xd', xd'', xd''', xd'''')`` at time ``t`` (s)."""
        A, w = self.amplitude, self.frequency
        sn = A * math.sin(w * t)
        cs = A * math.cos(w * t)
        w2 = w * w
        return sn, w * cs, -w2 * sn, -w2 * w * cs, w2 * w2 * sn


class Disturbance:
    """A torque disturbance ``d(t)`` in N m on one shaft.

    Attributes
    ----------
    on : {"drive", "load"}
        The shaft it acts on: ``"drive"`` enters ``x4'`` as ``d/Jd`` (the
        matched channel of the paper), ``"load"`` enters ``x2'`` as ``d/Jl``.
    breakpoints : tuple of float
        Times (s) where ``d`` is not smooth; an adaptive solver restarts there.
    """

    kind = "none"
    breakpoints: tuple[float, ...] = ()

    def __init__(self, on: str = "drive"):
        if on not in ("drive", "load"):
            raise ValueError(f"disturbance.on must be 'drive' or 'load', got {on!r}")
        self.on = on

    def value(self, t: float) -> float:
        """Torque at time ``t`` (s), N m."""
        return 0.0

    def split(self, t: float) -> tuple[float, float]:
        """Return ``(d_drive, d_load)`` at time ``t``, N m."""
        d = self.value(t)
        return (d, 0.0) if self.on == "drive" else (0.0, d)


class NoDisturbance(Disturbance):
    """``d(t) = 0``."""

    kind = "none"


class SineDisturbance(Disturbance):
    """``d(t) = amplitude sin(frequency t)``; the paper's ``d = sin t``."""

    kind = "sine"

    def __init__(self, amplitude: float = 1.0, frequency: float = 1.0, on: str = "drive"):
        super().__init__(on)
        self.amplitude = float(amplitude)
        self.frequency = float(frequency)

    def value(self, t: float) -> float:
        return self.amplitude * math.sin(self.frequency * t)


class StepDisturbance(Disturbance):
    """``d(t) = amplitude`` for ``t >= t_start``, 0 before."""

    kind = "step"

    def __init__(self, amplitude: float = 1.0, t_start: float = 1.0, on: str = "drive"):
        super().__init__(on)
        self.amplitude = float(amplitude)
        self.t_start = float(t_start)
        self.breakpoints = (self.t_start,)

    def value(self, t: float) -> float:
        return self.amplitude if t >= self.t_start else 0.0


class NoiseDisturbance(Disturbance):
    """Seeded Gaussian noise, linearly interpolated between samples.

    Samples ``n_k ~ N(0, amplitude^2)`` are drawn at ``t_k = k dt`` from
    ``numpy.random.default_rng(seed)``; between samples ``d(t)`` is the linear
    interpolation, so ``d`` is continuous and defined at every instant (an ODE
    solver and MuJoCo's RK4 stages see the same function). Past ``t_final`` the
    last sample is held.

    Parameters
    ----------
    amplitude : float
        Standard deviation of the samples, N m.
    dt : float
        Sample period, s.
    seed : int
        Seed of the generator.
    t_final : float
        Horizon the samples cover, s.
    """

    kind = "noise"

    def __init__(
        self,
        amplitude: float = 1.0,
        dt: float = 0.01,
        seed: int = 0,
        t_final: float = 20.0,
        on: str = "drive",
    ):
        super().__init__(on)
        self.amplitude = float(amplitude)
        self.dt = float(dt)
        self.seed = int(seed)
        n = int(math.ceil(t_final / self.dt)) + 2
        rng = np.random.default_rng(self.seed)
        self._samples = (self.amplitude * rng.standard_normal(n)).tolist()

    def value(self, t: float) -> float:
        if t <= 0.0:
            return self._samples[0]
        pos = t / self.dt
        i = int(pos)
        if i >= len(self._samples) - 1:
            return self._samples[-1]
        w = pos - i
        return (1.0 - w) * self._samples[i] + w * self._samples[i + 1]


# ------------------------------------------------------------- disturbance kinds

_AMPLITUDE = Real(-AMPLITUDE_BOUND, AMPLITUDE_BOUND)
_FREQUENCY = Real(0.0, FREQUENCY_BOUND)


@dataclass(frozen=True)
class DisturbanceConfig(Section):
    """``[disturbance]`` keys common to every kind: ``kind`` and ``on``."""

    section = "disturbance"

    kind: str = kind_key("", "the disturbance torque d(t) (one of the registered kinds)")
    on: str = key(
        "drive",
        Choice("drive", "load"),
        doc='shaft d acts on: "drive" (matched, enters x4\' as d/Jd) or "load" (unmatched, x2\' as d/Jl)',
    )


@dataclass(frozen=True)
class NoDisturbanceConfig(DisturbanceConfig):
    """``kind = "none"``: ``d = 0``."""

    kind: str = kind_key("none", "d(t) = 0")


@dataclass(frozen=True)
class SineDisturbanceConfig(DisturbanceConfig):
    """``kind = "sine"``: ``d = amplitude sin(frequency t)`` (the paper: ``sin t``)."""

    kind: str = kind_key("sine", "d(t) = amplitude sin(frequency t)")
    amplitude: float = key(1.0, _AMPLITUDE, unit="N m", doc="amplitude of d")
    frequency: float = key(1.0, _FREQUENCY, unit="rad/s", doc="angular frequency of d")


@dataclass(frozen=True)
class StepDisturbanceConfig(DisturbanceConfig):
    """``kind = "step"``: ``d = amplitude`` from ``t_start`` on."""

    kind: str = kind_key("step", "d(t) = amplitude for t >= t_start, 0 before")
    amplitude: float = key(1.0, _AMPLITUDE, unit="N m", doc="height of the step")
    t_start: float = key(1.0, Real(0.0, 1e5), unit="s", doc="time of the step")


@dataclass(frozen=True)
class NoiseDisturbanceConfig(DisturbanceConfig):
    """``kind = "noise"``: seeded Gaussian samples every ``dt``, linearly interpolated."""

    kind: str = kind_key("noise", "Gaussian samples every dt, linear in between (seeded, reproducible)")
    amplitude: float = key(1.0, Real(0.0, AMPLITUDE_BOUND), unit="N m", doc="standard deviation of the samples")
    dt: float = key(0.01, Real(1e-9, 1e3), unit="s", doc="sample period")
    seed: int = key(0, Integer(0, SEED_MAX), doc="seed of numpy.random.default_rng")


def make_no_disturbance(sc) -> NoDisturbance:
    """``d = 0`` on the configured shaft."""
    return NoDisturbance(sc.disturbance.on)


def make_sine_disturbance(sc) -> SineDisturbance:
    """The sine of ``[disturbance]``."""
    d = sc.disturbance
    return SineDisturbance(d.amplitude, d.frequency, d.on)


def make_step_disturbance(sc) -> StepDisturbance:
    """The step of ``[disturbance]``."""
    d = sc.disturbance
    return StepDisturbance(d.amplitude, d.t_start, d.on)


def make_noise_disturbance(sc) -> NoiseDisturbance:
    """The noise of ``[disturbance]``, samples covering ``[0, sim.t_final]``."""
    d = sc.disturbance
    return NoiseDisturbance(d.amplitude, d.dt, d.seed, sc.sim.t_final, d.on)


DISTURBANCES.register("none", NoDisturbanceConfig, make_no_disturbance)
DISTURBANCES.register("sine", SineDisturbanceConfig, make_sine_disturbance)
DISTURBANCES.register("step", StepDisturbanceConfig, make_step_disturbance)
DISTURBANCES.register("noise", NoiseDisturbanceConfig, make_noise_disturbance)
