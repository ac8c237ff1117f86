"""What every command prints and accepts: one printable line, and the shared option types.

A command prints through :func:`say` (stdout) and :func:`line` (one printable
line: newlines and unencodable characters escaped), and refuses a bad option
with :class:`UsageError` (exit 2 through ``spa-mj``'s entry point).
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["MAX_WORKERS", "UsageError", "int_range", "out_folder", "line", "say"]


class UsageError(Exception):
    """Bad input detected by the command line itself (exit 2)."""


MAX_WORKERS = 64
"""Largest ``spa-mj sweep --workers``."""


def int_range(lo: int, hi: int):
    """An argparse ``type``: an integer from ``lo`` to ``hi``, else one line naming the range."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer from {lo} to {hi}, got {text[:40]!r}")
        return n

    return parse


def out_folder(text: str) -> str:
    """An argparse ``type`` for ``--out``: refuses an empty name and control characters
    (one line, exit 2), which would otherwise mean the default folder or a garbled one."""
    from spa_mj.infra.folders import bad_folder_name

    why = bad_folder_name(text)
    if why:
        raise argparse.ArgumentTypeError(why)
    return text


_CONTROL = ({c: f"\\x{c:02x}" for c in (*range(32), 0x7F, 0x85)} | {0x2028: "\\u2028", 0x2029: "\\u2029"}
            | {10: "\\n", 13: "\\r", 9: " "})


def line(text) -> str:
    """``text`` as one printable line (newlines and unencodable characters escaped)."""
    text = str(text).translate(_CONTROL)
    enc = getattr(sys.stderr, "encoding", None) or "utf-8"
    try:
        return text.encode(enc, "backslashreplace").decode(enc, "replace")
    except LookupError:
        return text.encode("ascii", "backslashreplace").decode("ascii")


def say(text: str = "") -> None:
    print(line(text))
