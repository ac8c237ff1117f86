"""Writing a resolved scenario as TOML that :func:`~spa_mj.scenario.load_scenario` reads back equal."""

from __future__ import annotations

import json

from spa_mj.scenario.sections import Scenario

__all__ = ["to_toml", "toml_value"]


def toml_value(v) -> str:
    """One TOML value: bool, int, finite float, string, list or inline table."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError(f"cannot write the non-finite float {v!r} as a scenario value")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON's string escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(e)}" for k, e in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _table(name: str, body: dict, lines: list[str]) -> None:
    lines.append(f"\n[{name}]")
    lines += [f"{k} = {toml_value(v)}" for k, v in body.items() if not isinstance(v, dict)]
    for k, v in body.items():
        if isinstance(v, dict):
            _table(f"{name}.{k}", v, lines)


def to_toml(sc: Scenario) -> str:
    """The fully resolved scenario as TOML (every key, every section).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    str
        TOML text; loading it gives a scenario equal to ``sc``.
    """
    lines = [f"# resolved scenario (source: {json.dumps(sc.source, ensure_ascii=True)})"]
    for name, body in sc.to_dict().items():
        _table(name, body, lines)
    return "\n".join(lines) + "\n"
