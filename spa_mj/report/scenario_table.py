"""The resolved scenario of a run as a table: every key, its value, unit and default.

The walk over the keys is the one that generates docs/scenario.md
(:mod:`spa_mj.scenario.docs`): the sections of :data:`spa_mj.scenario.SECTIONS`,
their key fields (:func:`spa_mj.infra.schema.keys_of`) and nested tables. The
default of a key is the field's default; for ``[controller]`` and
``[disturbance]`` that of the run's kind (the ``kind`` key's own default is
the default kind); for ``[nominal]`` the run's own
``[plant]`` value (what the nominal model copies when a file leaves it out).
"""

from __future__ import annotations

from pathlib import Path

from spa_mj.report.html import cell, esc, pre, table

__all__ = ["scenario_rows", "scenario_html"]


def _walk(obj, default, prefix: str):
    from spa_mj.infra.schema import is_subsection, keys_of

    for f in keys_of(type(obj)):
        v = getattr(obj, f.name)
        d = getattr(default, f.name, None) if default is not None else None
        if is_subsection(f):
            yield from _walk(v, d, f"{prefix}.{f.name}")
        else:
            yield f"{prefix}.{f.name}", v, f.metadata.get("unit", ""), d


def scenario_rows(sc) -> list[tuple[str, object, str, object]]:
    """``[(dotted key, value, unit, default)]`` of a resolved scenario, in the file's order."""
    from spa_mj.scenario import PARAM_NAMES, SECTIONS, PlantConfig
    from spa_mj.infra.schema import keys_of

    plant_units = {f.name: f.metadata.get("unit", "") for f in keys_of(PlantConfig)}
    rows = []
    for name, field in SECTIONS.items():
        meta, obj = field.metadata, getattr(sc, name)
        if "nominal" in meta:
            rows += [(f"nominal.{n}", getattr(obj, n), plant_units.get(n, ""), getattr(sc.plant, n))
                     for n in PARAM_NAMES]
            continue
        if "registry" in meta:  # the keys of the run's kind against that kind's defaults; the kind itself
            home = field.default_factory().kind  # against the default kind
            rows += [(k, v, u, home if k == f"{name}.kind" else d)
                     for k, v, u, d in _walk(obj, meta["registry"].config(obj.kind), name)]
        else:
            rows += list(_walk(obj, field.default_factory(), name))
    return rows


def _plain(v):
    return tuple(_plain(x) for x in v) if isinstance(v, (list, tuple)) else v


def _same(a, b) -> bool:
    return _plain(a) == _plain(b)


def _text(v) -> str:
    from spa_mj.scenario.write import toml_value

    try:
        return toml_value(v)
    except (TypeError, ValueError):
        return str(v)


def scenario_html(path: Path) -> str:
    """The table of ``scenario.toml``'s keys (differences from the defaults highlighted), or
    its text when this version of spa_mj cannot read it."""
    from spa_mj.infra.errors import ScenarioError
    from spa_mj.scenario import load_scenario

    if not path.is_file():
        return '<p class="muted">no scenario.toml in this folder</p>\n'
    try:
        sc = load_scenario(path)
        rows = scenario_rows(sc)
    except (ScenarioError, OSError, ValueError) as exc:
        text = path.read_text(encoding="utf-8", errors="replace")
        return f'<p class="muted">this spa_mj cannot read it ({esc(exc)}); its text:</p>\n' + pre(text)
    body, cls = [], []
    for key, v, unit, d in rows:
        differs = not _same(v, d)
        body.append((cell(None, raw=f"<code>{esc(key)}</code>"), cell(None, raw=esc(_text(v))),
                     cell(None, raw=esc(unit)), cell(None, raw=esc(_text(d)) if d is not None else "")))
        cls.append("diff" if differs else None)
    n = sum(c == "diff" for c in cls)
    head = (f"<p>{len(rows)} keys; <b>{n}</b> differ from the defaults (highlighted). "
            "The default of a <code>nominal</code> key is the run's <code>plant</code> value.</p>\n")
    return head + table(("key", "value", "unit", "default"), body, row_class=cls)
