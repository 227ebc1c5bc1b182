"""The MCAP writer and reader (common.wire): recordings that give back every payload byte for byte."""

from __future__ import annotations

import json
import logging
import math
import struct
from pathlib import Path

import msgpack  # only to forge payloads the project would never send
import numpy as np
import pytest
from mcap.reader import make_reader

from common.errors import RecordError
from common.frames import quat_to_mat
from common.wire import foxglove
from common.wire.keys import Keys
from common.wire.messages import CableShape, encode, message_kinds
from common.wire.record import Record, RecordReader, RecordWriter
from common.wire.record_mcap import (
    KEY_META,
    MAGIC,
    VIEW_META,
    McapRecordReader,
    McapRecordWriter,
    json_of,
    kind_schema,
    payload_of,
    topic_of,
)
from common.wire.records import open_record
from services.tools.record import export_mcap, main
from services.tools.replay import main as replay_main
from services.tools.replay import replay
from tests.integration.test_replay import synthetic_run
from tests.unit.test_messages import MAKERS, SEED

CELL = "cell0"
KEYS = Keys(CELL)
T0_NS = 5_000_000_000  # recv_ns of the first test record [ns]
# Payloads no ClipFix sender makes, which must still come back byte for byte.
ODD_PAYLOADS = {
    "not msgpack": b"\xc1\xff\x00",
    "empty": b"",
    "a NaN": msgpack.packb({"v": 1, "kind": "sim_status", "x": math.nan}),
    "an inf": msgpack.packb([math.inf]),
    "a float32": b"\xca" + struct.pack(">f", 1.5),
    "a non-minimal int": b"\xcd\x00\x01",  # uint16 1: msgpack would pack it in one byte
    "bin": msgpack.packb({"b": b"\x00\x01"}, use_bin_type=True),
    "an int key": msgpack.packb({1: 2}),
    "an unknown kind": msgpack.packb({"v": 1, "kind": "nobody_sends_this", "x": 1.25}),
}
# An MCAP footer record: opcode, length, summary start, summary offset start, CRC.
FOOTER_RECORD_BYTES = 1 + 8 + 8 + 8 + 4
VIEW_PERIODS = 5  # 3D-view periods the test hand sample stream covers


def kind_records() -> list[Record]:
    """One sample of each kind the message tests build, then the odd payloads, then a hand's 1 kHz stream."""
    rng = np.random.default_rng(SEED)
    out = [Record(T0_NS + i, KEYS.sim_status(), encode(make(rng))) for i, make in enumerate(MAKERS.values())]
    out += [Record(T0_NS + 100 + i, KEYS.sim_status(), p) for i, p in enumerate(ODD_PAYLOADS.values())]
    state = MAKERS["arm_state"](rng)
    for i in range(VIEW_PERIODS * 20):  # 1 ms apart in sim time
        msg = type(state).from_arrays(**{**_fields(state), "stamp_ns": i * 1_000_000, "seq": i})
        out.append(Record(T0_NS + 1000 + i, KEYS.arm_state("left"), encode(msg)))
    shape = CableShape(
        stamp_ns=0, seq=0, source="vision", points_m=np.arange(9.0) / 10, noise_m=0.002, wall_ns=1
    )
    out.append(Record(T0_NS + 2000, KEYS.vision_shape(), encode(shape)))
    return out


def _fields(msg: object) -> dict[str, object]:
    return {name: getattr(msg, name) for name, _ in type(msg)._FIELDS}  # type: ignore[attr-defined]


def write_mcap(path: Path, records: list[Record], *, sync_every: int = 0) -> None:
    with McapRecordWriter(path, CELL, "a note") as w:
        for i, r in enumerate(records):
            w.write(r.key, r.payload, r.recv_ns)
            if sync_every and i % sync_every == sync_every - 1:
                w.sync()


# --------------------------------------------------------------------------- round trips


def test_every_record_comes_back_with_its_time_key_and_bytes_in_the_order_written(tmp_path: Path) -> None:
    records = kind_records()
    write_mcap(tmp_path / "r.mcap", records)

    reader = McapRecordReader(tmp_path / "r.mcap")
    assert list(reader) == records
    assert reader.records == len(records) and reader.truncated_bytes == 0 and reader.finished
    assert (reader.header.cell, reader.header.note) == (CELL, "a note")


def test_only_payloads_that_json_cannot_give_back_exactly_are_written_as_base64(tmp_path: Path) -> None:
    records = kind_records()
    with McapRecordWriter(tmp_path / "r.mcap", CELL) as w:
        for r in records:
            w.write(r.key, r.payload, r.recv_ns)
    # all but the unknown kind, which is plain JSON of no known schema
    assert w.raw_records == len(ODD_PAYLOADS) - 1
    for name, payload in ODD_PAYLOADS.items():
        assert (json_of(payload) is None) == (name != "an unknown kind"), name


def test_the_json_of_every_message_kind_packs_back_to_its_payload_and_names_its_schema() -> None:
    rng = np.random.default_rng(SEED)
    for kind, make in MAKERS.items():
        payload = encode(make(rng))
        found = json_of(payload)
        assert found is not None, kind
        schema, text, _ = found
        assert schema == f"clipfix.{kind}"
        assert payload_of(text) == payload  # the JSON itself, not only the unpacked value
        assert json.loads(text)["kind"] == kind


def test_every_kind_has_a_json_schema_of_each_of_its_fields_with_plottable_types() -> None:
    for kind, cls in message_kinds().items():
        schema = kind_schema(cls)
        assert schema["title"] == f"clipfix.{kind}"
        names = [name for name, _ in cls._FIELDS]
        assert list(schema["properties"]) == ["v", "kind", *names]
        for name, is_array in cls._FIELDS:
            prop = schema["properties"][name]
            while prop["type"] == "array":  # Foxglove plots an array's elements by index
                prop = prop["items"]
            assert prop["type"] in ("number", "integer", "boolean", "string"), (kind, name)
            assert not is_array or prop["type"] in ("number", "boolean"), (kind, name)
        json.dumps(schema)  # plain JSON


def test_each_key_is_a_json_channel_on_its_topic_and_the_mcap_reader_counts_them(tmp_path: Path) -> None:
    records = kind_records()
    write_mcap(tmp_path / "r.mcap", records)

    with open(tmp_path / "r.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    by_topic: dict[str, int] = {}
    for cid, channel in summary.channels.items():
        assert channel.message_encoding == "json"
        if KEY_META in channel.metadata:
            assert channel.topic == topic_of(channel.metadata[KEY_META])
            by_topic[channel.topic] = (
                by_topic.get(channel.topic, 0) + summary.statistics.channel_message_counts[cid]
            )
    expected: dict[str, int] = {}
    for r in records:
        expected[topic_of(r.key)] = expected.get(topic_of(r.key), 0) + 1
    assert by_topic == expected


def test_the_hands_and_the_cable_are_drawn_on_foxglove_s_3d_topics_once_a_view_period(tmp_path: Path) -> None:
    write_mcap(tmp_path / "r.mcap", kind_records())

    with open(tmp_path / "r.mcap", "rb") as f:
        view = [
            (channel.topic, schema.name if schema else "", json.loads(message.data))
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=False)
            if channel.metadata.get(VIEW_META)
        ]
    tf = [doc for topic, name, doc in view if topic == "/view/tf" and name == foxglove.FRAME_TRANSFORM]
    # the 1 kHz hand stream once every 20 ms of sim time, and MAKERS' arm state (on another key)
    assert len(tf) == VIEW_PERIODS + 1
    assert {doc["child_frame_id"] for doc in tf} == {"left_hand"}
    scene = [doc for topic, name, doc in view if topic == "/view/scene" and name == foxglove.SCENE_UPDATE]
    cable = [e for doc in scene for e in doc["entities"] if e["id"] == "cable/vision"]
    assert len(cable) == 1 and len(cable[0]["lines"][0]["points"]) == 3
    assert cable[0]["lines"][0]["points"][1] == {"x": 0.3, "y": 0.4, "z": 0.5}


# --------------------------------------------------------------------------- the 3D view's math


def test_the_quaternion_of_a_rotation_matrix_gives_that_matrix_back() -> None:
    rng = np.random.default_rng(SEED)
    quats = [*rng.normal(size=(200, 4)), [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    for q in quats:
        r = quat_to_mat(q)  # the slow, obvious reference: (w, x, y, z) -> matrix
        x, y, z, w = foxglove.quat_of_matrix(r.tolist())
        np.testing.assert_allclose(quat_to_mat([w, x, y, z]), r, atol=1e-12)


def test_the_pose_of_a_column_major_o_t_ee_has_the_position_in_entries_12_to_14() -> None:
    rot_z_90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = rot_z_90
    t[:3, 3] = [0.5, -0.2, 0.3]
    pose = foxglove.pose_of_o_t_ee(t.reshape(-1, order="F").tolist())
    assert pose["position"] == {"x": 0.5, "y": -0.2, "z": 0.3}
    q = pose["orientation"]
    np.testing.assert_allclose([q["x"], q["y"], q["z"], q["w"]], [0, 0, math.sqrt(0.5), math.sqrt(0.5)])


def test_a_force_arrow_points_along_the_measured_force() -> None:
    for force in ([3.0, 0.0, 0.0], [0.0, -2.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 2.0, -3.0]):
        entity = foxglove.hand_entity(0, "left", foxglove.IDENTITY_POSE, force)
        q = entity["arrows"][0]["pose"]["orientation"]
        r = quat_to_mat([q["w"], q["x"], q["y"], q["z"]])
        np.testing.assert_allclose(r[:, 0], np.array(force) / np.linalg.norm(force), atol=1e-12)
    assert foxglove.hand_entity(0, "left", foxglove.IDENTITY_POSE, [0.0, 0.0, 0.0])["arrows"] == []


# --------------------------------------------------------------------------- bad input


def test_a_recording_cut_anywhere_after_its_header_reads_up_to_its_last_whole_chunk(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    records = kind_records()
    write_mcap(tmp_path / "whole.mcap", records, sync_every=10)  # a chunk every 10 records
    data = (tmp_path / "whole.mcap").read_bytes()
    header_end = data.index(b"clock_offset_ns") + 64  # past the clipfix metadata
    footer_start = len(data) - len(MAGIC) - FOOTER_RECORD_BYTES  # a cut past it has the whole footer's opcode
    cut = tmp_path / "cut.mcap"
    lengths = []
    for size in range(header_end, footer_start, max(1, (footer_start - header_end) // 60)):
        cut.write_bytes(data[:size])
        reader = McapRecordReader(cut)
        with caplog.at_level(logging.WARNING):
            got = list(reader)
        assert got == records[: len(got)], size  # a prefix, never a damaged record
        assert not reader.finished
        lengths.append(len(got))
    assert lengths == sorted(lengths) and lengths[0] < lengths[-1]
    assert "not closed by its writer" in caplog.text


def test_a_recording_cut_inside_its_header_is_refused_naming_the_file(tmp_path: Path) -> None:
    write_mcap(tmp_path / "whole.mcap", kind_records())
    data = (tmp_path / "whole.mcap").read_bytes()
    for size in (0, 4, len(MAGIC), len(MAGIC) + 5):
        (tmp_path / "cut.mcap").write_bytes(data[:size])
        with pytest.raises(RecordError, match="cut.mcap"):
            open_record(tmp_path / "cut.mcap")


def test_a_damaged_chunk_before_the_end_is_an_error_not_a_short_recording(tmp_path: Path) -> None:
    write_mcap(tmp_path / "r.mcap", kind_records(), sync_every=10)
    data = bytearray((tmp_path / "r.mcap").read_bytes())
    middle = len(data) // 2
    data[middle : middle + 8] = bytes(8)  # zeros over some compressed bytes
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    with pytest.raises(RecordError, match="bad.mcap"):
        list(McapRecordReader(tmp_path / "bad.mcap"))


def test_open_record_tells_the_two_formats_apart_and_refuses_anything_else(tmp_path: Path) -> None:
    records = kind_records()
    write_mcap(tmp_path / "r.mcap", records)
    with RecordWriter(tmp_path / "r.cfxrec", CELL) as w:
        for r in records:
            w.write(r.key, r.payload, r.recv_ns)
    assert isinstance(open_record(tmp_path / "r.mcap"), McapRecordReader)
    assert isinstance(open_record(tmp_path / "r.cfxrec"), RecordReader)
    assert list(open_record(tmp_path / "r.mcap")) == list(open_record(tmp_path / "r.cfxrec"))

    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(RecordError, match="not a recording"):
        open_record(tmp_path / "notes.txt")
    with pytest.raises(RecordError, match="no such file"):
        open_record(tmp_path / "missing.mcap")
    with pytest.raises(RecordError, match="is a directory"):
        open_record(tmp_path)


def test_an_mcap_file_without_clipfix_metadata_is_not_a_recording(tmp_path: Path) -> None:
    from mcap.writer import Writer

    with open(tmp_path / "other.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(RecordError, match="no 'clipfix' metadata"):
        open_record(tmp_path / "other.mcap")


# --------------------------------------------------------------------------- export and replay


def test_a_replay_of_an_export_gives_the_replay_of_its_cfxrec_field_for_field(tmp_path: Path) -> None:
    synthetic_run(tmp_path / "run.cfxrec")  # the estimator node and the recorder, in memory
    done = export_mcap(tmp_path / "run.cfxrec", tmp_path / "run.mcap")
    assert done.records == sum(1 for _ in RecordReader(tmp_path / "run.cfxrec")) and done.raw_records == 0

    original, exported = (replay(tmp_path / name).to_json() for name in ("run.cfxrec", "run.mcap"))
    assert original["identical"]
    for doc in (original, exported):  # what depends on the file's name and the machine's speed
        del doc["path"], doc["wall_s"]
        doc["throughput"] = {k: v for k, v in doc["throughput"].items() if not k.endswith("_s")}
        doc["throughput"] = {k: v for k, v in doc["throughput"].items() if not k.endswith("per_s")}
    assert exported == original


def test_the_export_command_refuses_a_missing_input_or_an_existing_output_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["export", str(tmp_path / "missing.cfxrec"), "--mcap", str(tmp_path / "o.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    write_mcap(tmp_path / "in.mcap", kind_records())
    (tmp_path / "o.mcap").write_bytes(b"keep me")
    assert main(["export", str(tmp_path / "in.mcap"), "--mcap", str(tmp_path / "o.mcap")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "o.mcap").read_bytes() == b"keep me"
    assert main(["export", str(tmp_path / "in.mcap"), "--mcap", str(tmp_path / "o.mcap"), "--overwrite"]) == 0
    assert "records in" in capsys.readouterr().out
    assert list(open_record(tmp_path / "o.mcap")) == list(open_record(tmp_path / "in.mcap"))


def test_replay_refuses_a_file_of_neither_format_or_a_damaged_mcap_with_one_line_and_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    assert replay_main([str(tmp_path / "notes.txt")]) == 2
    assert "not a recording" in capsys.readouterr().err
    write_mcap(tmp_path / "r.mcap", kind_records(), sync_every=10)
    data = bytearray((tmp_path / "r.mcap").read_bytes())
    data[len(data) // 2 : len(data) // 2 + 8] = bytes(8)
    (tmp_path / "bad.mcap").write_bytes(bytes(data))
    assert replay_main([str(tmp_path / "bad.mcap")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("clipfix-replay: ") and "bad.mcap" in err and len(err.splitlines()) == 1
