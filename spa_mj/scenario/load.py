"""Reading a scenario: file or dict, ``--set`` overrides, strict validation.

Every problem raises :class:`~spa_mj.infra.errors.ScenarioError` with one line
naming where the value came from (the file, or ``--set KEY``) and the dotted
key. Validation is complete before anything runs: per-key checks (on the
fields), rules between keys, the work limits and building the controller.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from spa_mj.model import plant as _plant
from spa_mj.infra.errors import ScenarioError
from spa_mj.infra.registry import UnknownKind
from spa_mj.infra.schema import is_subsection, keys_of
from spa_mj.model.surface import routh_hurwitz
from spa_mj.infra.tomlfile import MAX_DEPTH, depth, read_toml
from spa_mj.scenario.limits import LIMITS, whole_multiple
from spa_mj.scenario.sections import PARAM_NAMES, SECTIONS, Scenario

__all__ = [
    "load_scenario",
    "scenario_from_dict",
    "apply_overrides",
    "parse_override",
    "check_scenario",
]

Override = str | tuple[str, Any]
_Flat = dict[str, tuple[Any, str]]  # dotted key -> (value, where it came from)


# ------------------------------------------------------------------ overrides


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``--set KEY=VALUE``.

    The value is TOML (``5``, ``[1, 2]``, ``"x"``, an inline table
    ``{kind = "lqr"}``), or a bare word taken as a string (``sim.engine=mujoco``).

    Raises
    ------
    ScenarioError
        No ``=``, an empty key, a value on several lines, an integer beyond
        Python's digit limit, nesting deeper than the limit.
    """
    if "=" not in text:
        raise ScenarioError(f"--set {text}: expected KEY=VALUE, e.g. sim.t_final=5")
    key, _, val = text.partition("=")
    key, val = key.strip(), val.strip()
    if not key or not all(part.strip() for part in key.split(".")):
        raise ScenarioError(f"--set {text}: expected a dotted KEY such as sim.t_final")
    if "\n" in val or "\r" in val:
        raise ScenarioError(f"--set {key}: the value must be on one line")
    try:
        value = tomllib.loads(f"v = {val}")["v"]
    except tomllib.TOMLDecodeError:
        value = val
    except RecursionError:
        raise ScenarioError(f"--set {key}: not accepted: nested deeper than {MAX_DEPTH}") from None
    except ValueError:
        raise ScenarioError(f"--set {key}: not accepted: an integer beyond Python's digit limit") from None
    if depth(value) >= MAX_DEPTH:
        raise ScenarioError(f"--set {key}: not accepted: nested deeper than {MAX_DEPTH}")
    return key, value


def _flatten(raw: dict, prefix: str, origin: str, out: _Flat) -> None:
    """``{"rbf": {"width": 3}}`` under ``controller`` -> ``controller.rbf.width``."""
    for k, v in raw.items():
        dotted = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            _flatten(v, dotted, origin, out)
        else:
            out[dotted] = (v, origin)


def _flat_file(raw: dict, where: str) -> _Flat:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: a scenario must be a table, got {type(raw).__name__}")
    flat: _Flat = {}
    _not_a_study_file(raw, where)
    for sec, body in raw.items():
        if sec not in SECTIONS:
            raise ScenarioError(f"{where}: unknown section [{sec}] (allowed: {', '.join(SECTIONS)})")
        if not isinstance(body, dict):
            raise ScenarioError(f"{where}: {sec} must be a table [{sec}], got {type(body).__name__}")
        if not body:
            flat[sec] = ({}, where)
        _flatten(body, sec, where, flat)
    return flat


def _apply(flat: _Flat, overrides: Iterable[Override] | None) -> None:
    """Apply overrides in order; a table value replaces everything under its key."""
    for item in overrides or ():
        key, value = parse_override(item) if isinstance(item, str) else item
        origin = f"--set {key}"
        sec = key.split(".")[0]
        if sec not in SECTIONS:
            raise ScenarioError(f"{origin}: unknown key '{key}' (sections: {', '.join(SECTIONS)}; spa-mj keys lists "
                                "every key)")
        for k in [k for k in flat if k == key or k.startswith(key + ".")]:
            del flat[k]
        if isinstance(value, dict) and value:
            _flatten(value, key, origin, flat)
        else:
            flat[key] = (value, origin)


def _unflatten(flat: _Flat) -> dict:
    out: dict = {}
    for dotted, (v, _) in flat.items():
        *heads, last = dotted.split(".")
        node = out
        for h in heads:
            node = node.setdefault(h, {})
        if not (isinstance(v, dict) and not v and last in node):
            node[last] = v
    return out


def apply_overrides(raw: dict, overrides: Iterable[Override] | None) -> dict:
    """Return the nested dict ``raw`` (file layout) with ``--set`` overrides applied.

    Each override is ``"KEY=VALUE"`` or an already parsed ``(key, value)``.
    A table value (``controller={kind = "lqr"}``) replaces the whole table.
    Keys are checked only for their section here; :func:`scenario_from_dict`
    checks the rest.
    """
    flat = _flat_file(raw, "<dict>")
    _apply(flat, overrides)
    return _unflatten(flat)


# ------------------------------------------------------------------ building


def _last_origin(items: _Flat, where: str) -> str:
    return next(reversed(items.values()))[1] if items else where


def _build(cls, items: _Flat, prefix: str, where: str, kind: str | None = None, registry=None,
           kind_origin: str = ""):
    """Validate ``items`` (keys relative to ``prefix``) into ``cls``."""
    fields = {f.name: f for f in keys_of(cls)}
    clean: dict[str, Any] = {}
    subs: dict[str, _Flat] = {}
    for rel, (v, origin) in items.items():
        head, _, rest = rel.partition(".")
        dotted = f"{prefix}.{rel}"
        f = fields.get(head)
        if f is None or (kind is not None and head == "kind"):
            raise ScenarioError(_unknown(origin, dotted, prefix, fields, kind, registry, kind_origin))
        if is_subsection(f):
            if rest:
                subs.setdefault(head, {})[rest] = (v, origin)
            elif isinstance(v, dict):
                subs.setdefault(head, {})
            else:
                raise ScenarioError(f"{origin}: {prefix}.{head} must be a table [{prefix}.{head}], got {v!r:.60}")
            continue
        if rest:
            raise ScenarioError(f"{origin}: {prefix}.{head} is a single value, not a table (got {dotted})")
        try:
            clean[head] = f.metadata["check"](v)
        except ValueError as exc:
            raise ScenarioError(f"{origin}: {dotted} {exc}") from None
    for head, sub in subs.items():
        clean[head] = _build(fields[head].metadata["section"], sub, f"{prefix}.{head}", where)
    try:
        return cls(**clean)
    except ScenarioError as exc:  # a rule between the section's own keys
        raise ScenarioError(f"{_last_origin(items, where)}: {exc}") from None


def _unknown(origin, dotted, prefix, fields, kind, registry, kind_origin="") -> str:
    allowed = ", ".join(n for n in fields if not (kind is not None and n == "kind"))
    if kind is None:
        return f"{origin}: unknown key '{dotted}' (allowed in [{prefix}]: {allowed}; see spa-mj keys {prefix})"
    name = dotted[len(prefix) + 1:].split(".")[0]
    owners = [k for k in registry.kinds() if name in {f.name for f in keys_of(registry.get(k).config)}]
    hint = f"; '{name}' belongs to kind {', '.join(repr(k) for k in owners)}" if owners else ""
    if kind_origin.startswith("--set") and kind_origin != origin:
        hint += f"; --set '{prefix}={{kind = \"{kind}\", ...}}' replaces the whole section"
    return (f"{origin}: unknown key '{dotted}' for {prefix}.kind = '{kind}' (allowed: kind, {allowed}{hint}; "
            f"see spa-mj keys {prefix})")


def _section(name: str, items: _Flat, where: str, plant=None):
    f = SECTIONS[name]
    meta = f.metadata
    if "table" in meta:
        return _build(meta["table"], items, name, where)
    if "nominal" in meta:
        checks = {g.name: g for g in keys_of(meta["nominal"]) if g.name in PARAM_NAMES}
        values = {}
        for rel, (v, origin) in items.items():
            if rel not in checks:
                raise ScenarioError(f"{origin}: unknown key '{name}.{rel}' (allowed in [{name}]: {', '.join(PARAM_NAMES)})")
            try:
                values[rel] = checks[rel].metadata["check"](v)
            except ValueError as exc:
                raise ScenarioError(f"{origin}: {name}.{rel} {exc}") from None
        return _plant.CMDParams(**{n: values.get(n, getattr(plant, n)) for n in PARAM_NAMES})
    registry = meta["registry"]
    kind_item = items.pop("kind", None)
    kind, origin = kind_item if kind_item else (f.default_factory().kind, where)
    if not isinstance(kind, str):
        raise ScenarioError(f"{origin}: {name}.kind must be a string, one of {', '.join(map(repr, registry.kinds()))}")
    try:
        cls = registry.get(kind).config
    except UnknownKind as exc:
        raise ScenarioError(f"{origin}: {exc}") from None
    return _build(cls, items, name, where, kind=kind, registry=registry, kind_origin=origin)


def _not_a_study_file(raw: dict, where: str) -> None:
    """Refuse a sweep or tuning file given where a scenario is expected, naming its command."""
    if any(k in raw for k in SECTIONS):
        return
    if any(k in raw for k in ("grid", "random")):
        raise ScenarioError(f"{where}: this is a sweep file, not a scenario: run it with spa-mj sweep {where}")
    if any(k in raw for k in ("space", "objective")):
        raise ScenarioError(f"{where}: this is a tuning file, not a scenario: run it with spa-mj tune {where}")


def scenario_from_dict(
    raw: dict, where: str = "<dict>", overrides: Iterable[Override] | None = None
) -> Scenario:
    """Validate a nested dict in the file's layout and resolve it to a :class:`Scenario`.

    Parameters
    ----------
    raw : dict
        Sections as tables (what a TOML file parses to).
    where : str
        The source, named in messages (a file name).
    overrides : iterable of str or (str, object), optional
        ``"KEY=VALUE"`` strings (``--set``) or parsed ``(key, value)`` pairs,
        applied in order; a table value replaces that whole table.

    Raises
    ------
    ScenarioError
        One line naming the source (file or ``--set KEY``) and the offending key.
    """
    flat = _flat_file(raw, where)
    _apply(flat, overrides)
    by_section: dict[str, _Flat] = {name: {} for name in SECTIONS}
    for dotted, item in flat.items():
        sec, _, rel = dotted.partition(".")
        if rel:
            by_section[sec][rel] = item
        elif not (isinstance(item[0], dict) and not item[0]):
            raise ScenarioError(f"{item[1]}: {sec} must be a table [{sec}], got {item[0]!r:.60}")
    built: dict[str, Any] = {}
    for name in SECTIONS:
        built[name] = _section(name, by_section[name], where, plant=built.get("plant"))
    sc = Scenario(**built, source=where)
    check_scenario(sc, where, {k: o for k, (_, o) in flat.items()})
    return sc


# ------------------------------------------------------------ rules and limits


def _limit(where: str, key: str, key_value: float, what: str, value: float, limit: str) -> None:
    if not value <= LIMITS[limit]:
        raise ScenarioError(
            f"{where}: {key} = {key_value:g} asks for {value:.3g} {what}, over the limit of "
            f"{LIMITS[limit]:g} ({limit}; spa-mj keys --limits lists them)"
        )


def check_scenario(sc: Scenario, where: str = "<scenario>", origins: dict[str, str] | None = None) -> None:
    """The rules between keys, the work limits, and a trial build of the controller.

    What an engine can run (sampled control on the analytic
    engine, MuJoCo step divisibility and the MuJoCo step limit) is not checked
    here but after assembly, by :func:`spa_mj.run.pipeline.validate`.

    Parameters
    ----------
    sc : Scenario
    where : str
        Named in messages for keys that were not given explicitly.
    origins : dict, optional
        Dotted key -> where it was given (file or ``--set KEY``).

    Raises
    ------
    ScenarioError
    """
    origins = origins or {}

    def at(*keys: str) -> str:
        """Where the first of ``keys`` that was given explicitly came from."""
        return next((origins[k] for k in keys if k in origins), where)

    c = sc.controller.c
    ok, reason = routh_hurwitz(c)
    if not ok:
        raise ScenarioError(
            f"{at('controller.c')}: controller.c = {list(c)} is not Hurwitz (λ³ + c3 λ² + c2 λ + c1): {reason}"
        )
    s = sc.sim
    if s.record_dt > s.t_final:
        raise ScenarioError(f"{at('sim.record_dt', 'sim.t_final')}: sim.record_dt = {s.record_dt:g} must divide "
                            f"sim.t_final = {s.t_final:g} into whole steps")
    _limit(at("sim.record_dt", "sim.t_final"), "sim.record_dt", s.record_dt,
           f"record points over sim.t_final = {s.t_final:g} s", s.t_final / s.record_dt, "record_points")
    if whole_multiple(s.t_final, s.record_dt) is None:
        raise ScenarioError(f"{at('sim.record_dt', 'sim.t_final')}: sim.record_dt = {s.record_dt:g} must divide "
                            f"sim.t_final = {s.t_final:g} into whole steps")
    if s.t_steady >= s.t_final:
        raise ScenarioError(f"{at('sim.t_steady', 'sim.t_final')}: sim.t_steady = {s.t_steady:g} must be < sim.t_final = {s.t_final:g}")
    over = f"over sim.t_final = {s.t_final:g} s"
    problem = sc.sensor.problem(s)
    if problem is not None:
        raise ScenarioError(f"{at('sensor.delay', 'sensor.velocity', 'sensor.noise_std', 'sim.control_mode')}: {problem}")
    if any(sc.sensor.std):
        period = s.control_period if s.control_mode == "sampled" else s.record_dt
        which = "sim.control_period" if s.control_mode == "sampled" else "sim.record_dt"
        _limit(at("sensor.noise_std", which, "sim.t_final"), which, period,
               f"sensor noise samples {over}", s.t_final / period, "noise_samples")
    dt = getattr(sc.disturbance, "dt", None)
    if dt is not None:
        _limit(at("disturbance.dt", "sim.t_final"), "disturbance.dt", dt,
               f"noise samples {over}", s.t_final / dt, "noise_samples")
    for name, w in (("reference", sc.reference.frequency), ("disturbance", getattr(sc.disturbance, "frequency", None))):
        if w is not None:
            _limit(at(f"{name}.frequency", "sim.t_final"), f"{name}.frequency", w,
                   f"periods {over}", w * s.t_final / (2 * math.pi), "cycles")
    for name in ("plant", "nominal"):
        p = sc.plant.params if name == "plant" else sc.nominal
        A = _plant.state_matrices(p)[0]
        f4 = _plant.f4(p)
        if not (np.all(np.isfinite(A)) and math.isfinite(f4) and f4 > 0.0):
            raise ScenarioError(f"{where}: [{name}] gives a model that is not finite (f4 = {f4:g})")
    _trial_controller(sc, at)


def _trial_controller(sc: Scenario, at) -> None:
    """Build the controller once, so that a factory failure is a bad input, not a crash."""
    from spa_mj.controllers import CONTROLLERS

    kind = sc.controller.kind
    try:
        factory = CONTROLLERS.get(kind).factory
    except UnknownKind as exc:
        raise ScenarioError(f"{at('controller.kind')}: {exc}") from None
    try:
        factory(sc, sc.reference.signal())
    except (ArithmeticError, ValueError) as exc:  # LinAlgError is a ValueError
        names = [f"controller.{f.name}" for f in keys_of(type(sc.controller)) if f.name != "kind"]
        keys = ", ".join(names)
        msg = (str(exc).strip().splitlines() or [exc.__class__.__name__])[0]
        raise ScenarioError(
            f"{at(*names, 'controller.kind')}: controller.kind = '{kind}' cannot be built from {keys}: "
            f"{exc.__class__.__name__}: {msg}"
        ) from None


def load_scenario(path: str | Path | None, overrides: Iterable[Override] | None = None) -> Scenario:
    """Load, validate and resolve a scenario file (``None``: the built-in defaults).

    Parameters
    ----------
    path : str, Path or None
        The TOML file (read with :func:`spa_mj.infra.tomlfile.read_toml`: size cap,
        regular files only, UTF-8 with an optional BOM).
    overrides : iterable of str or (str, object), optional
        As in :func:`scenario_from_dict`.

    Raises
    ------
    ScenarioError
        Missing or unreadable file, TOML syntax error, unknown key, a key of
        another kind, wrong type, out-of-range value, a broken rule between
        keys, a work limit; one line naming the file (or ``--set KEY``) and key.
    """
    if path is None:
        return scenario_from_dict({}, "<defaults>", overrides)
    p = Path(path)
    return scenario_from_dict(read_toml(p, "scenario file"), str(p), overrides)
