"""common.wire.record_file: what both recording formats share as files, said the same way for either."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import pytest

from common.errors import ConfigError, RecordError
from common.wire.record import RecordWriter
from common.wire.record_file import check_magic, first_bytes, open_to_read, starts_with
from common.wire.record_mcap import McapRecordWriter

CELL = "cell0"
WRITERS = [RecordWriter, McapRecordWriter]


def test_first_bytes_reads_at_most_n_bytes(tmp_path: Path) -> None:
    path = tmp_path / "f"
    path.write_bytes(b"abc")
    assert first_bytes(path, 2) == b"ab"
    assert first_bytes(path, 8) == b"abc"


@pytest.mark.parametrize("read", [open_to_read, lambda p: first_bytes(p, 4)])
def test_a_missing_file_and_a_directory_are_record_errors_that_say_so(
    tmp_path: Path, read: Callable[[Path], object]
) -> None:
    with pytest.raises(RecordError, match="no such file"):
        read(tmp_path / "missing")
    with pytest.raises(RecordError, match="is a directory"):
        read(tmp_path)


def test_check_magic_names_what_the_file_is_not_and_how_it_starts(tmp_path: Path) -> None:
    check_magic(io.BytesIO(b"MAGIC rest"), tmp_path, b"MAGIC", "a thing")
    with pytest.raises(RecordError, match=r"not a thing: it starts with b'OTHER', expected magic b'MAGIC'"):
        check_magic(io.BytesIO(b"OTHER rest"), tmp_path, b"MAGIC", "a thing")
    assert starts_with(b"") == "is empty"


@pytest.mark.parametrize("writer", WRITERS)
def test_both_writers_refuse_a_bad_cell_or_note_before_creating_a_file(tmp_path: Path, writer: type) -> None:
    path = tmp_path / "rec"
    with pytest.raises(ConfigError):
        writer(path, "a/b")
    with pytest.raises(ConfigError, match="note"):
        writer(path, CELL, note=3)
    assert not path.exists()


@pytest.mark.parametrize("writer", WRITERS)
def test_both_writers_close_once_and_then_refuse_to_write(tmp_path: Path, writer: type) -> None:
    with writer(tmp_path / "rec", CELL) as w:
        w.write("k", b"x", 1)
    w.close()  # idempotent
    with pytest.raises(RecordError, match="writer is closed"):
        w.write("k", b"x", 2)
    with writer(tmp_path / "other", CELL) as w, pytest.raises(TypeError, match="write"):
        w.write("k", "not bytes", 1)
