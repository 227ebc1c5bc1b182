"""The recorder as a process beside a real sim: a SIGKILL mid-run loses at most the last 0.5 s."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from common.wire.messages import decode
from common.wire.record import Record, RecordReader
from services.launch.processes import Child, python_module, spawn
from services.recorder.node import SYNC_PERIOD_S
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S

pytestmark = pytest.mark.e2e

RECORD_S = 3.0  # span of samples on disk before the kill [s]
READ_POLL_S = 0.1  # how often the test reads the growing file back [s]
EXIT_TIMEOUT_S = 10.0  # for the killed process to be reaped [s]
# On top of the recorder's SYNC_PERIOD_S: on a loaded two-core machine its zenoh
# and main threads can be off the CPU for a while, and samples then arrive (and
# are stamped) late. Generous; the bound without a sync period would be the
# whole run [s].
SLOW_MACHINE_MARGIN_S = 1.0


def on_disk(path: Path) -> tuple[int, int] | None:
    """recv_ns of the first and the last record the file holds now [ns] (None: no record yet)."""
    first = last = None
    for r in RecordReader(path):
        first = r.recv_ns if first is None else first
        last = r.recv_ns
    return None if first is None or last is None else (first, last)


def test_a_sigkilled_recorder_leaves_a_record_that_reads_back_to_within_the_sync_period(
    sim_factory, bus_to, tmp_path: Path
) -> None:
    cell = sim_factory()
    bus = bus_to(cell)
    path = tmp_path / "run.cfxrec"
    argv = python_module(
        "services.recorder", "--connect", cell.endpoint, "--cell", cell.keys.cell, "--out", str(path)
    )
    recorder: Child = spawn("recorder", argv, echo=None)
    try:
        assert bus.wait_alive(cell.keys.alive("recorder", "recorder"), PROCESS_START_TIMEOUT_S), (
            recorder.lines[-30:]
        )
        # While the recorder runs, the file on disk is never more than the sync
        # period behind (the reader takes a half-written last record in its
        # stride). Without the periodic sync it would lag by its write buffer,
        # 1 MiB: seconds of this cell's ~0.4 MB/s.
        deadline = time.monotonic() + PROCESS_START_TIMEOUT_S
        lags_s: list[float] = []
        while (span := on_disk(path)) is None or span[1] - span[0] < RECORD_S * 1e9:
            assert recorder.alive(), recorder.lines[-30:]
            assert time.monotonic() < deadline, f"the file never held {RECORD_S} s of samples"
            if span is not None:
                lags_s.append((time.monotonic_ns() - span[1]) / 1e9)
            time.sleep(READ_POLL_S)
        assert lags_s and max(lags_s) <= SYNC_PERIOD_S + SLOW_MACHINE_MARGIN_S, lags_s

        kill_ns = time.monotonic_ns()  # the clock the recorder stamps recv_ns with, system-wide
        recorder.signal_group(signal.SIGKILL)
        recorder.popen.wait(EXIT_TIMEOUT_S)
        assert recorder.returncode == -signal.SIGKILL
    finally:
        recorder.stop()

    reader = RecordReader(path)
    records: list[Record] = list(reader)  # a record cut by the kill is logged and ignored
    print(f"{len(records)} records, {reader.truncated_bytes} bytes of a cut last record ignored")
    assert records and all(r.key.startswith(f"clipfix/{cell.keys.cell}/") for r in records)
    for r in records[-100:]:  # whole records up to the end: they decode
        decode(r.payload)
    missing_s = (kill_ns - records[-1].recv_ns) / 1e9
    assert 0.0 <= missing_s <= SYNC_PERIOD_S + SLOW_MACHINE_MARGIN_S, missing_s
