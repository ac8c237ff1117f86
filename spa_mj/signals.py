"""Reference and disturbance signals (CONTROL.md §1, §2).

Every signal is a deterministic function of time, so that an adaptive ODE
solver and MuJoCo's RK4 stages can evaluate it at any instant (a disturbance
is never frozen per step). Pure math: NumPy only.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "SineReference",
    "Disturbance",
    "NoDisturbance",
    "SineDisturbance",
    "StepDisturbance",
    "NoiseDisturbance",
]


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
