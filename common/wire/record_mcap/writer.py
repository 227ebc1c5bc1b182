"""Writing a recording as MCAP: :class:`McapRecordWriter` (the layout: ``common.wire.record_mcap``)."""

from __future__ import annotations

import base64
import json
import os
import time
from typing import Any

from mcap.writer import CompressionType, Writer

from common.errors import MessageError, RecordError
from common.files import sync_to_disk
from common.wire import foxglove
from common.wire.messages import ArmState, CableShape, decode, message_kinds
from common.wire.record import FORMAT as CFXREC_FORMAT
from common.wire.record import RecordHeader
from common.wire.record_file import RecordFileWriter
from common.wire.record_mcap.wire import (
    ANY_JSON_SCHEMA,
    CHUNK_BYTES,
    JSON_SCHEMA,
    KEY_META,
    LIBRARY,
    MCAP_FORMAT,
    METADATA_NAME,
    RAW_JSON_SCHEMA,
    RAW_SCHEMA,
    VIEW_META,
    VIEW_PERIOD_NS,
    VIEW_SCENE_TOPIC,
    VIEW_TF_TOPIC,
    json_of,
    kind_schema,
    topic_of,
)

# The kinds drawn in the 3D view (schema names).
_VIEWED = frozenset({f"clipfix.{ArmState.KIND}", f"clipfix.{CableShape.KIND}"})


class McapRecordWriter(RecordFileWriter):
    """Writes a recording as MCAP; the same interface as ``common.wire.record.RecordWriter``.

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
        super().__init__(path, cell, note)
        self.raw_records = 0  # of them, written as base64 (not reproducible as JSON)
        self.view = view
        created = time.time() if created_unix_s is None else float(created_unix_s)
        if clock_offset_ns is None:
            clock_offset_ns = time.time_ns() - time.monotonic_ns()
        self.clock_offset_ns = clock_offset_ns
        self.header = RecordHeader(CFXREC_FORMAT, cell, created, note)
        self._mcap = Writer(self._create(overwrite), chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}  # (topic, schema name) -> channel id
        self._view_last: dict[str, int] = {}  # source key -> stamp_ns of its last view message
        with self._abandoning():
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
            except OSError as exc:
                raise self._failed(exc) from exc
            self.sync()

    def write(self, key: str, payload: bytes, recv_ns: int | None = None) -> None:
        """Append one sample (and, for a hand or a cable, its 3D view when due).

        Raises:
            RecordError: the writer is closed, or ``recv_ns`` + the clock offset is
                not a time MCAP can hold (0 to 2**64 - 1 ns).
            TypeError: a value of the wrong type (the file is left unchanged).
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
        """
        recv_ns = self._checked_sample(key, payload, recv_ns)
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
            raise self._failed(exc) from exc

    def sync(self) -> None:
        """End the chunk in progress, hand it to the OS and wait until it is on disk (fsync).

        Raises:
            WriteFailed: the OS refused the bytes (disk full, an I/O error).
        """
        if self._file is not None:
            sync_to_disk(self._mcap.flush, self._file, self.path)

    def _finish(self) -> None:
        """Write the MCAP summary (the index and statistics after the records)."""
        try:
            self._mcap.finish()
        except OSError as exc:
            raise self._failed(exc) from exc

    # -------------------------------------------------------------- private
    def _schema_id(self, name: str) -> int:
        sid = self._schemas.get(name)
        if sid is None:
            if name in foxglove.SCHEMAS:
                schema = foxglove.SCHEMAS[name]
            elif name == RAW_SCHEMA:
                schema = RAW_JSON_SCHEMA
            elif name == JSON_SCHEMA:
                schema = ANY_JSON_SCHEMA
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
