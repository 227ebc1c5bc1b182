"""common.wire.record: the record file format, its writer and its lazy reader."""

from __future__ import annotations

import logging
import os
import time
import tracemalloc
from pathlib import Path

import msgpack  # only to forge bad files; the project writes through common.wire.record
import numpy as np
import pytest

from common.errors import ClipFixError, ConfigError, RecordError
from common.files import WriteFailed
from common.wire.record import FORMAT, MAGIC, Record, RecordReader, RecordWriter

SEED = 20241214
CELL = "cell0"
MANY = 10_000
HUGE = 200_000  # records in the memory test
PAYLOAD_BYTES = 64
# What iterating HUGE records may allocate at its peak: far below the file's size
# (~18 MB), i.e. nothing is held but a read buffer and a record or two [bytes].
PEAK_BYTES = 2_000_000


def random_records(n: int, seed: int = SEED) -> list[Record]:
    rng = np.random.default_rng(seed)
    keys = [f"clipfix/{CELL}/arm/left/state", f"clipfix/{CELL}/sim/truth", f"clipfix/{CELL}/estimator/events"]
    out = []
    t = 1_000_000_000
    for _ in range(n):
        t += int(rng.integers(0, 2_000_000))
        size = int(rng.integers(0, 300))
        out.append(Record(t, keys[int(rng.integers(len(keys)))], rng.bytes(size)))
    return out


def write(path: Path, records: list[Record], **kw: object) -> None:
    with RecordWriter(path, CELL, **kw) as w:  # type: ignore[arg-type]
        for r in records:
            w.write(r.key, r.payload, r.recv_ns)


def forge(path: Path, *chunks: bytes) -> None:
    path.write_bytes(b"".join(chunks))


def header_bytes(**fields: object) -> bytes:
    h: dict[str, object] = {"format": FORMAT, "cell": CELL, "created_unix_s": 1.5e9, "note": ""}
    h.update(fields)
    return msgpack.packb({k: v for k, v in h.items() if v is not None}, use_bin_type=True)


def test_many_records_come_back_equal_and_in_order(tmp_path: Path) -> None:
    records = random_records(MANY)
    write(tmp_path / "r.cfxrec", records)
    reader = RecordReader(tmp_path / "r.cfxrec")
    assert list(reader) == records
    assert reader.records == MANY and reader.truncated_bytes == 0


def test_a_reader_can_be_iterated_twice(tmp_path: Path) -> None:
    records = random_records(100)
    write(tmp_path / "r.cfxrec", records)
    reader = RecordReader(tmp_path / "r.cfxrec")
    assert list(reader) == list(reader) == records


def test_the_header_holds_format_cell_creation_time_and_note(tmp_path: Path) -> None:
    before = time.time()
    with RecordWriter(tmp_path / "r.cfxrec", CELL, note="P4, seed 3") as w:
        pass
    h = RecordReader(tmp_path / "r.cfxrec").header
    assert (h.format, h.cell, h.note) == (FORMAT, CELL, "P4, seed 3")
    assert before <= h.created_unix_s <= time.time()
    assert h == w.header
    assert (tmp_path / "r.cfxrec").read_bytes().startswith(MAGIC)


def test_an_empty_recording_has_a_header_and_no_records(tmp_path: Path) -> None:
    write(tmp_path / "r.cfxrec", [])
    assert list(RecordReader(tmp_path / "r.cfxrec")) == []


def test_recv_ns_defaults_to_the_monotonic_clock(tmp_path: Path) -> None:
    before = time.monotonic_ns()
    with RecordWriter(tmp_path / "r.cfxrec", CELL) as w:
        w.write("k", b"x")
    (rec,) = RecordReader(tmp_path / "r.cfxrec")
    assert before <= rec.recv_ns <= time.monotonic_ns()


@pytest.mark.parametrize("cut", [1, 2, 10, 50])
def test_a_truncated_last_record_is_reported_and_the_ones_before_it_are_kept(
    tmp_path: Path, cut: int, caplog: pytest.LogCaptureFixture
) -> None:
    records = [Record(i, "clipfix/cell0/sim/truth", bytes(100)) for i in range(20)]
    write(tmp_path / "r.cfxrec", records)
    data = (tmp_path / "r.cfxrec").read_bytes()
    (tmp_path / "cut.cfxrec").write_bytes(data[:-cut])
    reader = RecordReader(tmp_path / "cut.cfxrec")
    with caplog.at_level(logging.WARNING, logger="common.wire.record"):
        got = list(reader)
    assert got == records[:-1]
    last = len(msgpack.packb([19, records[-1].key, records[-1].payload], use_bin_type=True))
    assert reader.truncated_bytes == last - cut
    assert "truncated" in caplog.text and "19 records before are good" in caplog.text


def test_a_missing_file_is_a_record_error_naming_it(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="nope.cfxrec: no such file"):
        RecordReader(tmp_path / "nope.cfxrec")


def test_a_directory_is_not_a_recording(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="is a directory"):
        RecordReader(tmp_path)


@pytest.mark.parametrize(
    ("data", "says"),
    [
        (b"", "it is empty"),
        (b"CFXREC2\n" + header_bytes(), r"starts with b'CFXREC2\n'"),
        (b"\x93\x01\xa1k\xc4\x00", "not a ClipFix recording"),
    ],
)
def test_wrong_magic_is_a_record_error_that_says_what_the_file_starts_with(
    tmp_path: Path, data: bytes, says: str
) -> None:
    forge(tmp_path / "r.cfxrec", data)
    with pytest.raises(RecordError, match="not a ClipFix recording") as info:
        RecordReader(tmp_path / "r.cfxrec")
    assert says in str(info.value)


@pytest.mark.parametrize(
    ("header", "says"),
    [
        (msgpack.packb([1, 2]), "expected a map, got list"),
        (header_bytes(format=2), "format 2 is not supported"),
        (header_bytes(format="1"), "format: expected an int"),
        (header_bytes(cell=None), "cell: expected one key segment, got None"),
        (header_bytes(cell="a/b"), "cell: expected one key segment, got 'a/b'"),
        (header_bytes(created_unix_s="yesterday"), "created_unix_s: expected a finite number"),
        (header_bytes(note=3), "note: expected a str"),
        (header_bytes()[:-3], "the file ends inside it"),
        (b"\xc1", "not msgpack"),
    ],
)
def test_a_bad_header_is_a_record_error_naming_the_problem(tmp_path: Path, header: bytes, says: str) -> None:
    forge(tmp_path / "r.cfxrec", MAGIC, header)
    with pytest.raises(RecordError, match="bad header") as info:
        RecordReader(tmp_path / "r.cfxrec")
    assert says in str(info.value)


def test_a_corrupt_record_in_the_middle_is_a_record_error_with_its_index_and_offset(tmp_path: Path) -> None:
    good = [msgpack.packb([i, "k", b"payload"], use_bin_type=True) for i in range(10)]
    head = MAGIC + header_bytes()
    offset = len(head) + sum(len(g) for g in good[:5])
    forge(tmp_path / "r.cfxrec", head, *good[:5], b"\xc1", *good[5:])  # 0xc1 is never msgpack
    reader = RecordReader(tmp_path / "r.cfxrec")
    got: list[Record] = []
    with pytest.raises(RecordError, match=f"record 5 at byte {offset} is corrupt: not msgpack"):
        got.extend(reader)
    assert [r.recv_ns for r in got] == [0, 1, 2, 3, 4]  # everything before it was read


@pytest.mark.parametrize(
    ("obj", "says"),
    [
        ([1, "k"], "got [int, str]"),
        ([1, "k", "not bytes"], "got [int, str, str]"),
        (["1", "k", b""], "got [str, str, bytes]"),
        ({"recv_ns": 1}, "got dict"),
        (7, "got int"),
    ],
)
def test_a_record_of_the_wrong_shape_is_a_record_error(tmp_path: Path, obj: object, says: str) -> None:
    forge(
        tmp_path / "r.cfxrec",
        MAGIC,
        header_bytes(),
        msgpack.packb([0, "k", b""], use_bin_type=True),
        msgpack.packb(obj, use_bin_type=True),
    )
    with pytest.raises(RecordError, match="record 1 at byte") as info:
        list(RecordReader(tmp_path / "r.cfxrec"))
    assert "expected [recv_ns: int, key: str, payload: bin], " + says in str(info.value)


def test_record_error_is_a_clipfix_error() -> None:
    assert issubclass(RecordError, ClipFixError)


def test_the_writer_refuses_to_overwrite_unless_told(tmp_path: Path) -> None:
    write(tmp_path / "r.cfxrec", random_records(3))
    with pytest.raises(RecordError, match="already exists"):
        RecordWriter(tmp_path / "r.cfxrec", CELL)
    write(tmp_path / "r.cfxrec", random_records(2, seed=1), overwrite=True)
    assert list(RecordReader(tmp_path / "r.cfxrec")) == random_records(2, seed=1)


def test_the_writer_names_a_directory_that_does_not_exist(tmp_path: Path) -> None:
    with pytest.raises(RecordError, match="cannot create it"):
        RecordWriter(tmp_path / "no" / "r.cfxrec", CELL)


@pytest.mark.parametrize("cell", ["a/b", "", 3])
def test_the_writer_rejects_a_bad_cell(tmp_path: Path, cell: object) -> None:
    with pytest.raises(ConfigError):
        RecordWriter(tmp_path / "r.cfxrec", cell)  # type: ignore[arg-type]


def test_writing_a_wrong_type_raises_and_leaves_the_file_unchanged(tmp_path: Path) -> None:
    with RecordWriter(tmp_path / "r.cfxrec", CELL) as w:
        w.write("k", b"ok", 1)
        for bad in [("k", "text", 1), (b"k", b"x", 1), ("k", b"x", 1.0), ("k", bytearray(b"x"), 1)]:
            with pytest.raises(TypeError, match="write"):
                w.write(*bad)  # type: ignore[arg-type]
    assert list(RecordReader(tmp_path / "r.cfxrec")) == [Record(1, "k", b"ok")]


def test_writing_after_close_is_a_record_error(tmp_path: Path) -> None:
    w = RecordWriter(tmp_path / "r.cfxrec", CELL)
    w.close()
    w.close()  # idempotent
    with pytest.raises(RecordError, match="closed"):
        w.write("k", b"")


def test_the_writer_hands_records_to_the_os_at_each_sync_and_fsyncs_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What a reader (or a crash) sees of a file still being written.
    path = tmp_path / "r.cfxrec"
    synced: list[int] = []
    fsync = os.fsync

    def spy(fd: int) -> None:
        synced.append(fd)
        fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    with RecordWriter(path, CELL) as w:
        assert len(synced) == 1  # the header
        for i in range(25):
            w.write("k", b"x" * 10, i)
        assert len(list(RecordReader(path))) == 0  # still in this process's buffer
        w.sync()
        assert len(list(RecordReader(path))) == 25 and len(synced) == 2
        w.write("k", b"y", 25)
    assert len(list(RecordReader(path))) == 26 and len(synced) == 3  # close() syncs


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs Linux's /dev/full (a disk always full)")
def test_a_full_disk_is_a_write_failed_naming_the_file() -> None:
    # /dev/full takes the open and refuses every byte with ENOSPC, like a full disk.
    with pytest.raises(WriteFailed, match="cannot write /dev/full: .*No space left on device"):
        RecordWriter("/dev/full", CELL, overwrite=True)


def test_a_file_that_cannot_be_synced_is_flushed(tmp_path: Path) -> None:
    # /dev/null (like a pipe) refuses fsync with EINVAL: the recording goes on.
    with RecordWriter(os.devnull, CELL, overwrite=True) as w:
        w.write("k", b"x", 1)
        w.sync()


@pytest.mark.parametrize("cut", range(1, 60))
def test_a_record_cut_anywhere_reads_back_up_to_the_record_before_it(tmp_path: Path, cut: int) -> None:
    # A SIGKILL in the middle of writing a record leaves any prefix of it.
    records = [Record(i, "clipfix/cell0/arm/left/state", bytes(range(40))) for i in range(5)]
    write(tmp_path / "r.cfxrec", records)
    data = (tmp_path / "r.cfxrec").read_bytes()
    last = len(msgpack.packb([4, records[-1].key, records[-1].payload], use_bin_type=True))
    assert cut < last
    (tmp_path / "cut.cfxrec").write_bytes(data[:-cut])
    reader = RecordReader(tmp_path / "cut.cfxrec")
    assert list(reader) == records[:-1]
    assert reader.truncated_bytes == last - cut


def test_reading_200k_records_holds_only_one_at_a_time(tmp_path: Path) -> None:
    path = tmp_path / "big.cfxrec"
    payload = bytes(PAYLOAD_BYTES)
    with RecordWriter(path, CELL) as w:
        for i in range(HUGE):
            w.write("clipfix/cell0/arm/left/state", payload, i)
    assert path.stat().st_size > HUGE * PAYLOAD_BYTES
    reader = RecordReader(path)
    count = last = 0
    tracemalloc.start()
    try:
        for rec in reader:
            count += 1
            last = rec.recv_ns
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert (count, last) == (HUGE, HUGE - 1)
    assert peak < PEAK_BYTES, f"iterating held {peak} bytes at its peak"
