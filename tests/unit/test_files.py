"""common.files: files written whole with the user's mode, or a WriteFailed that leaves nothing behind."""

from __future__ import annotations

import errno
import os
from pathlib import Path
from typing import IO

import pytest

from common.files import FILE_MODE, WriteFailed, write_atomic, write_json, write_text


def leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.endswith(".tmp")]


def test_result_files_are_written_whole_with_the_users_mode(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "table.csv"
    write_text(path, "a,b\n1,2\n")
    assert path.read_text() == "a,b\n1,2\n"
    assert os.stat(path).st_mode & 0o777 == FILE_MODE
    assert not leftovers(path.parent)


def test_a_file_below_a_file_cannot_be_written_and_raises_write_failed(tmp_path: Path) -> None:
    # A folder below a file cannot be made, even by root (who ignores a folder's mode).
    (tmp_path / "file").write_text("x")
    with pytest.raises(WriteFailed, match="cannot write .*below"):
        write_text(tmp_path / "file" / "below", "y")


def test_a_write_that_fails_midway_leaves_the_old_file_and_no_partial_one(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    write_json(path, {"success": True})
    before = path.read_bytes()

    def full_disk(f: IO[bytes]) -> None:
        f.write(b'{"success": fal')
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    with pytest.raises(WriteFailed, match="No space left on device"):
        write_atomic(path, full_disk)
    assert path.read_bytes() == before
    assert not leftovers(tmp_path)


def test_a_write_that_fails_leaves_no_file_where_there_was_none(tmp_path: Path) -> None:
    def broken(f: IO[bytes]) -> None:
        f.write(b"{")
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    with pytest.raises(WriteFailed):
        write_atomic(tmp_path / "result.json", broken)
    assert list(tmp_path.iterdir()) == []


def test_an_error_that_is_not_an_oserror_passes_through_and_still_cleans_up(tmp_path: Path) -> None:
    def interrupted(f: IO[bytes]) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_atomic(tmp_path / "result.json", interrupted)
    assert list(tmp_path.iterdir()) == []
