"""Scenario keys declared on dataclass fields: the one source of truth.

Every key of a scenario section is a dataclass field made with :func:`key`,
which records its default, its check, its unit and a one-line meaning. The
loader, ``to_dict``, ``to_toml``, the error messages and docs/scenario.md are
all derived from these fields. A check is a callable that returns the
cleaned value (``int -> float``, ``list -> tuple``) or raises ``ValueError``
with a message that reads after the dotted key
(``"controller.eps must be > 0, got 0"``); its ``range`` attribute is the
allowed set as text, for the documentation.

Section dataclasses derive from :class:`Section`, whose ``__post_init__``
cleans every field with its check, so a config built in Python is held to
the same rules as one read from a file.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from spa_mj.infra.errors import ScenarioError

__all__ = [
    "Check",
    "Real",
    "Integer",
    "Choice",
    "Boolean",
    "ListOf",
    "Either",
    "Kind",
    "key",
    "kind_key",
    "subsection",
    "Section",
    "keys_of",
    "key_names",
    "is_subsection",
    "to_plain",
]


def _g(v: float) -> str:
    return f"{v:g}"


def _brief(v: Any) -> str:
    """A short ``repr`` for messages (an integer of 400 digits is not printed)."""
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10**20:
        return f"an integer with {len(str(abs(v)))} digits"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


class Check:
    """Base class: ``check(value) -> cleaned value`` or ``ValueError``.

    Attributes
    ----------
    range : str
        The allowed values as text (docs/scenario.md).
    """

    range = ""

    def __call__(self, v: Any) -> Any:
        raise NotImplementedError


class Real(Check):
    """A finite real number in an interval; integers are accepted and made float.

    Parameters
    ----------
    lo, hi : float
        The bounds.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.

    A value of the wrong sign for a non-negative interval is answered with
    "must be > 0" (or ">= 0" when 0 itself is allowed), before the bounds.
    """

    def __init__(self, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
        self.lo, self.hi, self.lo_open, self.hi_open = float(lo), float(hi), lo_open, hi_open
        self.range = f"{'(' if lo_open else '['}{_g(self.lo)}, {_g(self.hi)}{')' if hi_open else ']'}"

    def __call__(self, v):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"must be a number, got {type(v).__name__} {_brief(v)}")
        try:
            x = float(v)
        except OverflowError:
            raise ValueError(f"must be a finite number, got {_brief(v)}") from None
        if not math.isfinite(x):
            raise ValueError(f"must be finite, got {x}")
        if self.lo >= 0.0 and (x < 0.0 or (x == 0.0 and (self.lo > 0.0 or self.lo_open))):
            raise ValueError(f"must be {'>=' if self.lo == 0.0 and not self.lo_open else '>'} 0, got {_g(x)}")
        below = x <= self.lo if self.lo_open else x < self.lo
        above = x >= self.hi if self.hi_open else x > self.hi
        if below or above:
            raise ValueError(f"must be in {self.range}, got {_g(x)}")
        return x


class Integer(Check):
    """An integer (not a bool, not a float) in ``[lo, hi]``."""

    def __init__(self, lo: int, hi: int):
        self.lo, self.hi = int(lo), int(hi)
        self.range = f"integer in [{self.lo}, {self.hi}]"

    def __call__(self, v):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"must be an integer, got {type(v).__name__} {_brief(v)}")
        if not self.lo <= v <= self.hi:
            raise ValueError(f"must be an integer in [{self.lo}, {self.hi}], got {_brief(v)}")
        return int(v)


class Choice(Check):
    """One of a fixed set of strings."""

    def __init__(self, *allowed: str):
        self.allowed = tuple(allowed)
        self.range = " | ".join(f'"{a}"' for a in allowed)

    def __call__(self, v):
        if not isinstance(v, str) or v not in self.allowed:
            raise ValueError(f"must be one of {', '.join(repr(a) for a in self.allowed)}, got {_brief(v)}")
        return v


class Boolean(Check):
    """``true`` or ``false`` (TOML booleans only; no 0/1, no strings)."""

    range = "true | false"

    def __call__(self, v):
        if not isinstance(v, bool):
            raise ValueError(f"must be true or false, got {_brief(v)}")
        return v


class ListOf(Check):
    """A list (or tuple) of ``n`` entries, or of 1..``max_len`` entries; returns a tuple.

    Parameters
    ----------
    elem : Check
        The check of every entry.
    n : int, optional
        Exact length.
    max_len : int, optional
        Longest accepted list when ``n`` is not given.
    """

    def __init__(self, elem: Check, n: int | None = None, max_len: int | None = None):
        self.elem, self.n, self.max_len = elem, n, max_len
        count = f"{n}" if n is not None else f"1..{max_len}"
        self.range = f"list of {count}, each {elem.range}"

    def __call__(self, v):
        if not isinstance(v, (list, tuple)):
            what = f" of {self.n} numbers" if self.n else ""
            raise ValueError(f"must be a list{what}, got {type(v).__name__} {_brief(v)}")
        if self.n is not None and len(v) != self.n:
            raise ValueError(f"must have {self.n} entries, got {len(v)}")
        if self.n is None and not 1 <= len(v) <= self.max_len:
            raise ValueError(f"must have 1 to {self.max_len} entries, got {len(v)}")
        out = []
        for i, e in enumerate(v):
            try:
                out.append(self.elem(e))
            except ValueError as exc:
                raise ValueError(f"entry {i}: {exc}") from None
        return tuple(out)


class Either(Check):
    """The first of several checks that fits the value's type.

    Parameters
    ----------
    *options : (type or tuple of types, Check)
        A value of the type goes to the check.
    expected : str
        What to say when no type fits.
    """

    def __init__(self, *options: tuple[type | tuple, Check], expected: str):
        self.options, self.expected = options, expected
        self.range = " or ".join(c.range for _, c in options)

    def __call__(self, v):
        for types, check in self.options:
            if isinstance(v, types) and not isinstance(v, bool):
                return check(v)
        raise ValueError(f"must be {self.expected}, got {type(v).__name__} {_brief(v)}")


class Kind(Check):
    """The ``kind`` key of a section whose kinds live in a registry.

    The loader resolves the kind through the registry (which names the
    allowed kinds); here only the type is checked.
    """

    range = "a registered kind"

    def __call__(self, v):
        if not isinstance(v, str):
            raise ValueError(f"must be a string naming a kind, got {type(v).__name__} {_brief(v)}")
        return v


def key(default: Any, check: Check, *, unit: str = "", doc: str = "") -> Any:
    """A scenario key as a dataclass field.

    Parameters
    ----------
    default : object
        The value when the file leaves the key out.
    check : Check
        Cleans and validates a value.
    unit : str
        SI unit (``"kg m^2"``, ``"s"``, ``""`` for dimensionless or text).
    doc : str
        One line: what the key means.
    """
    return dataclasses.field(default=default, metadata={"check": check, "unit": unit, "doc": doc})


def kind_key(kind: str, doc: str) -> Any:
    """The ``kind`` field of a registered config class (default: its own kind)."""
    return key(kind, Kind(), doc=doc)


def subsection(cls: type, doc: str) -> Any:
    """A nested table (``[controller.rbf]``) held as a field of dataclass type ``cls``."""
    return dataclasses.field(default_factory=cls, metadata={"section": cls, "doc": doc})


def keys_of(cls) -> list[dataclasses.Field]:
    """The key and subsection fields of a section class, in declaration order."""
    return [f for f in dataclasses.fields(cls) if "check" in f.metadata or "section" in f.metadata]


def key_names(cls) -> list[str]:
    """Names of the keys (subsections included) of a section class."""
    return [f.name for f in keys_of(cls)]


def is_subsection(f: dataclasses.Field) -> bool:
    """True for a nested-table field made by :func:`subsection`."""
    return "section" in f.metadata


def to_plain(obj) -> dict[str, Any]:
    """A section as a plain dict in the file's layout (tuples become lists)."""
    out: dict[str, Any] = {}
    for f in keys_of(obj):
        v = getattr(obj, f.name)
        if is_subsection(f):
            out[f.name] = to_plain(v)
        else:
            out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


@dataclasses.dataclass(frozen=True)
class Section:
    """Base of every scenario section: fields are cleaned by their checks.

    Subclasses set ``section`` to their dotted table name (``"sim"``,
    ``"controller.rbf"``) for the messages, and may override :meth:`_check`
    for rules between their own fields.

    Raises
    ------
    ScenarioError
        ``"<section>.<key> <problem>"`` for the first field that fails.
    """

    section: ClassVar[str] = ""

    def __post_init__(self):
        for f in keys_of(self):
            v = getattr(self, f.name)
            if is_subsection(f):
                if not isinstance(v, f.metadata["section"]):
                    raise ScenarioError(
                        f"{self.section}.{f.name} must be a {f.metadata['section'].__name__}, got {_brief(v)}"
                    )
                continue
            try:
                object.__setattr__(self, f.name, f.metadata["check"](v))
            except ValueError as exc:
                raise ScenarioError(f"{self.section}.{f.name} {exc}") from None
        kind_field = next((f for f in keys_of(self) if isinstance(f.metadata.get("check"), Kind)), None)
        if kind_field is not None and getattr(self, kind_field.name) != kind_field.default:
            raise ScenarioError(
                f"{self.section}.{kind_field.name} of a {type(self).__name__} is {kind_field.default!r}, "
                f"got {getattr(self, kind_field.name)!r} (build the config of that kind instead)"
            )
        self._check()

    def _check(self) -> None:
        """Rules between this section's own fields (raise ``ScenarioError``)."""
