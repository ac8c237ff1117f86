"""Output folders: complete or absent, and never replacing what the tool did not write.

A results folder (docs/results.md) is written under a temporary sibling name
and renamed into place when it is complete. Next to a target folder ``DIR``
the tool uses three hidden names, all its own:

``.DIR.spa-mj-lock``
    The claim. A writer holds an exclusive ``flock`` on this file for as long
    as it writes ``DIR``; the kernel drops the lock when the process dies
    (even by ``kill -9``), so a claim never outlives its writer. A second
    writer of the same ``DIR`` is refused at once (exit 2), never queued.
``.DIR.spa-mj-tmp-*``
    The folder being written, renamed to ``DIR`` when complete.
``.DIR.spa-mj-old-*``
    The earlier output, moved aside for the moment of the swap.

Whoever holds the claim on ``DIR`` knows that any ``.DIR.spa-mj-tmp-*`` or
``.DIR.spa-mj-old-*`` is stale (its writer died) and removes it.

Every folder the tool writes holds ``manifest.json``: the kind of output
(``run``, ``reproduce``, ``linearize``; ``sweep`` for a study folder) and the
files written. An existing target is replaced only if it is empty, or holds a
manifest of the same kind and nothing beyond what the manifest lists; anything
else is refused with :class:`OutFolderError` (exit 2) before any run starts.
Replacing removes only the listed files.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import secrets
import shutil
import sys
import tempfile
from pathlib import Path, PurePosixPath

from spa_mj import __version__

__all__ = ["MANIFEST", "KINDS", "OutFolderError", "atomic_folder", "study_folder", "read_manifest",
           "clean_stale_in", "write_text_atomic"]

MANIFEST = "manifest.json"
"""Name of the manifest inside every folder the tool writes."""

KINDS = ("run", "reproduce", "linearize")
"""Kinds of :func:`atomic_folder` outputs (``sweep`` is :class:`study_folder`'s)."""

_LOCK, _TMP, _OLD = ".spa-mj-lock", ".spa-mj-tmp-", ".spa-mj-old-"
_SWEEP_FILES = ("summary.json", "summary.csv")
_STUDY_FIGURE = ("study_", ".png")  # study_<metric>.png, the study figures of ``sweep --plots``
_REPORT = "report.html"  # spa_mj.report.REPORT: the report a study folder may hold (spa-mj report)
_STUDY_FILES = {"sweep": _SWEEP_FILES}
"""Files a study folder of each kind may hold beside ``runs/`` (``tune`` registers its own)."""


class OutFolderError(ValueError):
    """An output folder that must not or cannot be written (a bad input: exit 2)."""


# -------------------------------------------------------------- the claim


class _Claim:
    """Exclusive claim on writing ``target``: an ``flock`` on ``.NAME.spa-mj-lock``.

    After locking, the lock file's inode is compared with the one now at its
    path: a releaser unlinks the file before unlocking, so a process that
    locked an unlinked inode retries on the new file instead of sharing it.
    """

    def __init__(self, target: Path):
        self.target = target
        self.path = target.parent / f".{target.name}{_LOCK}"
        self.fd: int | None = None

    def acquire(self) -> "_Claim":
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NONBLOCK, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise OutFolderError(f"{self.target} is being written by another spa-mj process") from None
                raise
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                st = None
            mine = os.fstat(fd)
            if st is not None and (st.st_ino, st.st_dev) == (mine.st_ino, mine.st_dev):
                self.fd = fd
                return self
            os.close(fd)  # locked a file its holder had already unlinked: retry
        raise OutFolderError(f"{self.target} is being written by another spa-mj process")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None


def _try_claim(target: Path) -> _Claim | None:
    """The claim on ``target`` if nobody holds it, else None."""
    try:
        return _Claim(target).acquire()
    except (OutFolderError, OSError):
        return None


# ---------------------------------------------------------------- manifest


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
          and all(isinstance(f, str) and _safe_relative(f) for f in doc["files"]))
    if not ok:
        raise OutFolderError(f"{folder}: {MANIFEST} is not a spa-mj manifest; refusing to replace the folder")
    return doc


def _safe_relative(rel: str) -> bool:
    pp = PurePosixPath(rel)
    return bool(rel) and not pp.is_absolute() and ".." not in pp.parts and "\\" not in rel


def _write_manifest(folder: Path, kind: str, files: list[str]) -> None:
    doc = {"written_by": f"spa-mj {__version__}", "kind": kind, "files": sorted(files)}
    write_text_atomic(folder / MANIFEST, json.dumps(doc, indent=2) + "\n")


def _files_in(folder: Path) -> list[str]:
    """Relative POSIX paths of every file under ``folder`` except the manifest."""
    out = []
    for dirpath, _dirs, files in os.walk(folder):
        for f in files:
            rel = (Path(dirpath) / f).relative_to(folder).as_posix()
            if rel != MANIFEST:
                out.append(rel)
    return out


def _is_tool_temp(name: str) -> bool:
    return name.startswith(".") and (_TMP in name or _OLD in name or name.endswith(_LOCK))


def _foreign(folder: Path, kind: str) -> str | None:
    """Why ``folder`` must not be replaced by a ``kind`` output, or None if it may."""
    if not os.path.lexists(folder):
        return None
    if folder.is_symlink() or not folder.is_dir():
        return "exists and is not a folder"
    with os.scandir(folder) as it:
        if next(it, None) is None:
            return None
    man = read_manifest(folder)
    if man is None:
        return f"is not empty and holds no {MANIFEST} (not an earlier spa-mj output)"
    if man["kind"] != kind:
        return f"holds a spa-mj '{man['kind']}' output, not a '{kind}' one"
    listed = set(man["files"]) | {MANIFEST}
    if kind in _STUDY_FILES:
        for entry in os.scandir(folder):
            if entry.name == "runs" and entry.is_dir(follow_symlinks=False):
                for point in os.scandir(entry.path):
                    if _is_tool_temp(point.name):
                        continue
                    why = _foreign(Path(point.path), "run")
                    if why:
                        return f"runs/{point.name} {why}"
            elif not (entry.name in listed and entry.is_file(follow_symlinks=False)) and not _is_tool_temp(entry.name):
                return f"holds {entry.name}, which spa-mj did not write"
        return None
    dirs = {str(PurePosixPath(f).parent) for f in listed} | {"."}
    dirs |= {str(p) for f in listed for p in PurePosixPath(f).parents}
    for dirpath, dirnames, files in os.walk(folder):
        base = Path(dirpath).relative_to(folder)
        for d in dirnames:
            rel = (base / d).as_posix()
            if rel not in dirs or os.path.islink(os.path.join(dirpath, d)):
                return f"holds {rel}/, which spa-mj did not write"
        for f in files:
            rel = (base / f).as_posix()
            if rel not in listed or os.path.islink(os.path.join(dirpath, f)):
                return f"holds {rel}, which spa-mj did not write"
    return None


def _remove_output(folder: Path) -> None:
    """Remove the files ``folder``'s manifest lists, then its empty folders.

    Anything left (a file that appeared while it was being replaced) is kept,
    under the visible name ``FOLDER.kept-N``, and a warning says so.
    """
    try:
        man = read_manifest(folder)
    except OutFolderError:
        man = None
    for rel in (man["files"] if man else []) + [MANIFEST]:
        p = folder / rel
        if p.is_file() and not p.is_symlink():
            p.unlink()
    for dirpath, _dirs, _files in os.walk(folder, topdown=False):
        try:
            os.rmdir(dirpath)
        except OSError:
            pass
    if os.path.lexists(folder):
        name = folder.name.split(_OLD)[0].lstrip(".") or "output"
        kept = folder.with_name(f"{name}.kept-{secrets.token_hex(3)}")
        os.rename(folder, kept)
        print(f"spa-mj: warning: files not written by spa-mj appeared while replacing {name}; kept in {kept}",
              file=sys.stderr)


def _clean_stale(target: Path) -> None:
    """Remove ``target``'s stale temporaries (call while holding its claim).

    An earlier output moved aside by a writer that died before its new folder
    was in place is put back as ``target`` when ``target`` is missing.
    """
    tmp, old = f".{target.name}{_TMP}", f".{target.name}{_OLD}"
    olds = []
    for entry in os.scandir(target.parent):
        if entry.name.startswith(tmp):
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(entry.path, ignore_errors=True)
            else:
                os.unlink(entry.path)
        elif entry.name.startswith(old) and entry.is_dir(follow_symlinks=False):
            olds.append(Path(entry.path))
    if olds and not os.path.lexists(target):
        olds.sort(key=lambda p: p.stat().st_mtime)
        os.rename(olds.pop(), target)
    for p in olds:
        _remove_output(p)


def clean_stale_in(folder: Path) -> None:
    """Remove the stale temporaries of every unclaimed output inside ``folder``."""
    names = set()
    for entry in os.scandir(folder):
        for tag in (_TMP, _OLD, _LOCK):
            if entry.name.startswith(".") and tag in entry.name:
                names.add(entry.name[1:].split(tag)[0])
    for name in names:
        claim = _try_claim(folder / name)
        if claim is not None:
            try:
                _clean_stale(folder / name)
            finally:
                claim.release()


# ------------------------------------------------------------ the folders


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class _Claimed:
    """Shared entry of :class:`atomic_folder` and :class:`study_folder`:
    resolve, create the parents, claim, clean stale temporaries, check."""

    def __init__(self, target: str | os.PathLike, kind: str):
        self.given, self.kind = target, kind
        self.claim: _Claim | None = None
        self.made: list[Path] = []

    def _open(self) -> Path:
        try:
            t = Path(os.fsdecode(self.given)).resolve()
        except (OSError, ValueError, RuntimeError) as exc:
            raise OutFolderError(f"{self.given}: not a usable folder name ({exc})") from None
        if t.parent == t or not t.name:
            raise OutFolderError(f"{t}: cannot write an output over the filesystem root")
        self.target = t
        try:
            for attempt in range(3):
                self._make_parents(t)
                try:
                    self.claim = _Claim(t).acquire()
                    break
                except FileNotFoundError:  # another writer removed a parent it had made: again
                    if attempt == 2:
                        raise
            _clean_stale(t)
            why = _foreign(t, self.kind)
            if why:
                raise OutFolderError(f"{t}: {why}; refusing to replace it")
        except OutFolderError:
            self._close()
            raise
        except (OSError, ValueError) as exc:
            self._close()
            where = getattr(exc, "filename", None) or t
            raise OutFolderError(f"{t}: cannot write there ({getattr(exc, 'strerror', None) or exc}: {where})") from None
        return t

    def _make_parents(self, t: Path) -> None:
        """Create the missing parents of ``t``, remembering which (removed again on failure)."""
        for p in reversed([t.parent, *t.parent.parents]):
            if not os.path.lexists(p):
                try:
                    os.mkdir(p)
                    self.made.append(p)
                except FileExistsError:  # made by a concurrent writer
                    pass
        if not t.parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR), str(t.parent))

    def _close(self) -> None:
        if self.claim is not None:
            self.claim.release()
            self.claim = None
        for p in reversed(self.made):
            try:
                os.rmdir(p)
            except OSError:
                break
        self.made = []


class atomic_folder(_Claimed):
    """Context manager: yields a temporary folder that becomes ``target`` on success.

    Parameters
    ----------
    target : str or path-like
        The output folder.
    kind : str
        One of :data:`KINDS`; an existing ``target`` must hold an output of
        the same kind (or be empty) to be replaced.

    Entering checks that ``target`` is writable and replaceable and claims it
    against concurrent writers, so a bad ``--out`` is refused (exit 2) before
    any run starts. On success the manifest is written, the earlier output (if
    any) is moved aside, the new folder renamed into place and the old files
    removed. On an exception the temporary folder is removed and ``target`` is
    untouched.

    Raises
    ------
    OutFolderError
        On entering: ``target`` cannot be written, holds something that is not
        an earlier output of this kind, or is being written by another process.
    """

    def __init__(self, target: str | os.PathLike, kind: str):
        if kind not in KINDS:
            raise ValueError(f"atomic_folder kind must be one of {KINDS}, got {kind!r}")
        super().__init__(target, kind)
        self.files: list[str] = []

    def __enter__(self) -> Path:
        t = self._open()
        try:
            self.tmp = Path(tempfile.mkdtemp(prefix=f".{t.name}{_TMP}", dir=t.parent))
            os.chmod(self.tmp, 0o777 & ~_umask())
        except OSError as exc:
            self._close()
            raise OutFolderError(f"{t}: cannot write there ({exc.strerror or exc})") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self._commit()
        finally:
            if os.path.lexists(self.tmp):
                shutil.rmtree(self.tmp, ignore_errors=True)
            if exc_type is None and os.path.isdir(self.target):
                self.made = []  # the parents now hold the output
            self._close()
        return False

    def _commit(self) -> None:
        t = self.target
        self.files = sorted(_files_in(self.tmp))
        _write_manifest(self.tmp, self.kind, self.files)
        why = _foreign(t, self.kind)  # re-checked: something may have appeared during the run
        if why:
            kept = t.with_name(f"{t.name}.new-{secrets.token_hex(3)}")
            os.rename(self.tmp, kept)
            raise OutFolderError(f"{t}: {why}; refusing to replace it (the new output is in {kept})")
        old = None
        if os.path.lexists(t):
            old = t.with_name(f".{t.name}{_OLD}{os.getpid()}-{secrets.token_hex(4)}")
            os.rename(t, old)
        try:
            os.rename(self.tmp, t)
        except BaseException:
            if old is not None:
                os.rename(old, t)
            raise
        if old is not None:
            _remove_output(old)


class study_folder(_Claimed):
    """Context manager for a study folder written in place (``spa-mj sweep``).

    ``target`` (created) holds ``summary.json``, ``summary.csv``, the study
    figures ``study_<metric>.png`` and ``runs/``, one :class:`atomic_folder`
    output per point. It is claimed for the whole
    study, must be absent, empty or an earlier study, and gets a manifest of
    kind ``sweep`` at once, so that an interrupted study is recognised and
    resumed. Yields ``target`` (resolved).

    ``kind`` (default ``sweep``) and ``files``, the names the study may hold
    beside ``runs/``, let another study command (``spa-mj tune``) use the same
    folder discipline under its own kind.
    """

    def __init__(self, target: str | os.PathLike, kind: str = "sweep", files: tuple[str, ...] | None = None):
        if files is not None:
            _STUDY_FILES[kind] = tuple(files)
        elif kind not in _STUDY_FILES:
            raise ValueError(f"study_folder kind {kind!r} has no file list")
        super().__init__(target, kind)

    def __enter__(self) -> Path:
        t = self._open()
        try:
            if not t.exists():
                t.mkdir()
                self.made.append(t)
            (t / "runs").mkdir(exist_ok=True)
            _write_manifest(t, self.kind, _study_files(t, self.kind))
            for folder in (t, t / "runs"):
                clean_stale_in(folder)
        except OSError as exc:
            self._close()
            raise OutFolderError(f"{t}: cannot write there ({exc.strerror or exc})") from None
        return t

    def __exit__(self, exc_type, exc, tb):
        try:
            t = self.target
            self.made = []
            if os.path.isdir(t / "runs"):
                clean_stale_in(t / "runs")  # what a worker process killed mid-point left behind
            _write_manifest(t, self.kind, _study_files(t, self.kind))
        except OSError:
            if exc_type is None:
                raise
        finally:
            self._close()
        return False


def _study_files(t: Path, kind: str) -> list[str]:
    """The files of a study folder the tool wrote: its kind's files (the summaries)
    and the study figures ``study_<metric>.png``."""
    out = [f for f in (*_STUDY_FILES[kind], _REPORT) if (t / f).is_file()]
    for entry in os.scandir(t):
        name = entry.name
        if name.startswith(_STUDY_FIGURE[0]) and name.endswith(_STUDY_FIGURE[1]) and entry.is_file(follow_symlinks=False):
            out.append(name)
    return sorted(out)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` through a temporary sibling renamed into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{_TMP}", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return path
