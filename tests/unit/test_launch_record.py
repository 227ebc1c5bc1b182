"""clipfix-launch --record, before anything starts: a record file already there is kept and refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.launch import cli as launch_module


def test_an_existing_record_file_is_refused_before_anything_starts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    existing = tmp_path / "run.mcap"
    existing.write_bytes(b"keep me")

    assert launch_module.main(["--record", str(existing)]) == launch_module.EXIT_BAD_ARGS
    assert "exists" in capsys.readouterr().err
    assert existing.read_bytes() == b"keep me"
