"""Durable files: atomic replacement with fsync, file records, private temporary folders.

:func:`write_bytes_atomic` (and :func:`write_text_atomic`, :func:`save_figure_atomic`
for a matplotlib figure) is the one way the tool replaces a file: the bytes go to a temporary sibling, the file is
fsynced, renamed over the target, and the folder is fsynced, so that after a
crash (even a power loss) a reader finds the previous version or the new
one, complete. :func:`fsync_tree` makes a whole folder durable before the
rename that publishes it (:class:`spa_mj.infra.folders.atomic_folder`), and
:func:`file_record` is the size and SHA-256 recorded for every file of a
published folder, checked again when a study resumes.

:func:`private_tempdir` is a temporary folder outside any study (a dask
worker's point, ``spa-mj margin`` without ``--out``) whose name carries its
owner's process id and start time, ``PREFIX<pid>-<start>-<random>``;
:func:`clean_stale_tempdirs` removes those whose owner process is gone (killed
by ``kill -9``, say), and is called by the next run on that machine.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import secrets
import shutil
import tempfile
from pathlib import Path

__all__ = ["write_bytes_atomic", "write_text_atomic", "save_figure_atomic", "fsync_dir", "fsync_tree",
           "file_record", "private_tempdir", "clean_stale_tempdirs", "TEMP_PREFIXES"]

TEMP_PREFIXES = ("spa-mj-point-", "spa-mj-margin-")
"""The private temporary folders the tool makes in the system's temporary folder."""

_TMP = ".spa-mj-tmp-"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync the folder ``folder`` (its entries: a rename or a new file in it)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_file(path: str | os.PathLike) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | os.PathLike, data: bytes, mode: int = 0o666) -> Path:
    """Write ``data`` to ``path`` through a temporary sibling: write, fsync, rename, fsync the folder.

    Parameters
    ----------
    path : str or path-like
        The file to create or replace.
    data : bytes
        Its whole content.
    mode : int
        Permission bits before the umask (default ``0o666``).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{_TMP}", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    fsync_dir(path.parent)
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` as :func:`write_bytes_atomic` does."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def save_figure_atomic(fig, path: str | os.PathLike, **savefig) -> Path:
    """``fig.savefig`` into ``path`` (PNG) as :func:`write_bytes_atomic` does (``savefig``: its options)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig)
    return write_bytes_atomic(path, buf.getvalue(), 0o666)


def fsync_tree(folder: str | os.PathLike) -> None:
    """fsync every file under ``folder``, then every folder, deepest first."""
    for dirpath, _dirs, files in os.walk(folder, topdown=False):
        for f in files:
            p = os.path.join(dirpath, f)
            if not os.path.islink(p):
                _fsync_file(p)
        fsync_dir(dirpath)


def file_record(path: str | os.PathLike) -> dict:
    """``{"size": bytes, "sha256": hex digest}`` of the file ``path``."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return {"size": size, "sha256": h.hexdigest()}


# ------------------------------------------------------- private temporaries

_NAME = re.compile(r"^(?P<prefix>spa-mj-[a-z]+-)(?P<pid>[0-9]{1,10})-(?P<start>[0-9]{1,16})-[0-9a-f]{8}")


def _start_time(pid: int) -> int | None:
    """The start time of process ``pid`` (centiseconds since the epoch), None if it is gone."""
    try:
        import psutil

        return int(round(psutil.Process(pid).create_time() * 100))
    except ImportError:  # pragma: no cover - psutil comes with dask[distributed]
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass
        return -1
    except Exception:  # NoSuchProcess, AccessDenied, ZombieProcess
        return None


def _owner_alive(pid: int, start: int) -> bool:
    now = _start_time(pid)
    return now is not None and (now == -1 or abs(now - start) <= 2)


@contextlib.contextmanager
def private_tempdir(prefix: str):
    """Context manager: a new folder ``PREFIX<pid>-<start>-<random>`` in the system's
    temporary folder, removed on exit; a folder of a dead owner is removed by
    :func:`clean_stale_tempdirs`. ``prefix`` is one of :data:`TEMP_PREFIXES`."""
    if prefix not in TEMP_PREFIXES:
        raise ValueError(f"private_tempdir prefix must be one of {TEMP_PREFIXES}, got {prefix!r}")
    pid = os.getpid()
    start = _start_time(pid)
    path = Path(tempfile.mkdtemp(prefix=f"{prefix}{pid}-{max(start or 0, 0)}-{secrets.token_hex(4)}"))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def clean_stale_tempdirs(folder: str | os.PathLike | None = None) -> list[Path]:
    """Remove the private temporary folders in ``folder`` (default: the system's temporary
    folder) whose owner process is gone; return those removed. Folders of living
    owners, of other users, and names not of :func:`private_tempdir` are left alone."""
    folder = Path(folder if folder is not None else tempfile.gettempdir())
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    uid = os.getuid()
    for entry in entries:
        m = _NAME.match(entry.name)
        if m is None or m["prefix"] not in TEMP_PREFIXES:
            continue
        try:
            if not entry.is_dir(follow_symlinks=False) or entry.stat(follow_symlinks=False).st_uid != uid:
                continue
        except OSError:
            continue
        if _owner_alive(int(m["pid"]), int(m["start"])):
            continue
        shutil.rmtree(entry.path, ignore_errors=True)
        if not os.path.lexists(entry.path):
            removed.append(Path(entry.path))
    return removed
