"""ClipFix recordings as MCAP files: every bus key a JSON channel that Foxglove opens, read back exactly.

Layout (``MCAP_FORMAT`` 1; the MCAP file itself is written by the ``mcap`` package)::

    Header              profile "", library "clipfix record_mcap 1"
    Metadata "clipfix"  format, cell, created_unix_s, note, clock_offset_ns (all str)
    Chunks (zstd)       Schemas, Channels and Messages, in the order received
    DataEnd, summary    (a recording cut short ends before these)

- **One channel per bus key** (topic ``/`` + key, channel metadata
  ``clipfix.key``), message encoding ``json``, with a JSON Schema per message
  kind (``clipfix.arm_state``, ...; :func:`kind_schema`). A message is the
  sample's wire map (``common.messages``) as a JSON object: ``{"v": 1, "kind":
  ..., <field>: ...}``, arrays as JSON arrays, so every numeric field plots
  in Foxglove by its path (``/clipfix/cell0/arm/left/state.O_F_ext_hat_K[1]``).
- **Exact.** Floats are written with Python's ``repr`` (the shortest text that
  parses back to the same double) and JSON integers are exact, so the wire map
  read back and packed again with ``msgpack.packb(..., use_bin_type=True)``
  (what ``common.messages.encode`` does) gives the payload's bytes. The
  writer checks that for every sample. A payload for which it does not hold --
  not msgpack, not a map with str keys, a float NaN or inf (JSON has none, and
  ClipFix messages never hold one: their schema refuses it), msgpack that
  ``encode`` would not have written (a float32, a non-minimal int) -- is
  written on a second channel of the same topic with schema ``clipfix.raw``:
  ``{"payload_base64": ...}``, its bytes exactly. So a reader gets every
  payload back byte for byte, and the file holds no non-standard JSON.
- **Times.** A message's log and publish time are the sample's ``recv_ns``
  plus ``clock_offset_ns``, which turns the recorder's monotonic clock into
  time since the epoch for Foxglove's timeline; the reader subtracts it again.
- **A 3D view**, on topics outside the bus's namespace that a reader of
  samples skips (``clipfix.view`` metadata): ``/view/tf`` (``foxglove.FrameTransform``
  world -> ``<arm>_hand``, from ``ArmState.O_T_EE``), ``/view/hand/<arm>``
  (``foxglove.PoseInFrame``) and ``/view/scene`` (``foxglove.SceneUpdate``:
  each hand with its measured force as an arrow, the true and the vision
  cable as line strips), each at most every ``VIEW_PERIOD_NS`` of sim time
  per source.
- **Cut short.** The writer ends a chunk at every :meth:`McapRecordWriter.sync`,
  so what was synced is whole chunks. A file that ends early (a SIGKILL)
  reads up to its last whole chunk: the rest is logged and counted in
  ``truncated_bytes``, as ``common.record`` does. Damage before the end raises
  :class:`~common.errors.RecordError`.
"""

from __future__ import annotations

import base64
import contextlib
import dataclasses
import errno
import json
import logging
import os
import struct
import time
import typing
import zlib
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

import msgpack
import zstandard
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from common import foxglove
from common.errors import ConfigError, MessageError, RecordError
from common.files import WriteFailed
from common.keys import Keys
from common.messages import (
    ArmState,
    BoolArray,
    CableShape,
    FloatArray,
    Message,
    decode,
    field_choices,
    field_shape,
    message_kinds,
)
from common.record import FORMAT as CFXREC_FORMAT
from common.record import Record, RecordHeader

logger = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file
MCAP_FORMAT = 1  # version of this layout (the "format" metadata entry)
METADATA_NAME = "clipfix"
LIBRARY = f"clipfix record_mcap {MCAP_FORMAT}"
KEY_META = "clipfix.key"  # channel metadata: the bus key of a sample channel
VIEW_META = "clipfix.view"  # channel metadata: a derived 3D-view channel, not a bus key
RAW_SCHEMA = "clipfix.raw"
JSON_SCHEMA = "clipfix.json"  # exactly reproducible JSON that is not a known message kind
CHUNK_BYTES = 1 << 20  # a chunk is ended when it holds this much (and at every sync) [bytes]
_BUFFER_BYTES = 1 << 20  # file buffer of a writer [bytes]
VIEW_PERIOD_NS = 20_000_000  # sim time between two 3D-view messages of one source (50 Hz) [ns]
VIEW_TF_TOPIC = "/view/tf"
VIEW_SCENE_TOPIC = "/view/scene"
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


def topic_of(key: str) -> str:
    """The MCAP topic of a bus key: ``/`` + key, as Foxglove's topic paths expect."""
    return "/" + key


# --------------------------------------------------------------------------- schemas


def kind_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of one message kind's wire map (``common.messages``)."""
    props: dict[str, Any] = {
        "v": {"type": "integer", "description": "wire schema version"},
        "kind": {"type": "string", "const": cls.KIND},
    }
    required = ["v", "kind"]
    hints = typing.get_type_hints(cls)
    for field in dataclasses.fields(typing.cast(Any, cls)):
        name = field.name
        props[name] = _field_schema(hints[name], field)
        if name not in cls._DEFAULTS:
            required.append(name)
    return {
        "title": f"clipfix.{cls.KIND}",
        "description": (cls.__doc__ or "").strip().split("\n")[0],
        "type": "object",
        "properties": props,
        "required": required,
    }


def _field_schema(hint: Any, field: dataclasses.Field[Any]) -> dict[str, Any]:
    """The JSON Schema of one field of a kind, from its type and its ``common.messages`` spec."""
    if hint in (FloatArray, BoolArray):
        schema: dict[str, Any] = {"type": "number" if hint == FloatArray else "boolean"}
        for n in reversed(field_shape(field)):  # one JSON array per dimension, outermost last
            schema = {"type": "array", "items": schema}
            if n != -1:
                schema["minItems"] = schema["maxItems"] = n
        return schema
    if hint == tuple[str, ...]:
        return {"type": "array", "items": {"type": "string"}}
    out: dict[str, Any] = {"type": {int: "integer", float: "number", bool: "boolean", str: "string"}[hint]}
    choices = field_choices(field)
    if choices is not None:
        out["enum"] = list(choices)
    return out


_RAW_SCHEMA = {
    "title": RAW_SCHEMA,
    "description": "a payload that is not exactly reproducible as JSON: its bytes, base64",
    "type": "object",
    "properties": {"payload_base64": {"type": "string", "contentEncoding": "base64"}},
    "required": ["payload_base64"],
}
_JSON_SCHEMA = {"title": JSON_SCHEMA, "description": "msgpack of no known message kind, as JSON"}


def json_of(payload: bytes) -> tuple[str, str, Any] | None:
    """(schema name, JSON text, wire map) of a payload whose JSON packs back to its very bytes; else None.

    What ``msgpack.unpackb`` makes of bytes that JSON can hold at all (no bin, no
    NaN or inf: ``json.dumps`` refuses those) is str-keyed maps, lists, str,
    ints, finite floats, bools and None, and JSON gives each back as it was:
    ``repr`` of a float is the shortest text that parses back to the same
    double, a JSON int is exact. So the JSON packs back to the payload exactly
    when the unpacked value does, which is the test made here (the unit tests
    also pack the JSON itself back).
    """
    try:
        wire = msgpack.unpackb(payload, raw=False)
        text = json.dumps(wire, allow_nan=False, ensure_ascii=False, separators=(",", ":"))
    except (ValueError, TypeError, msgpack.UnpackException):
        return None  # not msgpack, a bin or a bytes key (TypeError), NaN/inf (ValueError)
    if msgpack.packb(wire, use_bin_type=True) != payload:
        return None  # msgpack that encode() would not write: a float32, a non-minimal int, ...
    kind = wire.get("kind") if type(wire) is dict else None
    known = type(kind) is str and kind in message_kinds()
    return (f"clipfix.{kind}" if known else JSON_SCHEMA), text, wire


def payload_of(text: str | bytes) -> bytes:
    """The msgpack payload of a message's JSON text, packed as ``common.messages.encode`` packs."""
    return msgpack.packb(json.loads(text), use_bin_type=True)


# --------------------------------------------------------------------------- writer


class McapRecordWriter:
    """Writes a recording as MCAP; the same interface as ``common.record.RecordWriter``.

    Args:
        path: the file to create.
        cell: the cell being recorded (one key segment).
        note: free text stored in the metadata.
        overwrite: replace an existing file (default: refuse).
        created_unix_s: when the recording was made [s since the epoch]; default: now.
        clock_offset_ns: added to each ``recv_ns`` for the MCAP log time [ns];
            default: this machine's wall clock minus its monotonic clock now.
        view: also write the 3D-view channels (``/view/...``).

    Raises:
        RecordError: the file cannot be created (exists, no such directory, ...).
        WriteFailed: its header cannot be written (disk full, an I/O error).
        ConfigError: ``cell`` is not one key segment, or ``note`` not a str.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        cell: str,
        note: str = "",
        *,
        overwrite: bool = False,
        created_unix_s: float | None = None,
        clock_offset_ns: int | None = None,
        view: bool = True,
    ) -> None:
        Keys(cell)
        if type(note) is not str:
            raise ConfigError("note", note, "must be a str")
        self.path = Path(path)
        self.records = 0
        self.raw_records = 0  # of them, written as base64 (not reproducible as JSON)
        self.view = view
        created = time.time() if created_unix_s is None else float(created_unix_s)
        if clock_offset_ns is None:
            clock_offset_ns = time.time_ns() - time.monotonic_ns()
        self.clock_offset_ns = clock_offset_ns
        self.header = RecordHeader(CFXREC_FORMAT, cell, created, note)
        try:
            self._file: IO[bytes] | None = open(  # noqa: SIM115  # closed by close()
                self.path, "wb" if overwrite else "xb", buffering=_BUFFER_BYTES
            )
        except FileExistsError:
            raise RecordError(self.path, "already exists; refusing to overwrite it") from None
        except OSError as exc:
            raise RecordError(self.path, f"cannot create it ({exc.strerror or exc})") from None
        self._mcap = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}  # (topic, schema name) -> channel id
        self._view_last: dict[str, int] = {}  # source key -> stamp_ns of its last view message
        try:
            self._mcap.start(profile="", library=LIBRARY)
            self._mcap.add_metadata(
                METADATA_NAME,
                {
                    "format": str(MCAP_FORMAT),
                    "cell": cell,
                    "created_unix_s": repr(created),
                    "note": note,
                    "clock_offset_ns": str(clock_offset_ns),
                },
            )
            self.sync()
        except WriteFailed:
            self._abandon()
            raise
        except OSError as exc:
            self._abandon()
            raise WriteFailed(f"cannot write {self.path}: {exc}") from exc

    def write(self, key: str, payload: bytes, recv_ns: int | None = None) -> None:
        """Append one sample (and, for a hand or a cable, its 3D view when due).

        Raises:
            RecordError: the writer is closed, or ``recv_ns`` + the clock offset is
                not a time MCAP can hold (0 to 2**64 - 1 ns).
            TypeError: a value of the wrong type (the file is left unchanged).
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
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
        log_ns = recv_ns + self.clock_offset_ns
        if not 0 <= log_ns < 2**64:
            raise RecordError(
                self.path, f"recv_ns {recv_ns} + clock offset {self.clock_offset_ns} is no MCAP time"
            )
        found = json_of(payload)
        wire: Any = None
        if found is None:
            schema, data = RAW_SCHEMA, json.dumps({"payload_base64": base64.b64encode(payload).decode()})
            self.raw_records += 1
        else:
            schema, data, wire = found
        channel = self._channel(topic_of(key), schema, {KEY_META: key})
        try:
            self._mcap.add_message(channel, log_ns, data.encode(), log_ns, self.records & 0xFFFFFFFF)
            self.records += 1
            if self.view and schema in _VIEWED and self._view_due(key, wire.get("stamp_ns")):
                self._add_view(payload, log_ns)
        except OSError as exc:
            raise WriteFailed(f"cannot write {self.path}: {exc}") from exc

    def sync(self) -> None:
        """End the chunk in progress, hand it to the OS and wait until it is on disk (fsync).

        Raises:
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
        """
        if self._file is None:
            return
        try:
            self._mcap.flush()
            os.fsync(self._file.fileno())
        except OSError as exc:
            if exc.errno != errno.EINVAL:  # EINVAL: not a file that can be synced
                raise WriteFailed(f"cannot write {self.path}: {exc}") from exc

    def close(self) -> None:
        """Write the summary, sync and close; idempotent. The file is closed even if that fails.

        Raises:
            WriteFailed: the last records or the summary could not be written.
        """
        if self._file is None:
            return
        try:
            try:
                self._mcap.finish()
            except OSError as exc:
                raise WriteFailed(f"cannot write {self.path}: {exc}") from exc
            self.sync()
        finally:
            self._abandon()

    def _abandon(self) -> None:
        f, self._file = self._file, None
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -------------------------------------------------------------- private
    def _schema_id(self, name: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            if name in foxglove.SCHEMAS:
                schema = foxglove.SCHEMAS[name]
            elif name == RAW_SCHEMA:
                schema = _RAW_SCHEMA
            elif name == JSON_SCHEMA:
                schema = _JSON_SCHEMA
            else:
                schema = kind_schema(message_kinds()[name.removeprefix("clipfix.")])
            sid = self._mcap.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._schemas[name] = sid
        return sid

    def _channel(self, topic: str, schema: str, metadata: dict[str, str]) -> int:
        cid = self._channels.get((topic, schema))
        if cid is None:
            cid = self._mcap.register_channel(topic, "json", self._schema_id(schema), metadata)
            self._channels[(topic, schema)] = cid
        return cid

    def _view_due(self, key: str, stamp_ns: Any) -> bool:
        """A sample of ``key`` at ``stamp_ns`` is VIEW_PERIOD_NS of sim time after the last one
        drawn, or earlier than it (a restarted sim)."""
        if type(stamp_ns) is not int:
            return False
        last = self._view_last.get(key)
        if last is not None and last <= stamp_ns < last + VIEW_PERIOD_NS:
            return False
        self._view_last[key] = stamp_ns
        return True

    def _add_view(self, payload: bytes, log_ns: int) -> None:
        """The 3D view of a hand or a cable sample: a transform, a pose and a scene update."""
        try:
            msg = decode(payload)
        except MessageError:
            return  # recorded as it came; nothing to draw
        meta = {VIEW_META: "true"}
        if isinstance(msg, ArmState):
            pose = foxglove.pose_of_o_t_ee(msg.O_T_EE.tolist())
            frame = foxglove.hand_frame(msg.arm)
            out = [
                (VIEW_TF_TOPIC, foxglove.FRAME_TRANSFORM, foxglove.frame_transform(log_ns, frame, pose)),
                (f"/view/hand/{msg.arm}", foxglove.POSE_IN_FRAME, foxglove.pose_in_frame(log_ns, pose)),
                (
                    VIEW_SCENE_TOPIC,
                    foxglove.SCENE_UPDATE,
                    foxglove.scene_update(
                        foxglove.hand_entity(log_ns, msg.arm, pose, msg.O_F_ext_hat_K.tolist())
                    ),
                ),
            ]
        elif isinstance(msg, CableShape):
            entity = foxglove.cable_entity(log_ns, msg.source, msg.points_m.tolist())
            out = [(VIEW_SCENE_TOPIC, foxglove.SCENE_UPDATE, foxglove.scene_update(entity))]
        else:
            return
        for topic, schema, doc in out:
            channel = self._channel(topic, schema, meta)
            self._mcap.add_message(channel, log_ns, json.dumps(doc).encode(), log_ns)


_VIEWED = frozenset({f"clipfix.{ArmState.KIND}", f"clipfix.{CableShape.KIND}"})


# --------------------------------------------------------------------------- reader


class McapRecordReader:
    """Reads an MCAP recording lazily, in the order written; the interface of ``common.record.RecordReader``.

    Attributes:
        path: the file.
        header: its :class:`~common.record.RecordHeader` (from the ``clipfix`` metadata).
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
        with self._open() as f:
            self.header, self.clock_offset_ns = self._read_header(f)

    def __iter__(self) -> Iterator[Record]:
        with self._open() as f:
            yield from self._records(f)

    # -------------------------------------------------------------- private
    def _open(self) -> IO[bytes]:
        try:
            return open(self.path, "rb")  # noqa: SIM115  # callers close it
        except FileNotFoundError:
            raise RecordError(self.path, "no such file") from None
        except IsADirectoryError:
            raise RecordError(self.path, "is a directory, not a recording") from None
        except OSError as exc:
            raise RecordError(self.path, f"cannot open it ({exc.strerror or exc})") from None

    def _read_header(self, f: IO[bytes]) -> tuple[RecordHeader, int]:
        magic = f.read(len(MAGIC))
        if magic != MAGIC:
            what = "is empty" if not magic else f"starts with {magic!r}"
            raise RecordError(self.path, f"not an MCAP file: it {what}, expected magic {MAGIC!r}")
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
