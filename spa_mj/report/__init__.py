"""``spa-mj report FOLDER [--out FILE]``: one self-contained HTML page per results folder.

The page (``report.html`` inside FOLDER by default) works for every folder
the tool writes, told apart by the kind in its ``manifest.json``
(:mod:`spa_mj.infra.folders`): a run (``simulate``), a study (``sweep``), a
tuning study (``tune``), a margin search (``margin``), a reproduction
(``reproduce``), and any other folder of run folders (the validation runs of
``spa-mj check``, ``linearize``). It needs no network: the figures are inline
PNG ``data:`` URIs, the one script (sorting the tables) is inline.

The report is a file the tool owns: written inside FOLDER, it is added to
FOLDER's manifest, and an existing file is replaced only when this command
wrote it. See docs/report.md.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from spa_mj.report.html import display_name
from spa_mj.infra.folders import MANIFEST, OutFolderError, read_manifest, write_text_atomic

__all__ = ["REPORT", "ReportError", "write_report", "folder_kind", "display_name", "add_arguments", "run"]

REPORT = "report.html"
"""Name of the report inside a results folder."""

_TITLES = {"run": "run", "sweep": "study", "tune": "tuning study", "margin": "margin search",
           "reproduce": "reproduction of the paper", "linearize": "linearization",
           "collection": "results folders"}


class ReportError(OutFolderError):
    """A folder or ``--out`` the report cannot be made from or written to (exit 2)."""


def folder_kind(folder: Path) -> str:
    """The kind of results ``folder`` holds: its manifest's; ``collection`` for a folder
    without one that holds results folders (e.g. the root of ``spa-mj check``'s runs).

    Raises
    ------
    ReportError
        ``folder`` has no manifest and no results folder below it.
    OutFolderError
        Its manifest is not a spa-mj manifest.
    """
    man = read_manifest(folder)
    if man is not None:
        return man["kind"]
    from spa_mj.report.study import MAX_DEPTH, nested_outputs

    if nested_outputs(folder):
        return "collection"
    raise ReportError(f"{folder}: holds no {MANIFEST} and no results folder spa-mj wrote "
                      f"(within {MAX_DEPTH} levels); not a results folder")


def _sections(kind: str, folder: Path, page_dir: Path):
    from spa_mj.report.study import collection_sections, href

    if kind == "run":
        from spa_mj.report.run_page import run_sections

        return run_sections(folder, href(folder, page_dir))
    if kind == "sweep":
        from spa_mj.report.study import sweep_sections

        return sweep_sections(folder, page_dir)
    if kind == "tune":
        from spa_mj.report.tune import tune_sections

        return tune_sections(folder, page_dir)
    if kind == "margin":
        from spa_mj.report.margin import margin_sections

        return margin_sections(folder, page_dir)
    if kind == "reproduce":
        from spa_mj.report.reproduce import reproduce_sections

        return reproduce_sections(folder, page_dir)
    return collection_sections(folder, page_dir)


def _ours(path: Path) -> bool:
    """Whether the file at ``path`` is a page this command wrote (its generator mark)."""
    from spa_mj.report.html import GENERATOR

    try:
        with open(path, "rb") as fh:
            head = fh.read(1024)
    except OSError:
        return False
    return f'<meta name="generator" content="{GENERATOR}">'.encode() in head


def _target(folder: Path, out: Path | None) -> Path:
    """The report's path, checked: inside ``folder`` only as ``report.html``; never over a
    file this command did not write."""
    target = (folder / REPORT) if out is None else Path(out)
    try:
        res = target.resolve()
    except (OSError, RuntimeError) as exc:
        raise ReportError(f"{target}: not a usable file name ({exc})") from None
    top = folder.resolve()
    if res.is_relative_to(top) and res != top / REPORT:
        raise ReportError(f"{target}: a report inside {folder} must be {folder / REPORT} (the file the tool owns there)")
    if res.is_dir():
        raise ReportError(f"{target}: is a folder; --out names the HTML file to write")
    if not res.parent.is_dir():
        raise ReportError(f"{target}: its folder {res.parent} does not exist")
    if not os.access(res.parent, os.W_OK):
        raise ReportError(f"{target}: cannot write in {res.parent} (permission denied)")
    if res.parent != top and (res.parent / MANIFEST).is_file():
        raise ReportError(f"{target}: is inside another results folder ({res.parent}); write it elsewhere")
    if os.path.islink(target) or (os.path.lexists(res) and not _ours(res)):
        raise ReportError(f"{target}: exists and is not a report spa-mj wrote; refusing to replace it")
    return res


def _own(folder: Path, target: Path) -> None:
    """Add ``report.html`` to ``folder``'s manifest when the report was written there."""
    if target != folder.resolve() / REPORT:
        return
    p = folder / MANIFEST
    if read_manifest(folder) is None:
        return  # a folder being written (its manifest comes at the end, listing every file) or none at all
    doc = json.loads(p.read_text(encoding="utf-8"))
    if REPORT not in doc["files"]:
        doc["files"] = sorted([*doc["files"], REPORT])
        write_text_atomic(p, json.dumps(doc, indent=2) + "\n")


def write_report(folder: Path, out: Path | None = None, *, kind: str | None = None,
                 best_effort: bool = False) -> Path | None:
    """Write the self-contained HTML report of the results folder ``folder``.

    Parameters
    ----------
    folder : Path
        A results folder the tool wrote (or is writing: then give ``kind``,
        as the manifest comes last).
    out : Path, optional
        The HTML file; default ``folder/report.html`` (then listed in the
        folder's manifest).
    kind : str, optional
        The folder's kind when it has no manifest yet (``run``, ``sweep``,
        ``tune``, ``margin``, ``reproduce``; anything else is shown as a
        folder of run folders).
    best_effort : bool
        For the commands that write the report beside their results
        (``simulate``, ``sweep --plots``, ``reproduce``): a report that
        cannot be made is one warning line on stderr and None, never the
        loss of the results.

    Returns
    -------
    Path or None
        The file written (None: ``best_effort`` and it could not be).

    Raises
    ------
    ReportError
        ``folder`` is not a results folder, or ``out`` cannot be written or
        is a file this command did not write.
    """
    if best_effort:
        try:
            return write_report(folder, out, kind=kind)
        except Exception as exc:  # the results stand without their page
            import sys

            text = f"spa-mj: warning: no {REPORT} for {display_name(Path(folder))} ({type(exc).__name__}: {exc})"
            print(text.replace("\n", " ")[:400], file=sys.stderr)
            return None
    folder = Path(folder)
    if not folder.is_dir():
        raise ReportError(f"{folder}: not a folder" if os.path.lexists(folder) else f"{folder}: no such folder")
    kind = kind or folder_kind(folder)
    target = _target(folder, out)
    from spa_mj.report.html import page

    sections = _sections(kind, folder, target.parent)
    name = display_name(folder)
    title = f"spa-mj {_TITLES.get(kind, kind + ' folder')}: {name}"
    text = page(title, f"{kind} results folder {name}, as written by spa-mj", sections)
    write_text_atomic(target, text)
    _own(folder, target)
    return target


# ----------------------------------------------------------------- command


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``spa-mj report``."""
    p.add_argument("folder", help="a results folder spa-mj wrote (simulate, sweep, tune, margin, reproduce, check)")
    p.add_argument("--out", help=f"the HTML file to write (default: FOLDER/{REPORT}, listed in FOLDER's manifest)")


def run(args) -> int:
    """``spa-mj report``: check the folder and ``--out``, claim the folder, write the page."""
    from spa_mj.infra.folders import _Claim

    folder = Path(args.folder)
    if not folder.is_dir():
        raise ReportError(f"{folder}: not a folder" if os.path.lexists(folder) else f"{folder}: no such folder")
    kind = folder_kind(folder)
    out = Path(args.out) if args.out else None
    target = _target(folder, out)
    inside = target == folder.resolve() / REPORT and read_manifest(folder) is not None
    try:
        claim = _Claim(folder.resolve()).acquire() if inside else None  # nobody else writes the folder meanwhile
    except OSError as exc:
        raise ReportError(f"{folder}: cannot claim it for writing ({exc.strerror or exc})") from None
    try:
        path = write_report(folder, out, kind=kind)
    finally:
        if claim is not None:
            claim.release()
    print(f"report     {path}")
    return 0
