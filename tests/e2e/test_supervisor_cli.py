"""``clipfix-supervisor status`` and ``abort`` against a supervisor at work on a real cell."""

from __future__ import annotations

import json
import subprocess

import pytest

from common.wire.messages import SupervisorStatus
from services.launch.processes import python_module, spawn
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, wait_for

pytestmark = pytest.mark.e2e

CLI_TIMEOUT_S = 30.0


def cli(cell, *args: str) -> subprocess.CompletedProcess[str]:
    argv = python_module("services.supervisor", *args, "--connect", cell.endpoint, "--cell", cell.keys.cell)
    return subprocess.run(argv, capture_output=True, text=True, timeout=CLI_TIMEOUT_S)


def test_status_reports_the_running_supervisor_and_abort_stops_it_with_forces_off(
    sim_factory, bus_to
) -> None:
    # Real-time clock: the run lasts. The estimator watchdog is off: each CLI call starts a
    # Python process, and on two cores that can keep the estimator off the CPU for 20 ms
    # while a reflex is armed (the watchdog's own tests: tests/e2e/test_faults.py).
    cell = sim_factory("--start-fixture", "P4", "--estimator-timeout-ms", "inf")
    bus = bus_to(cell)
    seen: list[SupervisorStatus] = []
    bus.subscribe(cell.keys.supervisor_status(), seen.append, expect=SupervisorStatus)
    est = spawn(
        "estimator",
        python_module("services.estimator", "--connect", cell.endpoint, "--cell", "e2e"),
        echo=None,
    )
    sup = None
    try:
        assert bus.wait_alive(cell.keys.alive("estimator", "estimator"), PROCESS_START_TIMEOUT_S)
        argv = ("run", "--fixture", "P4", "--json", "--connect", cell.endpoint, "--cell", "e2e")
        sup = spawn("supervisor", python_module("services.supervisor", *argv), echo=None)
        wait_for(lambda: any(s.mp == "contact" for s in seen), PROCESS_START_TIMEOUT_S, "the contact MP")

        st = cli(cell, "status", "--json")
        assert st.returncode == 0, st.stderr
        status = json.loads(st.stdout)
        assert status["state"] == "fixing" and status["fixture"] == "P4" and status["mode"] == "estimation"
        assert status["iteration"] == 1 and status["fixtures_total"] == 1

        ab = cli(cell, "abort")
        assert ab.returncode == 0 and "abort requested" in ab.stdout, ab.stderr
        wait_for(lambda: not sup.alive(), PROCESS_START_TIMEOUT_S, "the supervisor to stop")
        assert sup.returncode == 1
        text = "\n".join(sup.lines)
        result = json.loads(text[text.index("{") :])
        assert result["fixtures"][0]["outcome"] == "aborted" and not result["success"]
        wait_for(lambda: any(s.state == "aborted" for s in seen), 10.0, "the aborted status")
    finally:
        if sup is not None:
            sup.stop()
        est.stop()


def test_status_without_a_supervisor_says_so_and_exits_1(sim_factory, bus_to) -> None:
    cell = sim_factory("--clock", "free")
    bus_to(cell)
    st = cli(cell, "status", "--timeout-s", "0.5")
    assert st.returncode == 1
    assert "no supervisor answered" in st.stderr
