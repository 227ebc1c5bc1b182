"""Opening a recording of either format (``.cfxrec`` or MCAP) by its first bytes, and what both share."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Protocol

from common.errors import RecordError
from common.wire import record, record_mcap
from common.wire.record import Record, RecordHeader
from common.wire.record_file import first_bytes, starts_with


class RecordSource(Protocol):
    """What a reader of either format offers: iterate it for :class:`~common.wire.record.Record` s."""

    path: Path
    header: RecordHeader
    records: int  # records yielded by the last iteration
    truncated_bytes: int  # bytes of a cut-short end the last complete iteration ignored

    def __iter__(self) -> Iterator[Record]: ...


class RecordSink(Protocol):
    """What a writer of either format offers (``services.recorder.node`` writes through it)."""

    path: Path
    records: int

    def write(self, key: str, payload: bytes, recv_ns: int | None = None) -> None: ...

    def sync(self) -> None: ...

    def close(self) -> None: ...


def open_record(path: str | os.PathLike[str]) -> RecordSource:
    """A reader of the recording at ``path``, ``.cfxrec`` or MCAP, told apart by its magic bytes.

    Either yields the same ``Record(recv_ns, key, payload)`` for the same
    samples: the payloads byte for byte, in the order they were received.

    Raises:
        RecordError: a missing or unreadable file, one of neither format, or a
            bad header.
    """
    p = Path(path)
    magic = first_bytes(p, max(len(record.MAGIC), len(record_mcap.MAGIC)))
    if magic.startswith(record_mcap.MAGIC):
        return record_mcap.McapRecordReader(p)
    if magic.startswith(record.MAGIC):
        return record.RecordReader(p)
    expected = f"{record.MAGIC!r} (.cfxrec) or {record_mcap.MAGIC!r} (MCAP)"
    raise RecordError(p, f"not a recording: it {starts_with(magic)}, expected {expected}")
