"""Files that are never half-written: a temporary file beside the target, fsynced, renamed over it.

A reader sees the old file or the new one, never part of one, whatever
happens to the writer (a crash, a full disk). Every failure to write is a
:class:`WriteFailed`, which the CLIs turn into ``common.cli.EXIT_WRITE_FAILED``.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# Files get the mode a plain open() would give them: 0666 less the umask.
FILE_MODE = 0o666 & ~_umask()


class WriteFailed(OSError):
    """A file could not be written (disk full, permissions, no such folder): its own exit code."""


def sync_to_disk(flush: Callable[[], None], f: IO[bytes], path: Path) -> None:
    """``flush()`` what the writer buffers into ``f``, then wait until ``f`` is on disk (fsync).

    A file that cannot be synced (a pipe, ``/dev/null``) is only flushed.

    Raises:
        WriteFailed: the OS refused the bytes (disk full, an I/O error).
    """
    try:
        flush()
        os.fsync(f.fileno())
    except OSError as exc:
        if exc.errno != errno.EINVAL:  # EINVAL: not a file that can be synced
            raise WriteFailed(f"cannot write {path}: {exc}") from exc


def write_atomic(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` through ``write(file)`` to a temporary file, fsync it, rename it over ``path``.

    The folder is made if missing. On any failure the temporary file is
    removed and ``path`` is left as it was.

    Raises:
        WriteFailed: an OSError on the way, with the path in its message.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise WriteFailed(f"cannot write {path}: {exc}") from exc
    try:
        os.fchmod(fd, FILE_MODE)  # mkstemp's 0600 would hide results from the user's group
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError):
            raise WriteFailed(f"cannot write {path}: {exc}") from exc
        raise


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` whole; see :func:`write_atomic`."""

    def write(f: IO[bytes]) -> None:
        f.write(text.encode())

    write_atomic(path, write)


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` whole; see :func:`write_atomic`."""
    write_text(path, json.dumps(obj, indent=1, sort_keys=True) + "\n")
