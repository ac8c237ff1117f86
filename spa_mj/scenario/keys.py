"""``spa-mj keys [SECTION] [--outputs | --limits]``: the scenario keys, the outputs and the limits, printed.

Every row comes from the declarations themselves (the scenario dataclasses'
fields, :class:`spa_mj.run.outputs.Metrics`, :data:`spa_mj.scenario.LIMITS`),
so what is printed is what the loader checks and what a run writes; a wheel
user needs no copy of the docs.
"""

from __future__ import annotations

import functools

from spa_mj.infra.schema import is_subsection, keys_of
from spa_mj.scenario.write import toml_value

__all__ = ["key_rows", "key_unit", "add_arguments", "run"]


def _fields(cls, prefix: str, note: str = ""):
    for f in keys_of(cls):
        if is_subsection(f):
            yield from _fields(f.metadata["section"], f"{prefix}.{f.name}", note)
            continue
        yield (f"{prefix}.{f.name}", toml_value(f.default), f.metadata["unit"], f.metadata["check"].range,
               f.metadata["doc"] + note)


def key_rows(section: str | None = None):
    """``(dotted key, default, unit, range, doc)`` of every scenario key (of ``section`` and below).

    The keys of a kind (``[controller]``, ``[disturbance]``) carry
    ``(kind = "...")`` in their doc; ``[nominal]``'s default to ``[plant]``'s.
    """
    from spa_mj.scenario import PARAM_NAMES, SECTIONS

    rows = []
    for name, f in SECTIONS.items():
        meta = f.metadata
        if "table" in meta:
            rows += _fields(meta["table"], name)
        elif "nominal" in meta:
            rows += [(f"nominal.{p}", f"= plant.{p}", u, r, d) for k, _, u, r, d in _fields(meta["nominal"], "nominal")
                     if (p := k.split(".", 1)[1]) in PARAM_NAMES]
        else:
            registry, base = meta["registry"], meta["base"]
            common = {g.name for g in keys_of(base)}
            rows += _fields(base, name)
            for kind in registry.kinds():
                rows += [r for r in _fields(registry.get(kind).config, name, f' (kind = "{kind}")')
                         if r[0].split(".")[1] not in common]
    if section is None:
        return rows
    picked = [r for r in rows if r[0] == section or r[0].startswith(section + ".")]
    seen, out = set(), []
    for r in picked:  # a sub-table shared by several kinds is listed once per kind: keep the first
        if r[0] not in seen:
            seen.add(r[0])
            out.append(r)
    return out


@functools.lru_cache(maxsize=1)
def _units() -> dict[str, set[str]]:
    out: dict[str, set[str]] = {}
    for key, _default, unit, _range, _doc in key_rows():
        out.setdefault(key, set()).add(unit)
    return out


def key_unit(dotted: str) -> str:
    """The unit of a dotted scenario key ("" when dimensionless, unknown, or not the same in every kind that has it).

    ``"plant.backlash"`` -> ``"rad"``, ``"nominal.k"`` -> ``"N m/rad"``,
    ``"controller.eps"`` (a key of several kinds) -> their common unit.
    """
    units = _units().get(dotted, set())
    return next(iter(units)) if len(units) == 1 else ""


def _table(rows, header) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header) - 1)]
    lines = ["  ".join(f"{str(c):<{w}}" for c, w in zip(r[:-1], widths, strict=True)) + "  " + str(r[-1])
             for r in [header, *rows]]
    return "\n".join(lines) + "\n"


def add_arguments(p) -> None:
    """The options of ``spa-mj keys``."""
    p.add_argument("section", nargs="?", help="a section or dotted prefix, e.g. sim, controller, controller.rbf "
                   "(default: every key)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--outputs", action="store_true", help="the entries of metrics.json and the statuses instead")
    which.add_argument("--limits", action="store_true", help="the work limits a scenario may ask for instead")


def run(args) -> int:
    """Print the rows; exit 2 for an unknown section."""
    from spa_mj.infra.console import UsageError, say

    if args.outputs or args.limits:
        if args.section:
            raise UsageError("a SECTION is for the scenario keys, not with --outputs or --limits")
        if args.outputs:
            from spa_mj.run.outputs import text_table

            text = text_table()
        else:
            from spa_mj.scenario import LIMIT_DOCS, LIMITS

            text = _table([(n, f"{v:g}", LIMIT_DOCS[n][0], LIMIT_DOCS[n][1]) for n, v in LIMITS.items()],
                          ("limit", "value", "unit", "what is bounded"))
    else:
        rows = key_rows(args.section)
        if not rows:
            sections = sorted({r[0].split(".")[0] for r in key_rows()})
            raise UsageError(f"no scenario key under {args.section[:60]!r} (sections: {', '.join(sections)})")
        text = _table(rows, ("key", "default", "unit", "range", "meaning"))
    for line in text.rstrip("\n").split("\n"):
        say(line)
    return 0
