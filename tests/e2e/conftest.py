"""Fixtures that start real ClipFix processes on a free loopback port."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from common.bus import BusConfig, ZenohBus
from common.wire.keys import Keys
from services.launch.processes import Child, free_port, python_module, spawn

PROCESS_START_TIMEOUT_S = 60.0
POLL_S = 0.005  # how often a wait re-checks its condition [s]


@dataclass
class Cell:
    """A running sim process and how to reach it."""

    endpoint: str
    keys: Keys
    sim: Child


def wait_for(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until true; fail the test naming ``what`` on timeout."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(POLL_S)


def start_sim(*args: str, cell: str = "e2e") -> Cell:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    child = spawn(
        "sim",
        python_module("services.sim", "--listen", endpoint, "--cell", cell, *args),
        echo=None,
    )
    return Cell(endpoint, Keys(cell), child)


@pytest.fixture
def sim_factory() -> Iterator[Callable[..., Cell]]:
    """Start sims with ``sim_factory(*args)``; all are stopped after the test."""
    started: list[Cell] = []

    def make(*args: str) -> Cell:
        c = start_sim(*args)
        started.append(c)
        return c

    yield make
    for c in started:
        code = c.sim.stop()
        assert code == 0, f"sim exited with {code}:\n" + "\n".join(c.sim.lines[-30:])


@pytest.fixture
def bus_to() -> Iterator[Callable[[Cell], ZenohBus]]:
    """A bus session connected to a cell, waiting until its sim is alive."""
    opened: list[ZenohBus] = []

    def connect(cell: Cell) -> ZenohBus:
        bus = ZenohBus(BusConfig(connect=(cell.endpoint,)))
        opened.append(bus)
        if not bus.wait_alive(cell.keys.alive("sim", "sim"), PROCESS_START_TIMEOUT_S):
            pytest.fail("the sim never declared its liveliness token:\n" + "\n".join(cell.sim.lines[-30:]))
        return bus

    yield connect
    for b in opened:
        b.close()
