"""The recorder node: samples reach the disk within SYNC_PERIOD_S; a write failure has its own exit code."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from common.cli import EXIT_BAD_INPUT, EXIT_WRITE_FAILED
from common.errors import ConfigError
from common.wire.record import RecordReader, RecordWriter
from services.recorder import node as rec
from services.recorder.node import DRAIN_PERIOD_S, SYNC_PERIOD_S, Recorder

KEY = "clipfix/cell0/sim/status"


def test_every_sample_is_synced_within_the_sync_period_of_its_receipt(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A slow stream (one sample per drain) on a fake clock: with a count of
    # records between flushes instead, a crash would lose minutes of it.
    path = tmp_path / "r.cfxrec"
    synced_at: list[float] = []
    now = 0.0
    fsync = os.fsync

    def spy(fd: int) -> None:
        synced_at.append(now)
        fsync(fd)

    monkeypatch.setattr(os, "fsync", spy)
    with RecordWriter(path, "cell0") as writer:
        synced_at.clear()  # the header's
        recorder = Recorder(writer, sync_period_s=SYNC_PERIOD_S, drain_period_s=DRAIN_PERIOD_S)
        received: list[float] = []
        for i in range(200):  # 10 s of drains
            now = i * DRAIN_PERIOD_S
            received.append(now)
            recorder.on_sample(KEY, i.to_bytes(2, "big"))
            recorder.drain(now)
            on_disk = len(list(RecordReader(path)))
            # Every sample received more than SYNC_PERIOD_S ago is in the file.
            assert on_disk >= sum(1 for t in received if t < now - SYNC_PERIOD_S + 1e-9)
    gaps = [b - a for a, b in zip(synced_at, synced_at[1:], strict=False)]
    assert max(gaps) <= SYNC_PERIOD_S + 1e-9
    assert len(synced_at) >= 10 / SYNC_PERIOD_S  # not after every drain either: about every 0.5 s
    assert len(synced_at) < 200 / 2


def test_a_drain_period_longer_than_the_sync_period_is_refused(tmp_path: Path) -> None:
    with RecordWriter(tmp_path / "r.cfxrec", "cell0") as writer, pytest.raises(ConfigError, match="drain"):
        Recorder(writer, sync_period_s=0.1, drain_period_s=0.2)


def test_an_out_file_below_a_file_is_refused_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "r.cfxrec"
    assert rec.main(["--out", str(out)]) == EXIT_BAD_INPUT
    assert "cannot create it" in capsys.readouterr().err


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs Linux's /dev/full (a disk always full)")
def test_a_full_disk_exits_4_and_says_so(capsys: pytest.CaptureFixture[str]) -> None:
    assert rec.main(["--out", "/dev/full", "--overwrite"]) == EXIT_WRITE_FAILED == 4
    assert "clipfix-recorder: cannot write /dev/full: [Errno 28] No space left on device" in (
        capsys.readouterr().err
    )
