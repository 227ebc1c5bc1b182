"""Fault scenarios on real processes: what the cell does when one of its parts fails.

``clipfix-bench faults --json`` runs each scenario on a fresh cell of real
processes on loopback zenoh (the real-time clock: a stopped process must not
stop the sim's clock) and prints, per scenario, the measured reaction (ms of
sim time), whether it passed, and what was lost. The e2e tests call the same
functions (``tests/e2e/test_faults.py``).

- ``estimator-kill`` / ``estimator-stop``: the estimator is SIGKILLed or
  SIGSTOPped 0.1 s into an insertion. The sim's watchdog (``sim.safety``)
  holds both arms at most ``estimator_silence_s`` (20 ms) of sim time after
  the last indicators came in; the supervisor reports the fault; no clip sees
  more than the force it had at the signal plus 2 N.
- ``supervisor-stop``: the supervisor is SIGSTOPped 0.1 s into an insertion.
  Its renewals stop, and the sim holds each arm at the set-point deadline
  (``setpoint_validity_s``, 300 ms after the last renewal or switch).
- ``sim-restart``: the sim is SIGKILLed 0.1 s into an insertion and started
  again (with the cable at the fixture, as a real cell's stays). The
  estimator restarts its tick stream on the new epoch; the supervisor starts
  the fixture over, counted as a fault, not a failed attempt, and completes.
- ``recorder-kill``: the recorder is SIGKILLed; its record reads back, with at
  most its sync period (0.5 s) of samples missing.
- ``lossy-bus``: Table I live (one trial a cell) over a clean bus and with 5 %
  of the arms' states dropped (``clipfix-sim --fault-drop``): the strict
  detection success stays within 10 points, and the estimator counts the gaps.
- ``force-limit``: a commander pushes an arm 25 N (plus a 10 N spring) down
  onto the board. The sim's force limit (30 N for 5 ms) holds it and reports it.

The pieces: ``faults_cell`` (a fresh cell, its observer and the waits that bring it to
its fault), ``faults_scenarios`` (one function per scenario, with its checks), and here
the table of scenarios and the run over them.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

from services.tools.bench.faults_cell import FaultCell, FaultNotReached, Observer, fault_cell, wait_until
from services.tools.bench.faults_scenarios import (
    FaultResult,
    estimator_fault,
    force_limit,
    lossy_bus,
    recorder_kill,
    sim_restart,
    supervisor_stall,
)

__all__ = [
    "SCENARIOS",
    "FaultCell",
    "FaultNotReached",
    "FaultResult",
    "Observer",
    "estimator_fault",
    "fault_cell",
    "force_limit",
    "lossy_bus",
    "recorder_kill",
    "run",
    "sim_restart",
    "supervisor_stall",
    "wait_until",
]

SCENARIOS: dict[str, Callable[[], FaultResult]] = {
    "estimator-kill": lambda: estimator_fault(signal.SIGKILL),
    "estimator-stop": lambda: estimator_fault(signal.SIGSTOP),
    "supervisor-stop": supervisor_stall,
    "force-limit": force_limit,
    "sim-restart": sim_restart,
    "recorder-kill": recorder_kill,
    "lossy-bus": lossy_bus,
}


def run(names: list[str] | None = None) -> dict[str, Any]:
    """Every scenario of ``names`` (default: all), one fresh cell each."""
    out: list[dict[str, Any]] = []
    for name in names or list(SCENARIOS):
        t0 = time.monotonic()
        try:
            r = SCENARIOS[name]()
        except (TimeoutError, RuntimeError) as exc:
            r = FaultResult(name, False, None, 0.0, f"the scenario did not complete: {exc}")
        d = asdict(r)
        d["wall_s"] = round(time.monotonic() - t0, 1)
        out.append(d)
    return {"scenarios": out, "passed": sum(1 for d in out if d["passed"]), "total": len(out)}
