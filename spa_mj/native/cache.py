"""Where the compiled kernels and callbacks are cached across processes (numba's on-disk cache).

Every compiled function of :mod:`spa_mj.native` is declared with
``cache=True``: the first process that needs it compiles it and writes the
machine code to disk, later processes load it (a cold ``spa-mj simulate
--engine mujoco`` then spends a fraction of a second instead of seconds of
JIT). :func:`configure` picks the folder before anything is compiled:

* ``NUMBA_CACHE_DIR`` when the user has set it (numba's own layout beneath it;
  caching is off when it cannot be created or written);
* otherwise ``$XDG_CACHE_HOME/spa_mj/numba/<tag>`` (``~/.cache/spa_mj/numba/<tag>``
  when ``XDG_CACHE_HOME`` is unset), where ``<tag>`` is a hash of the
  sources of this package and numba's version. numba revalidates a cache
  entry against the timestamp of the file that defines the function only,
  while a compiled callback also holds code from the other files here
  (the memory intrinsics, the layout constants): the tag keeps an edit of any
  of them from meeting code compiled from the old sources.

The chosen folder is exported as ``NUMBA_CACHE_DIR`` (so worker processes
use the same one). Several processes may compile at once: numba writes each
cache file to a temporary name and renames it into place (an atomic
replace), so a reader sees an old file or a whole new one, never a torn
write. When no folder can be created and written, caching is off
(:data:`ENABLED` False) and every process compiles for itself.

Clearing the cache is deleting the folder (``rm -rf ~/.cache/spa_mj/numba``):
the next run compiles again. Folders of older tags are not removed
automatically.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

__all__ = ["ENABLED", "FOLDER", "configure", "default_folder", "source_tag"]

_HERE = Path(__file__).resolve().parent


def source_tag() -> str:
    """12 hex digits: a hash of this package's ``*.py`` sources and numba's version."""
    h = hashlib.sha256()
    try:
        from importlib.metadata import version

        h.update(version("numba").encode())
    except Exception:  # no metadata: the sources alone
        pass
    for path in sorted(_HERE.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:12]


def default_folder(environ=os.environ) -> Path:
    """``$XDG_CACHE_HOME/spa_mj/numba/<tag>``, or ``~/.cache/spa_mj/numba/<tag>``."""
    base = environ.get("XDG_CACHE_HOME") or ""
    root = Path(base) if base and os.path.isabs(base) else Path.home() / ".cache"
    return root / "spa_mj" / "numba" / source_tag()


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


def configure(environ=os.environ) -> tuple[bool, Path | None]:
    """Choose the cache folder (see the module doc); return ``(enabled, folder)``.

    Sets ``environ["NUMBA_CACHE_DIR"]`` when it was unset and the default
    folder is writable, and makes numba re-read its configuration.
    """
    given = environ.get("NUMBA_CACHE_DIR", "")
    if given:
        folder = Path(given)
        if not _writable(folder):  # numba would fail at the first cached function: compile instead
            return False, None
    else:
        folder = default_folder(environ)
        if not _writable(folder):
            return False, None
        environ["NUMBA_CACHE_DIR"] = str(folder)
    try:
        from numba.core import config

        config.reload_config()
    except ImportError:
        pass
    return True, folder


ENABLED, FOLDER = configure()
