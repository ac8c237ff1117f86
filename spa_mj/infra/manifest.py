"""``manifest.json``: what the tool wrote in a folder, read, written and verified.

A manifest is ``{"written_by", "kind", "files": [relative paths], ...}``;
an :class:`spa_mj.infra.folders.atomic_folder` output adds ``records``,
``{path: {"size": bytes, "sha256": hex}}`` of every file as it was
published, which :func:`verify_output` checks again (a study resuming a
point reruns it when they differ); a study folder adds ``study``,
``{"identity", "source"}``, the study it holds.
"""

from __future__ import annotations

import json
import os
from pathlib import Path, PurePosixPath

from spa_mj import __version__
from spa_mj.infra.durable import file_record, write_text_atomic

__all__ = ["MANIFEST", "OutFolderError", "read_manifest", "verify_output"]

MANIFEST = "manifest.json"
"""Name of the manifest inside every folder the tool writes."""


class OutFolderError(ValueError):
    """An output folder that must not or cannot be written (a bad input: exit 2)."""


def read_manifest(folder: str | Path) -> dict | None:
    """The manifest of ``folder`` (``{"kind", "files", ...}``), None when it has none.

    Raises
    ------
    OutFolderError
        The manifest exists but is not a valid spa-mj manifest.
    """
    p = Path(folder) / MANIFEST
    if not p.is_file() or p.is_symlink():
        return None
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        doc = None
    ok = (isinstance(doc, dict) and isinstance(doc.get("kind"), str) and isinstance(doc.get("files"), list)
          and all(isinstance(f, str) and _safe_relative(f) for f in doc["files"])
          and isinstance(doc.get("records", {}), dict))
    if not ok:
        raise OutFolderError(f"{folder}: {MANIFEST} is not a spa-mj manifest; refusing to replace the folder")
    return doc


def _safe_relative(rel: str) -> bool:
    pp = PurePosixPath(rel)
    return bool(rel) and not pp.is_absolute() and ".." not in pp.parts and "\\" not in rel


def _write_manifest(folder: Path, kind: str, files: list[str], **extra) -> None:
    doc = {"written_by": f"spa-mj {__version__}", "kind": kind, "files": sorted(files),
           **{k: v for k, v in extra.items() if v is not None}}
    write_text_atomic(folder / MANIFEST, json.dumps(doc, indent=2) + "\n")


def verify_output(folder: str | Path) -> str | None:
    """Why the output ``folder`` does not hold what its manifest recorded, or None if it does.

    Every listed file must exist with the size and SHA-256 recorded when the
    folder was published; a manifest without records (written by an older
    version) cannot be verified and does not pass.
    """
    folder = Path(folder)
    try:
        man = read_manifest(folder)
    except OutFolderError as exc:
        return str(exc)
    if man is None:
        return f"no {MANIFEST}"
    records = man.get("records")
    if not records or set(records) != set(man["files"]):
        return "no size and hash recorded for every file"
    for rel, rec in records.items():
        p = folder / rel
        try:
            if p.is_symlink() or not p.is_file() or p.stat().st_size != rec.get("size"):
                return f"{rel} is missing or its size differs from the one recorded"
            if file_record(p) != rec:
                return f"{rel} differs from the file recorded (SHA-256)"
        except (OSError, AttributeError):
            return f"{rel} cannot be read"
    return None


def _files_in(folder: Path) -> list[str]:
    """Relative POSIX paths of every file under ``folder`` except the manifest."""
    out = []
    for dirpath, _dirs, files in os.walk(folder):
        for f in files:
            rel = (Path(dirpath) / f).relative_to(folder).as_posix()
            if rel != MANIFEST:
                out.append(rel)
    return out
