"""Deployed = evaluated, pure parts: judgements from outputs and from messages, compared, scored, reported."""

from __future__ import annotations

import numpy as np
import pytest

from common.wire.messages import ContactEvent, Indicators
from services.core.estimator import ContactEstimator, Output
from services.tools.experiment import compare
from services.tools.experiment.trials import Protocol, _feed, plan_of, run_in_process, table_settings

DT_NS = 1_000_000


def output(
    states: tuple[int, int, int, int], events: tuple[tuple[int, int], ...] = (), f: float = 1.0
) -> Output:
    return Output(f, f / 2, 2.0, 0.5, 0.25, True, 0.1, 0.2, 3.0, states, events)


OUTPUTS = [
    output((0, 0, 0, 0)),
    output((1, 1, 1, 1), ((0, 1), (1, 1), (2, 1), (3, 1)), f=2.0),
    output((1, 1, 1, 1), f=3.0),
    output((0, 1, 1, 0), ((0, 0), (3, 0)), f=-1.5),
]


def messages_of(outputs: list[Output]) -> tuple[list[ContactEvent], list[Indicators]]:
    """What an estimator process would have published for ``outputs`` (tick n at n ms)."""
    events: list[ContactEvent] = []
    indicators: list[Indicators] = []
    for i, o in enumerate(outputs):
        stamp = (i + 1) * DT_NS
        for d, state in o.events:
            events.append(
                ContactEvent(
                    stamp_ns=stamp, seq=len(events) + 1, mp_id=1, attempt=1, fixture="T",
                    detector=("cci", "fc", "dfdt", "cusum")[d], state=state, zeta=np.zeros(1),
                    zeta_t_s=np.zeros(1), wall_ns=0,
                )
            )  # fmt: skip
        indicators.append(
            Indicators(
                stamp_ns=stamp, seq=i + 1, mp_id=1, attempt=1, phase="insertion", f_c_raw_n=o.f_c_raw,
                f_c_n=o.f_c, f_push_n=o.f_push, rho_e=o.rho_e, rho_c=o.rho_c, rho_c_valid=o.rho_c_valid,
                mu=o.mu, sigma=o.sigma, dfdt_n_s=o.dfdt, state_cci=o.states[0], state_fc=o.states[1],
                state_dfdt=o.states[2], state_cusum=o.states[3], source_wall_ns=0, wall_ns=0,
            )
        )  # fmt: skip
    return events, indicators


STAMPS = {(i + 1) * DT_NS: i + 1 for i in range(len(OUTPUTS))}
RESULT = {
    "truth": {"force_peak_s": 0.1, "pocket_s": 0.2, "rear_wall_s": None},
    "detectors": {"cci": {"strict": {"success": True}, "lenient": {"success": True}}},
}


def test_outputs_and_the_messages_made_of_them_are_one_judgement() -> None:
    mine = compare.of_outputs(OUTPUTS)
    events, indicators = messages_of(OUTPUTS)
    theirs = compare.of_messages(events, indicators[::-1], STAMPS, len(OUTPUTS))
    assert mine.events == [
        ("cci", 1, 2),
        ("fc", 1, 2),
        ("dfdt", 1, 2),
        ("cusum", 1, 2),
        ("cci", 0, 4),
        ("cusum", 0, 4),
    ]
    assert theirs.events == mine.events
    assert np.array_equal(theirs.indicators, mine.indicators)
    row = compare.compare(mine, theirs, RESULT, RESULT)
    assert all(row["identical"].values()) and row["first_difference"] is None
    assert row["indicators"] == {
        "received": 4,
        "missing": 0,
        "differing_ticks": 0,
        "max_abs_f_c_raw_diff_n": 0.0,
    }


def test_one_event_a_tick_late_is_a_difference_that_names_the_event() -> None:
    mine = compare.of_outputs(OUTPUTS)
    late = OUTPUTS[:3] + [output((1, 1, 1, 1)), output((0, 1, 1, 0), ((0, 0), (3, 0)), f=-1.5)]
    events, indicators = messages_of(late)
    stamps = {(i + 1) * DT_NS: i + 1 for i in range(len(late))}
    theirs = compare.of_messages(events, indicators, stamps, len(late))
    row = compare.compare(mine, theirs, RESULT, RESULT)
    assert not row["identical"]["events"] and not row["identical"]["indicators"]
    assert row["first_difference"] == "event 4: in-process ('cci', 0, 4), live ('cci', 0, 5)"


def test_a_tick_whose_indicators_never_came_is_counted_missing_not_compared() -> None:
    mine = compare.of_outputs(OUTPUTS)
    events, indicators = messages_of(OUTPUTS)
    theirs = compare.of_messages(events, indicators[:2] + indicators[3:], STAMPS, len(OUTPUTS))
    row = compare.compare(mine, theirs, RESULT, RESULT)
    assert row["identical"]["events"] and row["identical"]["indicators"]
    assert row["indicators"]["received"] == 3 and row["indicators"]["missing"] == 1


def test_one_indicator_one_bit_off_is_a_difference() -> None:
    mine = compare.of_outputs(OUTPUTS)
    off = list(OUTPUTS)
    off[2] = off[2]._replace(rho_c=float(np.nextafter(off[2].rho_c, 1.0)))
    events, indicators = messages_of(off)
    row = compare.compare(mine, compare.of_messages(events, indicators, STAMPS, len(off)), RESULT, RESULT)
    assert row["identical"]["events"] and not row["identical"]["indicators"]
    assert row["indicators"]["differing_ticks"] == 1


def test_what_comes_after_the_trial_is_left_out_and_an_unknown_stamp_within_it_is_refused() -> None:
    events, indicators = messages_of(OUTPUTS)
    beyond = compare.of_messages(events, indicators, dict(list(STAMPS.items())[:3]), 3)
    assert beyond.events == compare.of_outputs(OUTPUTS[:3]).events and beyond.ticks == 3
    with pytest.raises(ValueError, match="names no tick"):
        compare.of_messages(events, indicators, {DT_NS: 1, 3 * DT_NS: 3, 5 * DT_NS: 5}, 5)


def test_first_difference_names_the_longer_list_s_extra_event() -> None:
    a = [("cci", 1, 2)]
    assert compare.first_difference(a, a) is None
    assert compare.first_difference(a, []) == "event 0: only in-process has ('cci', 1, 2)"
    assert compare.first_difference([], a) == "event 0: only live has ('cci', 1, 2)"


def test_the_report_counts_identical_trials_and_says_where_one_differs() -> None:
    mine = compare.of_outputs(OUTPUTS)
    same = {"setting": "I-linear-P1", "trial": 0, **compare.compare(mine, mine, RESULT, RESULT)}
    other = compare.of_outputs(OUTPUTS[:3])
    differs = {"setting": "I-linear-P1", "trial": 1, **compare.compare(mine, other, RESULT, RESULT)}
    failed = {
        "setting": "I-log-P2",
        "trial": 0,
        **compare.failed(mine, RESULT, "the sim process exited with 1"),
    }
    for row in (same, differs, failed):
        row["wall_s"] = {"in_process": 1.0, "live": 2.0}
    md = compare.to_markdown([same, differs, failed], {"seed": 0})
    assert "Events identical (detector, state, tick): 1 / 3 trials." in md
    assert "I-linear-P1 trial 1: event 4: only in-process has ('cci', 0, 4)" in md
    assert "| I-log-P2 | 0 | - | - | **failed** |" in md and "the sim process exited with 1" in md


def test_a_live_record_judged_as_in_process_scores_as_the_in_process_trial() -> None:
    """The live scoring path (events by tick, the live record's phases and clock) gives the
    in-process result when handed the in-process judgement: only the F_c sweep is not run live."""
    job = (table_settings("I")[0], 0, 0, Protocol(T_push_s=0.3))
    in_result, _cols, r = run_in_process(job)
    plan = plan_of(job)
    judged = compare.of_outputs(_feed(ContactEstimator(plan.protocol.estimator), r))
    live = compare.scored(plan, r, judged)
    assert live["truth"] == in_result["truth"] and live["detectors"] == in_result["detectors"]
    assert live["fc_sweep_events"] == {} and live["insertion_start_s"] == in_result["insertion_start_s"]
