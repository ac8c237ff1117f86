"""A sweep file's design: the points of a ``[grid]`` or of a seeded ``[random]`` draw.

``[grid]`` maps dotted keys to non-empty lists of values (the full factorial
product, the last key varying fastest). ``[random]`` holds ``n``, ``seed`` and
one distribution per dotted key (docs/studies.md#distributions)::

    "plant.k" = [6.0, 11.0]                      # uniform on [lo, hi]
    "plant.Jl" = {mean = 0.3575, std = 0.02}     # normal
    "plant.backlash" = {low = 1e-4, high = 1e-2} # loguniform: log x uniform, 0 < low <= high

The values are drawn with ``numpy.random.default_rng(seed)``, key after key
in the order written, ``n`` values per key, so the same file always gives the
same points (and a uniform key draws what it did before distributions
existed). A drawn value a key does not accept (a normal draw below a key's
lower bound) is refused with the point and the key, exit 2.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from spa_mj.infra.errors import ScenarioError

__all__ = ["MAX_POINTS", "MAX_SEED", "grid_points", "random_points", "base_and_set", "read_base", "study_identity",
           "DISTRIBUTIONS"]

MAX_POINTS = 10_000
"""Largest number of points one sweep may ask for (grid product or ``random.n``)."""
MAX_SEED = 2**64
DISTRIBUTIONS = ("uniform [lo, hi]", "normal {mean, std}", "loguniform {low, high}")


def _show(v) -> str:
    """A value as it reads in a sweep file (TOML-like), for messages."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_show(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_show(e)}" for k, e in v.items()) + "}"
    return str(v)


def _brief_value(v) -> str:
    text = _show(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def base_and_set(p: Path, raw: dict, what: str) -> tuple[str | None, dict]:
    """A study file's ``base`` (a scenario file relative to it, or None) and ``[set]``, checked.

    ``what`` names the file in the messages (``"sweep file"``, ``"tuning file"``).
    """
    base = raw.get("base")
    if base is not None and (not isinstance(base, str) or not base):
        raise ScenarioError(f"{p}: base must be a path string (a scenario file relative to the {what})")
    fixed = raw.get("set", {})
    if not isinstance(fixed, dict):
        raise ScenarioError(f"{p}: set must be a table [set] of \"dotted.key\" = value")
    return base, fixed


def read_base(p: Path, base: str | None) -> tuple[dict, str]:
    """The tables of the study file ``p``'s base scenario (``{}``: the built-in defaults) and
    where they come from, for messages. A base that cannot be read is reported with the
    study file that names it."""
    from spa_mj.infra.tomlfile import read_toml

    base_path = p.parent / base if base else None
    try:
        base_raw = read_toml(base_path, "scenario file") if base_path else {}
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: base = {json.dumps(base)[:200]}: {exc}") from None
    return base_raw, str(base_path) if base_path else "<defaults>"


def study_identity(base_raw: dict, fixed: dict, keys) -> str:
    """What makes two study files the same study: 16 hex digits of the SHA-256 of the base
    scenario's tables, the ``[set]`` and the varied keys (sorted). The values of the design
    are not part of it, so that a grid extended or a random draw enlarged resumes."""
    import hashlib

    text = json.dumps({"base": base_raw, "set": fixed, "keys": sorted(map(str, keys))}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def _number(v) -> float | None:
    """``v`` as a finite float, None if it is not a finite real number."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:  # an integer beyond float range
        return None
    return f if math.isfinite(f) else None


def grid_points(p: Path, grid) -> tuple[list[dict], dict]:
    """The points of ``[grid]`` and the design ``{"kind": "grid", "keys", "values"}``."""
    if not isinstance(grid, dict):
        raise ScenarioError(f"{p}: grid must be a table [grid] of \"dotted.key\" = [values], got {type(grid).__name__}")
    size = 1
    for key, vals in grid.items():
        if isinstance(vals, dict):
            raise ScenarioError(f"{p}: grid.{key} must be a list of values, got a table "
                                f"(quote dotted keys: \"{key}.name\" = [...])")
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f"{p}: grid.{key} must be a non-empty list of values")
        size *= len(vals)
        if size > MAX_POINTS:
            total = math.prod(len(v) if isinstance(v, list) else 1 for v in grid.values())
            raise ScenarioError(f"{p}: the grid has {total} points, more than the limit of {MAX_POINTS} per sweep")
    points = [{}]
    for key, vals in grid.items():
        points = [{**pt, key: v} for pt in points for v in vals]
    return points, {"kind": "grid", "keys": list(grid), "values": {k: list(v) for k, v in grid.items()}}


def _distribution(p: Path, key: str, spec) -> dict:
    """One ``[random]`` entry as ``{"dist": ..., parameters}``, validated."""
    bad = f"{p}: random.{key} must be [lo, hi] (uniform), {{mean = .., std = ..}} (normal) or " \
          f"{{low = .., high = ..}} (loguniform)"
    if isinstance(spec, list):
        vals = [_number(v) for v in spec] if len(spec) == 2 else [None]
        if None in vals or not vals[0] <= vals[1] or not math.isfinite(vals[1] - vals[0]):
            raise ScenarioError(f"{p}: random.{key} must be [lo, hi], finite numbers with lo <= hi, "
                                f"got {_brief_value(spec)}")
        return {"dist": "uniform", "lo": vals[0], "hi": vals[1]}
    if not isinstance(spec, dict):
        raise ScenarioError(f"{bad}, got {_brief_value(spec)}")
    names = set(spec)
    if names == {"mean", "std"}:
        mean, std = _number(spec["mean"]), _number(spec["std"])
        if mean is None or std is None or std < 0:
            raise ScenarioError(f"{p}: random.{key}: normal needs a finite mean and a finite std >= 0, "
                                f"got {_brief_value(spec)}")
        return {"dist": "normal", "mean": mean, "std": std}
    if names == {"low", "high"}:
        low, high = _number(spec["low"]), _number(spec["high"])
        if low is None or high is None or not 0 < low <= high:
            raise ScenarioError(f"{p}: random.{key}: loguniform needs finite 0 < low <= high, "
                                f"got {_brief_value(spec)}")
        return {"dist": "loguniform", "low": low, "high": high}
    raise ScenarioError(f"{bad}, got a table with {', '.join(sorted(map(str, names)))[:80] or 'no keys'}")


def _draw(rng: np.random.Generator, d: dict, n: int) -> np.ndarray:
    if d["dist"] == "uniform":
        return rng.uniform(d["lo"], d["hi"], size=n)
    if d["dist"] == "normal":
        return rng.normal(d["mean"], d["std"], size=n)
    lo, hi = math.log(d["low"]), math.log(d["high"])
    return np.clip(np.exp(rng.uniform(lo, hi, size=n)), d["low"], d["high"])


def random_points(p: Path, rnd) -> tuple[list[dict], dict]:
    """The points of ``[random]`` and the design ``{"kind": "random", "keys", "n",
    "seed", "distributions"}``."""
    if not isinstance(rnd, dict):
        raise ScenarioError(f"{p}: random must be a table [random] with n, seed and \"dotted.key\" = [lo, hi]")
    rnd = dict(rnd)
    n, seed = rnd.pop("n", None), rnd.pop("seed", 0)
    if not _is_int(n) or n < 1:
        raise ScenarioError(f"{p}: random.n must be an integer >= 1, got {n!r}"[:200])
    if n > MAX_POINTS:
        raise ScenarioError(f"{p}: random.n = {n} is more than the limit of {MAX_POINTS} points per sweep"[:200])
    if not _is_int(seed) or not 0 <= seed < MAX_SEED:
        raise ScenarioError(f"{p}: random.seed must be an integer from 0 to 2**64 - 1, got {seed!r}"[:200])
    dists = {key: _distribution(p, key, spec) for key, spec in rnd.items()}
    rng = np.random.default_rng(seed)
    draws = {k: _draw(rng, d, n) for k, d in dists.items()}
    points = [{k: float(draws[k][i]) for k in dists} for i in range(n)]
    return points, {"kind": "random", "keys": list(dists), "n": n, "seed": seed, "distributions": dists}
