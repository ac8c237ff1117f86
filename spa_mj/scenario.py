"""One closed-loop run: dataclasses, TOML loading, strict validation, TOML writing.

The file format is the contract of INTERFACES.md. Every key is optional and
defaults to the paper's value; an unknown key, a wrong type or an
out-of-range value raises :class:`ScenarioError`, whose one-line message
names the file and the dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from .errors import ScenarioError
from .controllers.lqr import DEFAULT_Q, DEFAULT_R
from .controllers.pid import DEFAULT_GAINS
from .plant import PAPER, CMDParams, Plant
from .rbf import N_INPUTS, PAPER_CENTERS, PAPER_WIDTH
from .surface import routh_hurwitz
from .tomlfile import read_toml

__all__ = [
    "ScenarioError",
    "PlantConfig",
    "ReferenceConfig",
    "DisturbanceConfig",
    "RBFConfig",
    "ControllerConfig",
    "SimConfig",
    "Scenario",
    "load_scenario",
    "scenario_from_dict",
    "apply_overrides",
    "to_toml",
]

PARAM_NAMES = ("Jd", "Jl", "c11", "c12", "gr", "k")


# ----------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``: the physical CMD (what is simulated). SI units, radians."""

    Jd: float = PAPER.Jd
    Jl: float = PAPER.Jl
    c11: float = PAPER.c11
    c12: float = PAPER.c12
    gr: float = PAPER.gr
    k: float = PAPER.k
    drive_friction: float = 0.0
    load_friction: float = 0.0
    backlash: float = 0.0

    @property
    def params(self) -> CMDParams:
        """The linear part as :class:`~spa_mj.plant.CMDParams`."""
        return CMDParams(**{n: getattr(self, n) for n in PARAM_NAMES})

    @property
    def model(self) -> Plant:
        """The complete simulated plant (linear part, backlash, friction)."""
        return Plant(self.params, self.backlash, self.drive_friction, self.load_friction)


@dataclass(frozen=True)
class ReferenceConfig:
    """``[reference]``: ``xd = amplitude sin(frequency t)``."""

    kind: str = "sine"
    amplitude: float = 1.0
    frequency: float = 1.0


@dataclass(frozen=True)
class DisturbanceConfig:
    """``[disturbance]``: a torque on one shaft (N m).

    ``t_start`` (s) is the step time of ``kind = "step"``; ``dt`` (s) the sample
    period of ``kind = "noise"`` (standard deviation ``amplitude``, linear
    interpolation between samples, generator seeded by ``seed``).
    """

    kind: str = "sine"
    amplitude: float = 1.0
    frequency: float = 1.0
    on: str = "drive"
    seed: int = 0
    t_start: float = 1.0
    dt: float = 0.01


@dataclass(frozen=True)
class RBFConfig:
    """``[controller.rbf]``: centres ``a_j``, widths ``b_j``, input scaling ``σ``."""

    centers: tuple[float, ...] = PAPER_CENTERS
    width: float | tuple[float, ...] = PAPER_WIDTH
    input_scale: str | tuple[float, ...] = "literal"

    @property
    def max_width(self) -> float:
        return max(self.width) if isinstance(self.width, tuple) else float(self.width)


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``; LQR keys ``lqr_q`` (diag Q) and ``lqr_r``; PID keys
    ``kp``, ``ki``, ``kd``, ``tau_d`` (see README for units and defaults)."""

    kind: str = "spa"
    c: tuple[float, float, float] = (27.0, 27.0, 9.0)
    eps: float = 0.1
    gamma: float = 10.0
    eta: float = 10.0
    a: float = 1.0
    phi0: float = 0.0
    lqr_q: tuple[float, float, float, float] = DEFAULT_Q
    lqr_r: float = DEFAULT_R
    kp: float = DEFAULT_GAINS[0]
    ki: float = DEFAULT_GAINS[1]
    kd: float = DEFAULT_GAINS[2]
    tau_d: float = DEFAULT_GAINS[3]
    rbf: RBFConfig = field(default_factory=RBFConfig)


@dataclass(frozen=True)
class SimConfig:
    """``[sim]``. ``method``, ``rtol``, ``atol`` set the analytic engine's SciPy
    solver; ``divergence_bound`` is the ``max |x_i|`` beyond which a run is
    declared diverged (both engines)."""

    engine: str = "analytic"
    t_final: float = 20.0
    x0: tuple[float, float, float, float] = (0.5, 0.0, 0.0, 0.0)
    record_dt: float = 0.001
    t_steady: float = 10.0
    timestep: float = 1e-5
    integrator: str = "Euler"
    control_mode: str = "continuous"
    control_period: float = 0.001
    method: str = "Radau"
    rtol: float = 1e-8
    atol: float = 1e-10
    divergence_bound: float = 1e6


@dataclass(frozen=True)
class Scenario:
    """A fully resolved scenario. ``nominal`` already holds ``[plant]``'s values
    where the file left them out; ``source`` is the file it came from."""

    plant: PlantConfig = field(default_factory=PlantConfig)
    nominal: CMDParams = field(default_factory=CMDParams)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    source: str = "<defaults>"

    def replace(self, **sections) -> "Scenario":
        """Return a copy with whole sections replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict[str, Any]:
        """Nested plain dict in the file's layout (what :func:`to_toml` writes)."""
        out = {}
        for name in ("plant", "nominal", "reference", "disturbance", "controller", "sim"):
            d = dataclasses.asdict(getattr(self, name))
            out[name] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
        rbf = out["controller"].pop("rbf")
        out["controller"]["rbf"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in rbf.items()}
        return out


# ------------------------------------------------------------------ validators

Check = Callable[[Any], Any]  # returns the cleaned value or raises ValueError


def _number(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"must be a number, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"must be finite, got {v}")
    return v


def _positive(v) -> float:
    v = _number(v)
    if not v > 0.0:
        raise ValueError(f"must be > 0, got {v:g}")
    return v


def _nonneg(v) -> float:
    v = _number(v)
    if v < 0.0:
        raise ValueError(f"must be >= 0, got {v:g}")
    return v


def _integer(v) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"must be an integer, got {type(v).__name__} {v!r}")
    return v


def _choice(*allowed: str) -> Check:
    def check(v):
        if not isinstance(v, str):
            raise ValueError(f"must be a string, one of {', '.join(allowed)}; got {v!r}")
        if v not in allowed:
            raise ValueError(f"must be one of {', '.join(repr(a) for a in allowed)}, got {v!r}")
        return v

    return check


def _list(n: int | None, elem: Check) -> Check:
    def check(v):
        if not isinstance(v, list):
            raise ValueError(f"must be a list{f' of {n} numbers' if n else ''}, got {type(v).__name__} {v!r}")
        if n is not None and len(v) != n:
            raise ValueError(f"must have {n} entries, got {len(v)}")
        if n is None and len(v) == 0:
            raise ValueError("must not be empty")
        out = []
        for i, e in enumerate(v):
            try:
                out.append(elem(e))
            except ValueError as exc:
                raise ValueError(f"entry {i}: {exc}") from None
        return tuple(out)

    return check


def _width(v):
    if isinstance(v, list):
        return _list(None, _positive)(v)
    return _positive(v)


def _input_scale(v):
    if isinstance(v, str):
        return _choice("literal", "auto")(v)
    if isinstance(v, list):
        return _list(N_INPUTS, _positive)(v)
    raise ValueError(f"must be 'literal', 'auto' or a list of {N_INPUTS} numbers > 0, got {v!r}")


_PARAM_CHECKS = {n: _positive for n in PARAM_NAMES}

SCHEMA: dict[str, dict[str, Check]] = {
    "plant": {
        **_PARAM_CHECKS,
        "drive_friction": _nonneg,
        "load_friction": _nonneg,
        "backlash": _nonneg,
    },
    "nominal": dict(_PARAM_CHECKS),
    "reference": {"kind": _choice("sine"), "amplitude": _number, "frequency": _nonneg},
    "disturbance": {
        "kind": _choice("none", "sine", "step", "noise"),
        "amplitude": _number,
        "frequency": _nonneg,
        "on": _choice("drive", "load"),
        "seed": _integer,
        "t_start": _nonneg,
        "dt": _positive,
    },
    "controller": {
        "kind": _choice("spa", "full_rbf", "ideal", "lqr", "pid"),
        "c": _list(3, _number),
        "eps": _positive,
        "gamma": _positive,
        "eta": _positive,
        "a": _positive,
        "phi0": _nonneg,
        "lqr_q": _list(4, _nonneg),
        "lqr_r": _positive,
        "kp": _number,
        "ki": _number,
        "kd": _number,
        "tau_d": _positive,
    },
    "controller.rbf": {"centers": _list(None, _number), "width": _width, "input_scale": _input_scale},
    "sim": {
        "engine": _choice("analytic", "mujoco"),
        "t_final": _positive,
        "x0": _list(4, _number),
        "record_dt": _positive,
        "t_steady": _nonneg,
        "timestep": _positive,
        "integrator": _choice("Euler", "implicitfast", "RK4"),
        "control_mode": _choice("continuous", "sampled"),
        "control_period": _positive,
        "method": _choice("Radau", "BDF", "LSODA"),
        "rtol": _positive,
        "atol": _positive,
        "divergence_bound": _positive,
    },
}


def _is_multiple(a: float, b: float) -> bool:
    """True when ``a`` is an integer multiple of ``b`` to 1e-9 relative."""
    n = round(a / b)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(abs(a), b)


# --------------------------------------------------------------------- loading


def _flatten(raw: dict, where: str) -> dict[str, Any]:
    """``{"sim": {"t_final": 5}} -> {"sim.t_final": 5}``, refusing unknown sections."""
    flat: dict[str, Any] = {}
    for sec, body in raw.items():
        if sec not in ("plant", "nominal", "reference", "disturbance", "controller", "sim"):
            raise ScenarioError(f"{where}: unknown section [{sec}] (allowed: plant, nominal, reference, disturbance, controller, sim)")
        if not isinstance(body, dict):
            raise ScenarioError(f"{where}: {sec} must be a table [{sec}], got {body!r}")
        for key, val in body.items():
            if sec == "controller" and key == "rbf":
                if not isinstance(val, dict):
                    raise ScenarioError(f"{where}: controller.rbf must be a table [controller.rbf]")
                for k2, v2 in val.items():
                    flat[f"controller.rbf.{k2}"] = v2
            else:
                flat[f"{sec}.{key}"] = val
    return flat


def _check_key(dotted: str, where: str) -> tuple[str, str]:
    sec, _, key = dotted.rpartition(".")
    if sec not in SCHEMA:
        raise ScenarioError(f"{where}: unknown key '{dotted}'")
    if key not in SCHEMA[sec]:
        allowed = ", ".join(SCHEMA[sec])
        raise ScenarioError(f"{where}: unknown key '{dotted}' (allowed in [{sec}]: {allowed})")
    return sec, key


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``--set KEY=VALUE``: the value is TOML (``5``, ``[1, 2]``, ``"x"``),
    or a bare word taken as a string (``sim.engine=mujoco``)."""
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected KEY=VALUE, e.g. sim.t_final=5")
    key, _, val = text.partition("=")
    key, val = key.strip(), val.strip()
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    return key, value


def apply_overrides(flat: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return ``flat`` updated with ``--set`` overrides (keys checked)."""
    out = dict(flat)
    for text in overrides or ():
        key, value = parse_override(text)
        _check_key(key, f"--set {key}")
        out[key] = value
    return out


def scenario_from_dict(raw: dict, where: str = "<dict>", overrides: list[str] | None = None) -> Scenario:
    """Validate a nested dict in the file's layout and resolve it to a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        One line naming ``where`` and the offending key.
    """
    flat = _flatten(raw, where)
    for dotted in flat:
        _check_key(dotted, where)
    flat = apply_overrides(flat, overrides or [])

    clean: dict[str, dict[str, Any]] = {sec: {} for sec in SCHEMA}
    for dotted, val in flat.items():
        sec, key = _check_key(dotted, where)
        try:
            clean[sec][key] = SCHEMA[sec][key](val)
        except ValueError as exc:
            raise ScenarioError(f"{where}: {dotted} {exc}") from None

    plant = PlantConfig(**clean["plant"])
    nominal = CMDParams(**{n: clean["nominal"].get(n, getattr(plant, n)) for n in PARAM_NAMES})
    rbf = RBFConfig(**clean["controller.rbf"])
    ctrl = ControllerConfig(**clean["controller"], rbf=rbf)
    sc = Scenario(
        plant=plant,
        nominal=nominal,
        reference=ReferenceConfig(**clean["reference"]),
        disturbance=DisturbanceConfig(**clean["disturbance"]),
        controller=ctrl,
        sim=SimConfig(**clean["sim"]),
        source=where,
    )
    _cross_checks(sc, where)
    return sc


def _cross_checks(sc: Scenario, where: str) -> None:
    ok, reason = routh_hurwitz(sc.controller.c)
    if not ok:
        raise ScenarioError(
            f"{where}: controller.c = {list(sc.controller.c)} is not Hurwitz "
            f"(λ³ + c3 λ² + c2 λ + c1): {reason}"
        )
    rbf = sc.controller.rbf
    if isinstance(rbf.width, tuple) and len(rbf.width) != len(rbf.centers):
        raise ScenarioError(
            f"{where}: controller.rbf.width has {len(rbf.width)} entries but controller.rbf.centers has {len(rbf.centers)}"
        )
    s = sc.sim
    if s.record_dt > s.t_final or not _is_multiple(s.t_final, s.record_dt):
        raise ScenarioError(f"{where}: sim.record_dt = {s.record_dt:g} must divide sim.t_final = {s.t_final:g} into whole steps")
    if s.t_steady >= s.t_final:
        raise ScenarioError(f"{where}: sim.t_steady = {s.t_steady:g} must be < sim.t_final = {s.t_final:g}")
    if s.engine == "mujoco":
        if s.timestep > s.record_dt or not _is_multiple(s.record_dt, s.timestep):
            raise ScenarioError(f"{where}: sim.timestep = {s.timestep:g} must divide sim.record_dt = {s.record_dt:g} into whole steps (mujoco engine)")
        if s.control_mode == "sampled" and (
            s.control_period < s.timestep or not _is_multiple(s.control_period, s.timestep)
        ):
            raise ScenarioError(
                f"{where}: sim.control_period = {s.control_period:g} must be a whole number of sim.timestep = {s.timestep:g}"
            )
    if s.engine == "analytic":
        if sc.plant.drive_friction > 0 or sc.plant.load_friction > 0:
            raise ScenarioError(
                f"{where}: plant.drive_friction/load_friction need sim.engine = 'mujoco' "
                "(the analytic engine has no Coulomb friction)"
            )
        if s.control_mode != "continuous":
            raise ScenarioError(f"{where}: sim.control_mode = 'sampled' needs sim.engine = 'mujoco'")
    if s.atol >= 1.0 or s.rtol >= 1.0:
        raise ScenarioError(f"{where}: sim.rtol and sim.atol must be < 1")


def load_scenario(path: str | Path | None, overrides: list[str] | None = None) -> Scenario:
    """Load, validate and resolve a scenario file (``None``: the built-in defaults).

    Raises
    ------
    ScenarioError
        Missing or unreadable file, TOML syntax error, unknown key, wrong type,
        out-of-range value; one line naming the file and key.
    """
    if path is None:
        return scenario_from_dict({}, "<defaults>", overrides)
    p = Path(path)
    return scenario_from_dict(read_toml(p, "scenario file"), str(p), overrides)


# --------------------------------------------------------------------- writing


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(sc: Scenario) -> str:
    """The fully resolved scenario as TOML; :func:`load_scenario` reads it back equal."""
    d = sc.to_dict()
    lines = [f"# resolved scenario (source: {sc.source})"]
    for sec in ("plant", "nominal", "reference", "disturbance", "controller", "sim"):
        body = dict(d[sec])
        rbf = body.pop("rbf", None)
        lines.append(f"\n[{sec}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
        if rbf is not None:
            lines.append("\n[controller.rbf]")
            lines += [f"{k} = {_toml_value(v)}" for k, v in rbf.items()]
    return "\n".join(lines) + "\n"
