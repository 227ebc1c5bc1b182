"""Reading an MCAP recording back, sample for sample: :class:`McapRecordReader`.

The layout is described in ``common.wire.record_mcap``.
"""

from __future__ import annotations

import base64
import json
import logging
import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from common.errors import ConfigError, RecordError
from common.wire.keys import Keys
from common.wire.record import FORMAT as CFXREC_FORMAT
from common.wire.record import Record, RecordHeader
from common.wire.record_file import check_magic, open_to_read
from common.wire.record_mcap.wire import KEY_META, MAGIC, MCAP_FORMAT, METADATA_NAME, RAW_SCHEMA, payload_of

logger = logging.getLogger("common.wire.record_mcap")

# What a damaged or cut-short file raises inside the mcap reader: its own errors, short
# reads parsed as numbers (struct), bad UTF-8 or a failed CRC (ValueError), a
# decompressor's error on a cut chunk (zstandard's ZstdError; lz4's RuntimeError).
_READ_ERRORS: tuple[type[Exception], ...] = (
    McapError,
    struct.error,
    ValueError,
    zlib.error,
    EOFError,
    zstandard.ZstdError,
    RuntimeError,
)


class McapRecordReader:
    """Reads an MCAP recording lazily, in the order written; ``common.wire.record.RecordReader``'s interface.

    Attributes:
        path: the file.
        header: its :class:`~common.wire.record.RecordHeader` (from the ``clipfix`` metadata).
        records: records yielded by the last iteration.
        truncated_bytes: bytes after the last whole record that the last complete
            iteration ignored (a file cut short).
        finished: the last complete iteration reached the file's footer (False:
            the writer never closed it).

    Raises:
        RecordError: a missing or unreadable file, not MCAP, no ClipFix metadata
            (here), or damage before the end of the file (while iterating).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self.records = 0
        self.truncated_bytes = 0
        self.finished = False
        with open_to_read(self.path) as f:
            self.header, self.clock_offset_ns = self._read_header(f)

    def __iter__(self) -> Iterator[Record]:
        with open_to_read(self.path) as f:
            yield from self._records(f)

    # -------------------------------------------------------------- private
    def _read_header(self, f: IO[bytes]) -> tuple[RecordHeader, int]:
        check_magic(f, self.path, MAGIC, "an MCAP file")
        f.seek(0)
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Header):
                    continue
                if isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                    return self._check_header(rec.metadata)
                break
        except _READ_ERRORS as exc:
            raise RecordError(self.path, f"bad MCAP header ({exc or type(exc).__name__})") from None
        raise RecordError(
            self.path, f"not a ClipFix recording: no {METADATA_NAME!r} metadata after the header"
        )

    def _check_header(self, meta: dict[str, str]) -> tuple[RecordHeader, int]:
        def bad(reason: str) -> RecordError:
            return RecordError(self.path, f"bad {METADATA_NAME} metadata: {reason}")

        if meta.get("format") != str(MCAP_FORMAT):
            raise bad(f"format {meta.get('format')!r} is not supported (this reader knows {MCAP_FORMAT})")
        cell = meta.get("cell", "")
        try:
            Keys(cell)
        except ConfigError:
            raise bad(f"cell: expected one key segment, got {cell!r}") from None
        try:
            created = float(meta["created_unix_s"])
            offset = int(meta["clock_offset_ns"])
        except (KeyError, ValueError) as exc:
            raise bad(f"created_unix_s and clock_offset_ns must be numbers ({exc})") from None
        return RecordHeader(CFXREC_FORMAT, cell, created, meta.get("note", "")), offset

    def _records(self, f: IO[bytes]) -> Iterator[Record]:
        self.records = 0
        self.truncated_bytes = 0
        self.finished = False
        size = os.fstat(f.fileno()).st_size
        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, bool] | None] = {}  # id -> (key, raw), None: a view channel
        records = StreamReader(f, validate_crcs=True).records
        good_end = 0  # the file offset after the last whole record read
        offset = self.clock_offset_ns
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except _READ_ERRORS as exc:
                now = os.fstat(f.fileno()).st_size
                # Stopped before the end: damage, not a cut; unless the file grew while it
                # was read (a recorder still writing it), whose end is then a chunk in progress.
                if f.tell() < now and now == size:
                    raise RecordError(
                        self.path, f"corrupt after byte {good_end}: {exc or type(exc).__name__}"
                    ) from None
                self.truncated_bytes = max(now - good_end, 0)
                logger.warning(
                    "%s: not closed by its writer (cut short?): %d bytes after byte %d ignored "
                    "(the %d records before are good)",
                    self.path,
                    self.truncated_bytes,
                    good_end,
                    self.records,
                )
                return
            good_end = f.tell()
            if isinstance(rec, McapMessage):
                where = channels.get(rec.channel_id, ())
                if where is None:
                    continue  # a view channel
                if not where:
                    raise RecordError(
                        self.path, f"a message before byte {good_end} on unknown channel {rec.channel_id}"
                    )
                key, raw = where
                payload = self._payload(rec.data, raw, good_end)
                self.records += 1
                yield Record(rec.log_time - offset, key, payload)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                bus_key = rec.metadata.get(KEY_META)
                raw = schemas.get(rec.schema_id) == RAW_SCHEMA
                channels[rec.id] = None if bus_key is None else (bus_key, raw)
            elif isinstance(rec, Footer):
                self.finished = True

    def _payload(self, data: bytes, raw: bool, where: int) -> bytes:
        try:
            if raw:
                return base64.b64decode(json.loads(data)["payload_base64"], validate=True)
            return payload_of(data)
        except (ValueError, TypeError, KeyError) as exc:
            raise RecordError(
                self.path, f"a message before byte {where} is not ClipFix JSON ({exc})"
            ) from None
