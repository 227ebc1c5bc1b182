"""``common.cli.CpuLatencyRequest``: the PM QoS CPU wake-up latency request of the 1 kHz
processes. A plain file stands in for ``/dev/cpu_dma_latency`` (the real one is root's, and
holding it changes the whole machine): what is written, when it is let go, and that a refusal
is survived."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

import pytest

from common.cli import CPU_LATENCY_US_MAX, CpuLatencyRequest
from common.errors import ConfigError
from services.estimator import node as estimator
from services.sim import server as sim_server


def open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_the_request_writes_the_value_as_an_s32_and_is_let_go_at_the_end_of_the_block(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    before = open_fds()
    with CpuLatencyRequest(25, path=str(dev)) as req:
        assert req.held
        assert open_fds() - before  # the file is held open: that is the request
    assert not req.held
    assert open_fds() == before
    assert int.from_bytes(dev.read_bytes(), sys.byteorder, signed=True) == 25


def test_minus_one_asks_nothing(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    with CpuLatencyRequest(-1, path=str(dev)) as req:
        assert not req.held
    assert dev.read_bytes() == b""


def test_a_refused_request_is_logged_and_the_process_runs_on(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    with (
        caplog.at_level(logging.INFO, logger="clipfix"),
        CpuLatencyRequest(0, path=str(tmp_path / "none")) as req,
    ):
        assert not req.held
    assert "no CPU wake-up latency request" in caplog.text


@pytest.mark.parametrize("us", [-2, CPU_LATENCY_US_MAX + 1, 1.5, "0", True])
def test_a_value_the_kernel_cannot_take_is_refused_by_name(us: object) -> None:
    with pytest.raises(ConfigError, match="cpu_latency_us"):
        CpuLatencyRequest(us)  # type: ignore[arg-type]


@pytest.mark.parametrize("main", [sim_server.main, estimator.main])
def test_the_1khz_processes_refuse_a_bad_value_before_starting(
    main: object, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--cpu-latency-us", "-5"]) == 2  # type: ignore[operator]
    assert "cpu_latency_us" in capsys.readouterr().err
