"""The JSON form of a recorded sample, its schemas, and the names of the MCAP layout.

The layout is described in ``common.wire.record_mcap``.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any

import msgpack

from common.wire.messages import (
    BoolArray,
    FloatArray,
    Message,
    field_choices,
    field_shape,
    message_kinds,
)

MAGIC = b"\x89MCAP0\r\n"  # the first 8 bytes of every MCAP file
MCAP_FORMAT = 1  # version of this layout (the "format" metadata entry)
METADATA_NAME = "clipfix"
LIBRARY = f"clipfix record_mcap {MCAP_FORMAT}"
KEY_META = "clipfix.key"  # channel metadata: the bus key of a sample channel
VIEW_META = "clipfix.view"  # channel metadata: a derived 3D-view channel, not a bus key
RAW_SCHEMA = "clipfix.raw"
JSON_SCHEMA = "clipfix.json"  # exactly reproducible JSON that is not a known message kind
CHUNK_BYTES = 1 << 20  # a chunk is ended when it holds this much (and at every sync) [bytes]
VIEW_PERIOD_NS = 20_000_000  # sim time between two 3D-view messages of one source (50 Hz) [ns]
VIEW_TF_TOPIC = "/view/tf"
VIEW_SCENE_TOPIC = "/view/scene"


def topic_of(key: str) -> str:
    """The MCAP topic of a bus key: ``/`` + key, as Foxglove's topic paths expect."""
    return "/" + key


# --------------------------------------------------------------------------- schemas


def kind_schema(cls: type[Message]) -> dict[str, Any]:
    """The JSON Schema of one message kind's wire map (``common.wire.messages``)."""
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
    """The JSON Schema of one field of a kind, from its type and its ``common.wire.messages`` spec."""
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


RAW_JSON_SCHEMA = {
    "title": RAW_SCHEMA,
    "description": "a payload that is not exactly reproducible as JSON: its bytes, base64",
    "type": "object",
    "properties": {"payload_base64": {"type": "string", "contentEncoding": "base64"}},
    "required": ["payload_base64"],
}
ANY_JSON_SCHEMA = {"title": JSON_SCHEMA, "description": "msgpack of no known message kind, as JSON"}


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
    """The msgpack payload of a message's JSON text, packed as ``common.wire.messages.encode`` packs."""
    return msgpack.packb(json.loads(text), use_bin_type=True)
