"""The supervisor as its own process: clip fixing with self-adjustment against sim + estimator."""

from __future__ import annotations

import json

import pytest

from services.launch.processes import python_module, spawn
from tests.e2e.conftest import wait_for

pytestmark = pytest.mark.e2e

MAX_ITERATIONS = 8
RUN_TIMEOUT_S = 240.0


@pytest.mark.parametrize(
    ("fixture", "first_anomaly"),
    [("P2", (0, 1)), ("P1", (0,))],  # C1 at dz = +5 mm: blocked; U1 at dz = -10 mm: missed
)
def test_the_supervisor_corrects_the_unseen_offset_until_zeta_is_0_1_0(
    sim_factory, bus_to, fixture: str, first_anomaly: tuple[int, ...]
) -> None:
    # The lock-step clock: every process takes every tick, so the route is the same on
    # any machine however loaded (on the wall clock a late "fixed" could push the cable
    # on through the pocket).
    cell = sim_factory(
        "--start-fixture", fixture, "--clock", "lockstep", "--follow", "supervisor", "--follow", "vision"
    )
    bus = bus_to(cell)
    est = spawn(
        "estimator",
        python_module(
            "services.estimator", "--connect", cell.endpoint, "--cell", cell.keys.cell, "--lockstep"
        ),
        echo=None,
    )
    # The supervisor as it is launched, with the camera: without it an MP that ran on
    # with the cable in the pocket cannot be told from a blockage (C1 at +5 mm).
    vision = spawn(
        "vision",
        python_module("services.vision", "--connect", cell.endpoint, "--cell", cell.keys.cell, "--lockstep"),
        echo=None,
    )
    try:
        assert bus.wait_alive(cell.keys.alive("estimator", "estimator"), 60.0)
        assert bus.wait_alive(cell.keys.alive("vision", "vision"), 60.0)
        sup = spawn(
            "supervisor",
            python_module(
                "services.supervisor",
                "run",
                "--fixture",
                fixture,
                "--json",
                "--connect",
                cell.endpoint,
                "--cell",
                cell.keys.cell,
                "--max-iterations",
                str(MAX_ITERATIONS),
                "--log-level",
                "WARNING",
                "--lockstep",
            ),  # fmt: skip
            echo=None,
        )
        wait_for(lambda: not sup.alive(), RUN_TIMEOUT_S, "the supervisor to finish")
        code = sup.stop()
    finally:
        est.stop()
        vision.stop()
    text = "\n".join(sup.lines)
    result = json.loads(text[text.index("{") :])
    assert code == 0, text
    assert result["success"] and result["route"] == [fixture]
    (fx,) = result["fixtures"]
    assert fx["outcome"] == "success" and fx["truth"] == "in pocket"
    attempts = fx["attempts"]
    # The last attempt: the paper's zeta*, or the clip took the cable with no detachment
    # detected and vision saw it in the pocket (the physics agrees: "in pocket" above).
    last = attempts[-1]
    assert last["diagnosis"] == "success"
    assert last["zeta"][:3] == [0, 1, 0] or (last["in_undetected"] and last["seen"] == "in the pocket"), last
    # The design height is wrong by the unseen offset: the first try shows the paper's anomaly.
    assert tuple(attempts[0]["zeta"]) == first_anomaly
    assert len(attempts) <= MAX_ITERATIONS
