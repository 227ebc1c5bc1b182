"""The real-time loop's pacing: sleeping or spinning, it keeps sim time at wall time."""

from __future__ import annotations

import time

import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.errors import ConfigError
from common.wire.keys import Keys
from services.sim.server import PACINGS, SimServer
from sim.physics import Cell
from sim.runner import CellRunner
from sim.scene import Scene

SCENE = Scene().at_fixture("P1")
TICKS = 100


def test_an_unknown_pacing_is_refused_by_name() -> None:
    with InMemoryBus(InMemoryNetwork()) as bus, pytest.raises(ConfigError, match="pacing"):
        SimServer(CellRunner(Cell(SCENE)), bus, Keys("unit"), pacing="nap")


@pytest.mark.parametrize("pacing", PACINGS)
def test_either_pacing_never_runs_ahead_of_wall_time(pacing: str) -> None:
    with InMemoryBus(InMemoryNetwork()) as bus:
        server = SimServer(CellRunner(Cell(SCENE)), bus, Keys("unit"), pacing=pacing)
        t0 = time.perf_counter()
        stats = server.run(duration_s=TICKS * SCENE.control_period_s)
        wall = time.perf_counter() - t0
        server.close()
    assert stats.ticks == TICKS
    # A lower bound only: the loop waits for each tick's time; a slow machine may take longer.
    assert wall >= (TICKS - 1) * SCENE.control_period_s
    assert server.spin == (pacing == "spin")
