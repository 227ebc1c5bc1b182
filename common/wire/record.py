"""The ClipFix record format: every bus sample of a cell, as received, in one append-only file.

Layout (format 1)::

    b"CFXREC1\\n"                                   8 magic bytes
    {"format": 1, "cell": str,                     msgpack map: the header
     "created_unix_s": float, "note": str}
    [recv_ns: int, key: str, payload: bin]         msgpack array, one per sample,
    [recv_ns: int, key: str, payload: bin]         in the order received
    ...

- ``recv_ns`` is ``time.monotonic_ns()`` of the recording process when the
  sample arrived [ns] (only differences between records mean anything);
  ``key`` the sample's full key expression; ``payload`` its bytes exactly as
  they crossed the bus (``common.wire.messages.decode`` reads them). The file holds no
  other framing: records are packed back to back with ``msgpack.Packer`` and
  read with a streaming ``msgpack.Unpacker``, so reading takes constant memory
  whatever the length of the run.
- A recording cut short (a crash, a SIGKILL mid-write, a full disk) ends in a
  partial record. The reader logs it, counts its bytes in ``RecordReader.truncated_bytes`` and stops
  there: every record before it is good. A corrupted length prefix that points
  past the end of the file looks the same and is reported the same way.
- Anything else that is not a record -- bytes that are not msgpack, an object
  that is not ``[int, str, bin]`` -- raises :class:`~common.errors.RecordError`
  naming the record's index and byte offset.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgpack

from common.errors import ConfigError, RecordError
from common.files import sync_to_disk
from common.wire.keys import Keys
from common.wire.record_file import RecordFileWriter, check_magic, open_to_read

logger = logging.getLogger(__name__)

MAGIC = b"CFXREC1\n"
FORMAT = 1
_READ_BYTES = 1 << 16  # bytes an Unpacker reads at a time
# Exceptions msgpack raises for bytes that are not msgpack (FormatError, StackError
# and ExtraData are ValueErrors, BufferFull an UnpackException; bad UTF-8 in a str
# is a UnicodeDecodeError, a ValueError too).
_NOT_MSGPACK = (ValueError, TypeError, msgpack.UnpackException)


class Record(NamedTuple):
    """One bus sample as recorded."""

    recv_ns: int  # time.monotonic_ns() of the recorder at receipt [ns]
    key: str  # the sample's key expression
    payload: bytes  # the sample's bytes as they crossed the bus


@dataclass(frozen=True)
class RecordHeader:
    """What a recording says about itself."""

    format: int  # record format version (FORMAT)
    cell: str  # cell namespace the recording was made on
    created_unix_s: float  # wall-clock time the file was created [s since the epoch]
    note: str  # free text given to the recorder


class RecordWriter(RecordFileWriter):
    """Writes a recording; use as a context manager so the file is synced and closed.

    Records are buffered in this process until :meth:`sync` (or :meth:`close`)
    hands them to the OS and waits until they are on disk: what a crash loses is
    what was written since the last sync. The caller decides how often
    (``services.recorder.node`` syncs every 0.5 s).

    Args:
        path: the file to create.
        cell: the cell being recorded (one key segment).
        note: free text stored in the header.
        overwrite: replace an existing file (default: refuse).

    Raises:
        RecordError: the file cannot be created (exists, no such directory, ...).
        WriteFailed: its header cannot be written (disk full, an I/O error).
        ConfigError: ``cell`` is not one key segment.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        cell: str,
        note: str = "",
        *,
        overwrite: bool = False,
    ) -> None:
        super().__init__(path, cell, note)
        self._packer = msgpack.Packer(use_bin_type=True)
        file = self._create(overwrite)
        self.header = RecordHeader(FORMAT, cell, time.time(), note)
        header = {
            "format": self.header.format,
            "cell": self.header.cell,
            "created_unix_s": self.header.created_unix_s,
            "note": self.header.note,
        }
        with self._abandoning():
            file.write(MAGIC + self._packer.pack(header))
            self.sync()

    def write(self, key: str, payload: bytes, recv_ns: int | None = None) -> None:
        """Append one sample.

        Args:
            key: the sample's key expression.
            payload: its bytes.
            recv_ns: when it was received [ns, time.monotonic_ns()]; default: now.

        Raises:
            RecordError: the writer is closed.
            TypeError: a value of the wrong type (the file is left unchanged).
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
        """
        recv_ns = self._checked_sample(key, payload, recv_ns)
        assert self._file is not None  # _checked_sample refuses a closed writer
        try:
            self._file.write(self._packer.pack([recv_ns, key, payload]))
        except OSError as exc:
            raise self._failed(exc) from exc
        self.records += 1

    def sync(self) -> None:
        """Hand everything written so far to the OS and wait until it is on disk (fsync).

        A file that cannot be synced (a pipe, ``/dev/null``) is only flushed.

        Raises:
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
        """
        if self._file is not None:
            sync_to_disk(self._file.flush, self._file, self.path)


class RecordReader:
    """Reads a recording lazily: iterate it for :class:`Record` s, one at a time.

    The header is read and checked at construction. Each iteration opens the
    file anew, so a reader can be iterated more than once; only one record (and
    the Unpacker's read buffer) is held at a time.

    Attributes:
        path: the file.
        header: its :class:`RecordHeader`.
        records: records yielded by the last iteration.
        truncated_bytes: bytes of a partial last record the last complete
            iteration ignored (0: the file ends on a record boundary).

    Raises:
        RecordError: a missing or unreadable file, wrong magic, a bad header
            (here), or a corrupt record in the middle (while iterating).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.records = 0
        self.truncated_bytes = 0
        with open_to_read(self.path) as f:
            self.header, self._data_offset = self._read_header(f)

    def __iter__(self) -> Iterator[Record]:
        with open_to_read(self.path) as f:
            self._read_header(f)  # the same checks again: the file may have been replaced
            yield from self._records(f)

    # -------------------------------------------------------------- private
    def _read_header(self, f: IO[bytes]) -> tuple[RecordHeader, int]:
        check_magic(f, self.path, MAGIC, "a ClipFix recording")
        unpacker = msgpack.Unpacker(f, raw=False, read_size=_READ_BYTES)
        try:
            raw = unpacker.unpack()
        except msgpack.OutOfData:
            raise RecordError(self.path, "bad header: the file ends inside it") from None
        except _NOT_MSGPACK as exc:
            raise RecordError(self.path, f"bad header: not msgpack ({exc or type(exc).__name__})") from None
        header = self._check_header(raw)
        return header, len(MAGIC) + unpacker.tell()

    def _check_header(self, raw: Any) -> RecordHeader:
        def bad(reason: str) -> RecordError:
            return RecordError(self.path, f"bad header: {reason}")

        if type(raw) is not dict:
            raise bad(f"expected a map, got {type(raw).__name__}")
        fmt = raw.get("format")
        if type(fmt) is not int:
            raise bad(f"format: expected an int, got {fmt!r}")
        if fmt != FORMAT:
            raise bad(f"format {fmt} is not supported (this reader knows format {FORMAT})")
        cell = raw.get("cell")
        try:
            if not isinstance(cell, str):
                raise ConfigError("cell", cell, "must be a str")
            Keys(cell)
        except ConfigError:
            raise bad(f"cell: expected one key segment, got {cell!r}") from None
        created = raw.get("created_unix_s")
        if not isinstance(created, int | float) or isinstance(created, bool) or not math.isfinite(created):
            raise bad(f"created_unix_s: expected a finite number, got {created!r}")
        note = raw.get("note")
        if not isinstance(note, str):
            raise bad(f"note: expected a str, got {note!r}")
        return RecordHeader(fmt, cell, float(created), note)

    def _records(self, f: IO[bytes]) -> Iterator[Record]:
        self.records = 0
        self.truncated_bytes = 0
        f.seek(self._data_offset)
        unpacker = msgpack.Unpacker(f, raw=False, read_size=_READ_BYTES)
        index = 0
        while True:
            offset = self._data_offset + unpacker.tell()
            try:
                raw = unpacker.unpack()
            except msgpack.OutOfData:
                break
            except _NOT_MSGPACK as exc:
                raise self._corrupt(index, offset, f"not msgpack ({exc or type(exc).__name__})") from None
            if (
                type(raw) is not list
                or len(raw) != 3
                or type(raw[0]) is not int
                or type(raw[1]) is not str
                or type(raw[2]) is not bytes
            ):
                want = "[recv_ns: int, key: str, payload: bin]"
                raise self._corrupt(index, offset, f"expected {want}, got {_shape(raw)}")
            self.records = index = index + 1
            yield Record(raw[0], raw[1], raw[2])
        # The Unpacker has read to the end of the file: what it holds unparsed is a
        # partial last record.
        end = f.tell()
        self.truncated_bytes = end - offset
        if self.truncated_bytes:
            logger.warning(
                "%s: last record truncated: %d bytes at offset %d ignored (the %d records before are good)",
                self.path,
                self.truncated_bytes,
                offset,
                index,
            )

    def _corrupt(self, index: int, offset: int, reason: str) -> RecordError:
        return RecordError(self.path, f"record {index} at byte {offset} is corrupt: {reason}")


def _shape(value: Any) -> str:
    """A short description of what a record turned out to be, for an error message."""
    if type(value) is list:
        return "[" + ", ".join(type(v).__name__ for v in value[:4]) + (", ...]" if len(value) > 4 else "]")
    return type(value).__name__
