"""``clipfix-bench system`` end to end: one short run reports its reactions as one JSON document.

Timing values are not asserted: speed targets are benchmarks, not test outcomes.
"""

from __future__ import annotations

import json

import pytest

from services.launch.processes import python_module, spawn
from tests.e2e.conftest import wait_for

pytestmark = pytest.mark.e2e

BENCH_TIMEOUT_S = 120.0  # one nominal P4 fixing takes ~15 s on the 2-core VM
STATS = ("reaction_ms", "reaction_state_ms", "reaction_state_first_arm_ms")


def test_one_run_at_the_nominal_fixture_reports_the_reactions_as_json() -> None:
    bench = spawn(
        "bench",
        python_module("services.tools.bench", "system", "--runs", "1", "--fixture", "P4", "--json"),
        echo=None,
    )
    try:
        wait_for(lambda: not bench.alive(), BENCH_TIMEOUT_S, "the system bench to finish")
    finally:
        code = bench.stop()
    text = "\n".join(bench.lines)
    assert code == 0, text
    start = bench.lines.index("{")  # the document's first line; anything before is log output
    result = json.loads("\n".join(bench.lines[start:]))
    assert result["bench"] == "system"
    assert result["runs"] == 1
    assert result["n"] >= 1, text
    for key in STATS:
        assert set(result[key]) == {"p50", "p90", "p99", "max", "n"}, key
        assert result[key]["n"] == result["n"]
    assert set(result["ticks"]) == {"p50", "p99", "max"}
    assert result["ticks"]["p50"] >= 1  # a switch comes after the tick that showed the event
    assert 0 <= result["by_reflex"] <= result["n"]
    assert isinstance(result["unmatched_events"], int)
    assert result["target_ms"] == 2.0
    assert 0 <= result["above_target"] <= result["by_reflex"]
    assert isinstance(result["pass"], bool)
