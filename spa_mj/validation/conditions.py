"""Conditions on metrics: ``"<= 0.02"``, ``"< 500"``, ``"== 'ok'"``, and the names they may use.

A condition is an operator and a literal, parsed strictly (nothing is
evaluated as Python):

* operators ``<=``, ``<``, ``>=``, ``>``, ``==``, ``!=``;
* literals: a finite number (``0.02``, ``-3``, ``1e-5``), a quoted string
  (``'ok'`` or ``"ok"``, no quote inside), ``true`` or ``false``.

The four ordering operators take numbers only. A metric that holds text
(``status``, ``engine``, ...) may also be given a bare word: ``status =
"lost_track"`` means ``== 'lost_track'``.

The names a condition may use are the keys a run writes to ``metrics.json``
(:data:`RUN_METRICS`; a table-valued key such as ``step_check`` is followed by
a dotted path into it, e.g. ``step_check.converged``), and for a sweep case
the statistics ``summary.json`` holds under ``stats`` (:func:`check_study_path`):
``stats.<metric>.<statistic>`` and the counts and rates (``diverged_rate``, ...; the ``stats.`` prefix may be
left out for those).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from spa_mj.infra.errors import ScenarioError
from spa_mj.run.outputs import STATUSES  # a run's statuses (re-exported)

__all__ = ["Condition", "ValidationError", "parse_condition", "RUN_METRICS", "STATUSES", "metric_kind",
           "check_run_path", "check_study_path", "study_counts", "resolve", "MISSING"]


class ValidationError(ScenarioError):
    """A bad validation file (one line naming the file, the case and the key; exit 2)."""


def _kinds() -> dict[str, str]:
    import dataclasses

    from spa_mj.run.outputs import Metrics

    by_type = {"str": "text", "float": "number", "int": "number", "bool": "bool", "dict": "table"}
    return {f.name: by_type[str(f.type)] for f in dataclasses.fields(Metrics)}


RUN_METRICS: dict[str, str] = _kinds()
"""Every entry of a run's ``metrics.json`` (declared once in :class:`spa_mj.run.outputs.Metrics`)
-> ``"number"``, ``"bool"``, ``"text"`` or ``"table"``."""

_OPS = ("<=", ">=", "==", "!=", "<", ">")
_ORDER = {"<=": lambda a, b: a <= b, "<": lambda a, b: a < b, ">=": lambda a, b: a >= b, ">": lambda a, b: a > b}
_NUM = re.compile(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?")
_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")

MISSING = object()
"""What :func:`resolve` returns for a path that is not in the document."""


@dataclass(frozen=True)
class Condition:
    """``op`` and ``value`` (float, str or bool); ``text`` is how it was written."""

    op: str
    value: object
    text: str

    def holds(self, measured) -> bool:
        """Whether ``measured`` satisfies the condition (a missing or non-finite number never does)."""
        if self.op in _ORDER:
            x = as_number(measured)
            return x is not None and _ORDER[self.op](x, self.value)
        if isinstance(self.value, bool) or isinstance(self.value, str):
            same = type(measured) is type(self.value) and measured == self.value
        else:
            x = as_number(measured)
            same = x is not None and x == self.value
        return same if self.op == "==" else not same

    def margin(self, measured) -> float | None:
        """How far ``measured`` is inside the limit (negative: outside), for the ordering
        operators and a finite number; else None."""
        x = as_number(measured)
        if self.op not in _ORDER or x is None:
            return None
        return self.value - x if self.op in ("<=", "<") else x - self.value


def as_number(v) -> float | None:
    """``v`` as a finite float, or None (a bool, a string, None, NaN or a list is not a number)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _literal(text: str, where: str):
    t = text.strip()
    if t in ("true", "false"):
        return t == "true"
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "'\"":
        inner = t[1:-1]
        if "'" in inner or '"' in inner or "\\" in inner:
            raise ValidationError(f"{where}: a quoted value may not hold quotes or backslashes: {t[:60]!r}")
        return inner
    if _NUM.fullmatch(t):
        v = float(t)
        if not math.isfinite(v):
            raise ValidationError(f"{where}: the limit must be a finite number, got {t[:60]!r}")
        return v
    raise ValidationError(f"{where}: the limit {t[:60]!r} is not a number, a quoted string, true or false")


def parse_condition(text, where: str, kind: str = "number") -> Condition:
    """Parse one condition for a value of ``kind`` ("number", "bool", "text" or "any").

    ``text`` is the condition string (``"<= 0.02"``); a TOML number or boolean
    means ``==`` it, and for a text metric a bare word means ``==`` it.

    Raises
    ------
    ValidationError
        Not a string, no operator, a bad literal, an ordering operator on
        something other than a number, a literal of the wrong kind.
    """
    if isinstance(text, bool) or isinstance(text, (int, float)):
        value = text if isinstance(text, bool) else float(text)
        if not isinstance(value, bool) and not math.isfinite(value):
            raise ValidationError(f"{where}: the limit must be a finite number, got {text!r}")
        cond = Condition("==", value, f"== {str(text).lower() if isinstance(text, bool) else text!r}")
    elif not isinstance(text, str):
        raise ValidationError(f"{where}: a condition is a string such as \"<= 0.02\" or \"== 'ok'\", "
                              f"got {type(text).__name__}")
    else:
        s = text.strip()
        op = next((o for o in _OPS if s.startswith(o)), None)
        if op is None:
            if kind == "text" and _WORD.fullmatch(s):
                cond = Condition("==", s, f"== '{s}'")
            else:
                raise ValidationError(f"{where}: expected OP VALUE with OP one of {', '.join(_OPS)}, "
                                      f"e.g. \"<= 0.02\", got {s[:60]!r}")
        else:
            rest = s[len(op):]
            if not rest.strip():
                raise ValidationError(f"{where}: {op} needs a value, e.g. \"{op} 0.02\"")
            cond = Condition(op, _literal(rest, where), s)
    v = cond.value
    if cond.op in _ORDER and not isinstance(v, float):
        raise ValidationError(f"{where}: {cond.op} compares numbers, got {cond.text!r}")
    want = {"number": float, "bool": bool, "text": str}.get(kind)
    if want is not None and not (type(v) is want):
        shown = {"number": "a number", "bool": "true or false", "text": "a quoted string"}[kind]
        raise ValidationError(f"{where}: this metric holds {shown}, got {cond.text!r}")
    return cond


def metric_kind(path: str) -> str | None:
    """The kind of value at a run-metric path ("any" inside a table), or None when unknown."""
    head = path.split(".", 1)[0]
    kind = RUN_METRICS.get(head)
    if kind is None:
        return None
    if "." in path:
        return "any" if kind == "table" else None
    return kind


def check_run_path(path: str, where: str) -> str:
    """The kind of a run-metric path; a name the run does not write raises one line naming it."""
    kind = metric_kind(path)
    if kind is None:
        head = path.split(".", 1)[0]
        if head in RUN_METRICS:
            raise ValidationError(f"{where}: {head} holds a {RUN_METRICS[head]}, not a table: {path!r}")
        if head == "stats" or path.endswith("_rate"):
            raise ValidationError(f"{where}: {path!r} is a study statistic; only a sweep case has statistics")
        raise ValidationError(f"{where}: unknown metric {path!r}: a run writes "
                              f"{', '.join(k for k in RUN_METRICS)}")
    if kind == "table" and "." not in path:
        raise ValidationError(f"{where}: {path} is a table; name a value inside it, e.g. {path}.<key>")
    return kind


def study_counts() -> tuple[str, ...]:
    """The counts and rates at the top of a study's ``stats`` (:func:`spa_mj.studies.stats.study_stats`)."""
    from spa_mj.studies.stats import _COUNTS

    return tuple(c for c in _COUNTS if c != "marginals")


def check_study_path(path: str, where: str) -> tuple[str, str]:
    """A sweep case's statistic: ``(the path under stats, its kind)``; an unknown one raises one line.

    ``stats.rms_error_ss.p95``, ``rms_error_ss.p95``, ``stats.diverged_rate``,
    and ``diverged_rate`` (the statistics of the whole study; the marginals per grid
    value are not addressable, their keys hold dots).
    """
    from spa_mj.studies.stats import STAT_KEYS
    from spa_mj.studies.sweep import STAT_METRICS

    rel = path[len("stats."):] if path.startswith("stats.") else path
    parts = rel.split(".")
    counts = study_counts()
    metrics = (*STAT_METRICS, "saturated_fraction")
    if len(parts) == 1 and parts[0] in counts:
        return rel, "number"
    if len(parts) == 2 and parts[0] in metrics:
        if parts[1] in STAT_KEYS:
            return rel, "number"
        raise ValidationError(f"{where}: unknown statistic {parts[1]!r} of {parts[0]} (one of {', '.join(STAT_KEYS)})")
    if len(parts) == 1 and parts[0] in metrics:
        raise ValidationError(f"{where}: a sweep case names a statistic of {parts[0]}, e.g. "
                              f"stats.{parts[0]}.p95 (one of {', '.join(STAT_KEYS)})")
    raise ValidationError(f"{where}: unknown study statistic {path!r}: stats.<metric>.<statistic> with metric one of "
                          f"{', '.join(metrics)}, or one of {', '.join(counts)}")


def resolve(doc, path: str):
    """The value at the dotted ``path`` in nested dicts, or :data:`MISSING`."""
    cur = doc
    for part in path.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return MISSING
        cur = cur[part]
    return cur
