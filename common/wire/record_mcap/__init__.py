"""ClipFix recordings as MCAP files: every bus key a JSON channel that Foxglove opens, read back exactly.

Layout (``MCAP_FORMAT`` 1; the MCAP file itself is written by the ``mcap`` package)::

    Header              profile "", library "clipfix record_mcap 1"
    Metadata "clipfix"  format, cell, created_unix_s, note, clock_offset_ns (all str)
    Chunks (zstd)       Schemas, Channels and Messages, in the order received
    DataEnd, summary    (a recording cut short ends before these)

- **One channel per bus key** (topic ``/`` + key, channel metadata
  ``clipfix.key``), message encoding ``json``, with a JSON Schema per message
  kind (``clipfix.arm_state``, ...; :func:`kind_schema`). A message is the
  sample's wire map (``common.wire.messages``) as a JSON object: ``{"v": 1, "kind":
  ..., <field>: ...}``, arrays as JSON arrays, so every numeric field plots
  in Foxglove by its path (``/clipfix/cell0/arm/left/state.O_F_ext_hat_K[1]``).
- **Exact.** Floats are written with Python's ``repr`` (the shortest text that
  parses back to the same double) and JSON integers are exact, so the wire map
  read back and packed again with ``msgpack.packb(..., use_bin_type=True)``
  (what ``common.wire.messages.encode`` does) gives the payload's bytes. The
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
  ``truncated_bytes``, as ``common.wire.record`` does. Damage before the end raises
  :class:`~common.errors.RecordError`.
"""

from common.wire.record_mcap.reader import McapRecordReader
from common.wire.record_mcap.wire import (
    JSON_SCHEMA,
    KEY_META,
    MAGIC,
    MCAP_FORMAT,
    METADATA_NAME,
    RAW_SCHEMA,
    VIEW_META,
    VIEW_PERIOD_NS,
    VIEW_SCENE_TOPIC,
    VIEW_TF_TOPIC,
    json_of,
    kind_schema,
    payload_of,
    topic_of,
)
from common.wire.record_mcap.writer import McapRecordWriter

__all__ = [
    "JSON_SCHEMA",
    "KEY_META",
    "MAGIC",
    "MCAP_FORMAT",
    "METADATA_NAME",
    "RAW_SCHEMA",
    "VIEW_META",
    "VIEW_PERIOD_NS",
    "VIEW_SCENE_TOPIC",
    "VIEW_TF_TOPIC",
    "McapRecordReader",
    "McapRecordWriter",
    "json_of",
    "kind_schema",
    "payload_of",
    "topic_of",
]
