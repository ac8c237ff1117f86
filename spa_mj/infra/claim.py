"""The claim on writing an output folder: an ``flock`` that dies with the process that took it.

A writer of ``DIR`` holds an exclusive ``flock`` on ``.DIR.spa-mj-lock`` next
to it (:class:`Claim`). The kernel drops the lock when the last descriptor of
its open file is closed, which happens when the claiming process dies, even
by ``kill -9`` — but a child made by ``fork`` (a worker of a process pool)
inherits the descriptor, and would keep the lock alive after its parent's
death. So:

- every held claim is registered (:data:`_HELD`), and a forked worker calls
  :func:`release_inherited` first thing: it closes its copies of the
  descriptors (without unlocking: the parent's copy still holds the lock);
- :func:`die_with_parent` makes a worker exit when its parent dies (Linux
  ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, and a check that the parent is still
  the one that started it), so that no orphan goes on computing.

Processes started by ``exec`` (spawned workers, subprocesses) do not inherit
the descriptor: it is opened with ``O_CLOEXEC``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import signal
from pathlib import Path

__all__ = ["Claim", "ClaimRefused", "try_claim", "release_inherited", "die_with_parent", "worker_init"]

LOCK_SUFFIX = ".spa-mj-lock"

_HELD: set[int] = set()
"""Descriptors of the claims this process holds (closed in forked children)."""


class ClaimRefused(ValueError):
    """Another process holds the claim."""


class Claim:
    """Exclusive claim on writing ``target``: an ``flock`` on ``.NAME.spa-mj-lock``.

    After locking, the lock file's inode is compared with the one now at its
    path: a releaser unlinks the file before unlocking, so a process that
    locked an unlinked inode retries on the new file instead of sharing it.
    """

    def __init__(self, target: Path):
        self.target = target
        self.path = target.parent / f".{target.name}{LOCK_SUFFIX}"
        self.fd: int | None = None

    def acquire(self) -> "Claim":
        for _ in range(100):
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NONBLOCK, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise ClaimRefused(f"{self.target} is being written by another spa-mj process") from None
                raise
            try:
                st = os.stat(self.path)
            except FileNotFoundError:
                st = None
            mine = os.fstat(fd)
            if st is not None and (st.st_ino, st.st_dev) == (mine.st_ino, mine.st_dev):
                self.fd = fd
                _HELD.add(fd)
                return self
            os.close(fd)  # locked a file its holder had already unlinked: retry
        raise ClaimRefused(f"{self.target} is being written by another spa-mj process")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)
        except OSError:
            pass
        _HELD.discard(self.fd)
        os.close(self.fd)
        self.fd = None


def try_claim(target: Path) -> Claim | None:
    """The claim on ``target`` if nobody holds it, else None."""
    try:
        return Claim(target).acquire()
    except (ClaimRefused, OSError):
        return None


def release_inherited() -> None:
    """In a forked child: close the inherited descriptors of the parent's claims.

    No ``LOCK_UN``: that would release the parent's lock too (an ``flock``
    belongs to the open file, shared by both descriptors); closing only drops
    this process's reference.
    """
    for fd in list(_HELD):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


def die_with_parent(parent: int) -> None:
    """Make this (worker) process exit when its parent ``parent`` dies.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; then, for a parent that died
    before the call, the parent id is checked. Elsewhere only the check.
    """
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:
        os._exit(1)


def worker_init(parent: int) -> None:
    """Initializer of a pool worker: drop the inherited claims, die with ``parent``."""
    release_inherited()
    die_with_parent(parent)
