"""Fault scenarios on real processes (services/tools/bench/faults.py): the sim's watchdogs and limits."""

from __future__ import annotations

import json
import signal
from collections.abc import Callable

import pytest

from services.tools.bench import faults as bench_faults
from services.tools.bench.faults import FaultResult

pytestmark = pytest.mark.e2e


# Fresh cells a scenario may take to reach its fault: on a busy machine the estimator can be
# starved past the sim's 20 ms watchdog before the insertion the fault waits for.
ATTEMPTS_TO_REACH_THE_FAULT = 3


def reaching_the_fault(scenario: Callable[[], FaultResult]) -> FaultResult:
    """The scenario's result from the first of its fresh cells that reached the fault."""
    for attempt in range(1, ATTEMPTS_TO_REACH_THE_FAULT + 1):
        try:
            return scenario()
        except bench_faults.FaultNotReached as exc:
            print(f"attempt {attempt}: the fault was not reached: {exc}")
            if attempt == ATTEMPTS_TO_REACH_THE_FAULT:
                raise
    raise AssertionError("unreachable")


def check(r: FaultResult) -> None:
    print(json.dumps(r.__dict__, indent=1, default=str))
    failed = [name for name, ok in r.detail.get("checks", {}).items() if not ok]
    assert r.passed, f"{r.name}: {r.lost}; failed checks: {failed}"


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGSTOP], ids=["kill", "stop"])
def test_an_estimator_lost_mid_insertion_holds_both_arms_within_20_ms_and_the_supervisor_reports_it(
    sig: signal.Signals,
) -> None:
    check(reaching_the_fault(lambda: bench_faults.estimator_fault(sig)))


def test_a_stopped_supervisor_lets_its_pushing_set_points_expire_at_their_deadline() -> None:
    check(reaching_the_fault(bench_faults.supervisor_stall))


def test_a_push_into_the_board_is_held_by_the_sims_force_limit_and_reported() -> None:
    check(bench_faults.force_limit())


def test_a_sim_restarted_mid_insertion_is_recovered_from_and_the_fixture_is_fixed() -> None:
    check(reaching_the_fault(bench_faults.sim_restart))
