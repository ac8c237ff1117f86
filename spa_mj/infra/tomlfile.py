"""Read one small TOML file defensively.

Every failure becomes a :class:`~spa_mj.infra.errors.ScenarioError` whose message
is one line naming the file. The limits (documented in docs/scenario.md):

- ``MAX_BYTES`` (1 MiB): larger files are refused; at most ``MAX_BYTES + 1``
  bytes are ever read, so a huge file or an endless device costs nothing.
- ``MAX_DEPTH`` (32): arrays and tables nested deeper are refused.
- only regular files are read: a directory, a device (``/dev/zero``) or a FIFO
  is refused before any byte is read (the open never blocks).
- the text must be UTF-8; a leading byte-order mark is accepted and dropped.
- integers longer than Python's digit limit (``sys.get_int_max_str_digits()``)
  are refused.
"""

from __future__ import annotations

import os
import sys
import stat
import tomllib
from pathlib import Path

from spa_mj.infra.errors import ScenarioError

__all__ = ["MAX_BYTES", "MAX_DEPTH", "read_toml", "parse_toml", "depth"]

MAX_BYTES = 1 << 20
"""Largest accepted file, bytes (1 MiB)."""

MAX_DEPTH = 32
"""Deepest accepted nesting of tables and arrays (the top-level table is depth 1)."""


def depth(value) -> int:
    """Nesting depth of a parsed TOML value, computed without recursion."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            deepest = max(deepest, d)
            stack.extend((e, d + 1) for e in v.values())
        elif isinstance(v, list):
            deepest = max(deepest, d)
            stack.extend((e, d + 1) for e in v)
    return deepest


def _read_bytes(path: Path, what: str) -> bytes:
    """At most ``MAX_BYTES + 1`` bytes of a regular file, refusing anything else."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        raise ScenarioError(f"{path}: no such {what}") from None
    except IsADirectoryError:
        raise ScenarioError(f"{path}: is a directory, not a {what}") from None
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"{path}: cannot open {what} ({exc.__class__.__name__}: {exc})") from None
    try:
        mode = os.fstat(fd).st_mode
        if stat.S_ISDIR(mode):
            raise ScenarioError(f"{path}: is a directory, not a {what}")
        if not stat.S_ISREG(mode):
            raise ScenarioError(f"{path}: not a regular file (a device, FIFO or socket), not a {what}")
        chunks, n = [], 0
        while n <= MAX_BYTES:
            chunk = os.read(fd, MAX_BYTES + 1 - n)
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read {what} ({exc.__class__.__name__}: {exc})") from None
    finally:
        os.close(fd)
    if n > MAX_BYTES:
        raise ScenarioError(f"{path}: {what} larger than {MAX_BYTES} bytes (the limit)")
    return b"".join(chunks)


def parse_toml(text: str, where: str) -> dict:
    """Parse TOML text with the same checks as :func:`read_toml`.

    Parameters
    ----------
    text : str
        The TOML document (a leading byte-order mark is dropped).
    where : str
        What to name in the error message (a file name, ``--set KEY``).

    Returns
    -------
    dict
        The parsed table.

    Raises
    ------
    ScenarioError
        Syntax error, an over-long integer, nesting deeper than ``MAX_DEPTH``.
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{where}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ScenarioError(f"{where}: not accepted: arrays or tables nested deeper than {MAX_DEPTH}") from None
    except ValueError:  # an integer beyond Python's digit limit
        raise ScenarioError(
            f"{where}: not accepted: an integer with more than {sys.get_int_max_str_digits()} digits"
        ) from None
    if depth(raw) > MAX_DEPTH:
        raise ScenarioError(f"{where}: not accepted: arrays or tables nested deeper than {MAX_DEPTH}")
    return raw


def read_toml(path: str | os.PathLike, what: str) -> dict:
    """Read and parse a small TOML file, refusing anything odd with one line.

    Parameters
    ----------
    path : str or path-like
        The file.
    what : str
        What the file is (``"scenario file"``, ``"sweep grid"``), used in messages.

    Returns
    -------
    dict
        The parsed top-level table.

    Raises
    ------
    ScenarioError
        Missing file, a directory, a device or FIFO, a file over ``MAX_BYTES``,
        bytes that are not UTF-8, a TOML syntax error, an integer beyond
        Python's digit limit, nesting deeper than ``MAX_DEPTH``. The message is
        one line starting with the file name.
    """
    p = Path(path)
    data = _read_bytes(p, what)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: {what} is not UTF-8 (byte {exc.start}: {exc.reason})") from None
    return parse_toml(text, str(p))
