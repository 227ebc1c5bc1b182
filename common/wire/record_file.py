"""What the ``.cfxrec`` and MCAP recordings share as files: creating, opening, checking, closing.

Both formats' writers and readers refuse the same bad arguments and report a
file that cannot be created or opened with the same :class:`~common.errors.RecordError`,
so a caller handles either format the same way (``common.wire.records``).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from common.closable import Closable
from common.errors import ConfigError, RecordError
from common.files import WriteFailed
from common.wire.keys import Keys

_BUFFER_BYTES = 1 << 20  # file buffer of a writer [bytes]


@contextlib.contextmanager
def _opening(path: Path) -> Iterator[None]:
    """Turn the OS's refusal to open or read ``path`` into a :class:`RecordError`."""
    try:
        yield
    except FileNotFoundError:
        raise RecordError(path, "no such file") from None
    except IsADirectoryError:
        raise RecordError(path, "is a directory, not a recording") from None
    except OSError as exc:
        raise RecordError(path, f"cannot open it ({exc.strerror or exc})") from None


def open_to_read(path: Path) -> IO[bytes]:
    """``path`` opened for reading; the caller closes it.

    Raises:
        RecordError: a missing file, a directory, or one the OS refuses to open.
    """
    with _opening(path):
        return open(path, "rb")  # noqa: SIM115  # callers close it


def first_bytes(path: Path, n: int) -> bytes:
    """The first ``n`` bytes of ``path`` (fewer if it is shorter).

    Raises:
        RecordError: a missing file, a directory, or one the OS refuses to read.
    """
    with _opening(path), open(path, "rb") as f:
        return f.read(n)


def starts_with(magic: bytes) -> str:
    """How a file whose first bytes are ``magic`` begins, for an error message."""
    return "is empty" if not magic else f"starts with {magic!r}"


def check_magic(f: IO[bytes], path: Path, magic: bytes, what: str) -> None:
    """Read ``magic`` off the start of ``f``.

    Raises:
        RecordError: ``f`` starts otherwise: it is not ``what`` (e.g. "an MCAP file").
    """
    got = f.read(len(magic))
    if got != magic:
        raise RecordError(path, f"not {what}: it {starts_with(got)}, expected magic {magic!r}")


class RecordFileWriter(Closable):
    """A recording's file as a writer of either format holds it: created, buffered, closed once.

    A subclass creates the file with :meth:`_create`, writes its header inside
    :meth:`_abandoning`, defines ``sync`` and, if its format ends the file with
    more than the records, :meth:`_finish`.

    Args:
        path: the file to create.
        cell: the cell being recorded (one key segment).
        note: free text stored in the header.

    Raises:
        ConfigError: ``cell`` is not one key segment, or ``note`` not a str.
    """

    def __init__(self, path: str | os.PathLike[str], cell: str, note: str) -> None:
        Keys(cell)  # checks the cell name
        if type(note) is not str:
            raise ConfigError("note", note, "must be a str")
        self.path = Path(path)
        self.records = 0
        self._file: IO[bytes] | None = None

    def sync(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Finish the file, sync and close it; idempotent. The file is closed even if that fails.

        Raises:
            WriteFailed: the last records (or the format's ending) could not be written.
        """
        if self._file is None:
            return
        try:
            self._finish()
            self.sync()
        finally:
            self._abandon()

    # -------------------------------------------------------------- for subclasses
    def _create(self, overwrite: bool) -> IO[bytes]:
        """Create the file (replace one only with ``overwrite``) and hold it until :meth:`close`.

        Raises:
            RecordError: the file cannot be created (exists, no such directory, ...).
        """
        try:
            self._file = open(  # noqa: SIM115  # closed by close()
                self.path, "wb" if overwrite else "xb", buffering=_BUFFER_BYTES
            )
        except FileExistsError:
            raise RecordError(self.path, "already exists; refusing to overwrite it") from None
        except OSError as exc:
            raise RecordError(self.path, f"cannot create it ({exc.strerror or exc})") from None
        return self._file

    @contextlib.contextmanager
    def _abandoning(self) -> Iterator[None]:
        """Close the file unwritten if the block raises :class:`WriteFailed` (writing the header)."""
        try:
            yield
        except WriteFailed:
            self._abandon()
            raise

    def _checked_sample(self, key: str, payload: bytes, recv_ns: int | None) -> int:
        """The sample's ``recv_ns`` (default: ``time.monotonic_ns()`` now), its types checked.

        Raises:
            RecordError: the writer is closed.
            TypeError: a value of the wrong type.
        """
        if self._file is None:
            raise RecordError(self.path, "writer is closed")
        if recv_ns is None:
            recv_ns = time.monotonic_ns()
        if type(key) is not str or type(payload) is not bytes or type(recv_ns) is not int:
            raise TypeError(
                "write(key: str, payload: bytes, recv_ns: int), got "
                f"({type(key).__name__}, {type(payload).__name__}, {type(recv_ns).__name__})"
            )
        return recv_ns

    def _failed(self, exc: OSError) -> WriteFailed:
        """The :class:`WriteFailed` for an OS refusal to write the file."""
        return WriteFailed(f"cannot write {self.path}: {exc}")

    def _finish(self) -> None:
        """Write what ends the file besides its records (none by default); :meth:`close` calls it."""

    def _abandon(self) -> None:
        """Close the file without writing what is still buffered (it could not be written)."""
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(OSError):  # the flush failed again: the caller has the first error
                f.close()
