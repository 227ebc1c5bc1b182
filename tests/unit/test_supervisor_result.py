"""services.supervisor.save_result: the --result-file is written whole, or exit 4 with the reason."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.cli import EXIT_WRITE_FAILED
from services.supervisor import save_result

TEXT = json.dumps({"success": True, "fixtures": []}, indent=2)


def test_the_result_file_is_written_whole_with_no_temporary_file_left(tmp_path: Path) -> None:
    path = tmp_path / "result.json"
    assert save_result(str(path), TEXT) == 0
    assert json.loads(path.read_text()) == json.loads(TEXT)
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]


def test_a_result_file_that_cannot_be_written_exits_4_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A folder below a file cannot be made, even by root (who ignores a folder's mode).
    (tmp_path / "file").write_text("x")
    path = tmp_path / "file" / "result.json"
    assert save_result(str(path), TEXT) == EXIT_WRITE_FAILED == 4
    err = capsys.readouterr().err
    assert "clipfix-supervisor: the route ran but its --result-file failed: cannot write" in err
    assert str(path) in err and "refused" not in err
