"""The supervisor's bus-side bookkeeping: event-driven switches, truth labels, the report."""

from __future__ import annotations

import numpy as np

from common.messages import ClipTruth, ContactEvent
from services.core.supervisor import Attempt
from services.supervisor import FixtureResult, Link, Reaction, format_table, result_json


def event(attempt: int, zeta: list[int], detector: str = "cci") -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=0, mp_id=1, attempt=attempt, fixture="P1", detector=detector, state=zeta[-1],
        zeta=np.array(zeta, float), zeta_t_s=np.zeros(len(zeta)), wall_ns=0,
    )  # fmt: skip


def truth(**flags: bool) -> ClipTruth:
    one = {k: np.array([flags.get(k, False)]) for k in ("touching_opening", "touching_base", "in_pocket")}
    force = np.array([5.0 if any(flags.values()) else 0.0])
    return ClipTruth(stamp_ns=0, seq=0, clips=("P1",), at_rear_wall=np.array([False]), force_n=force, **one)


def test_the_switch_fires_once_in_the_callback_when_zeta_matches() -> None:
    link, fired = Link(), []
    link.arm(Reaction(3, lambda z: len(z) >= 3, lambda: fired.append(1)))
    link.on_event(event(3, [0, 1]))
    link.on_event(event(2, [0, 1, 0]))  # another attempt's event
    link.on_event(event(3, [0, 1, 0], detector="fc"))  # a baseline detector
    assert fired == []
    link.on_event(event(3, [0, 1, 0]))
    link.on_event(event(3, [0, 1, 0, 1]))
    assert fired == [1]
    assert link.zeta(3) == (0, 1, 0, 1)


def test_a_cleared_reaction_never_fires() -> None:
    link, fired = Link(), []
    link.arm(Reaction(1, lambda z: True, lambda: fired.append(1)))
    link.arm(None)
    link.on_event(event(1, [0, 1]))
    assert fired == []


def test_truth_labels_what_the_physics_did_at_the_watched_clip() -> None:
    link = Link()
    link.watch("P1")
    assert link.truth_label() == "no truth"
    link.on_truth(truth())
    assert link.truth_label() == "never touched"
    link.on_truth(truth(touching_base=True))
    assert link.truth_label() == "blocked at the base"
    link.on_truth(truth(in_pocket=True))
    assert link.truth_label() == "in pocket"
    link.watch("P2")  # another clip: P1's truth is not counted
    link.on_truth(truth(in_pocket=True))
    assert link.truth_label() == "no truth"


def test_the_report_lists_every_iteration_and_succeeds_only_if_all_fixtures_do() -> None:
    ok = FixtureResult(
        "P1", "U1", [Attempt(0.001, 18.0, (0,)), Attempt(-0.004, 18.0, (0, 1, 0))], "success", "in pocket"
    )
    bad = FixtureResult("P2", "C1", [Attempt(0.0, 20.0, ())], "entry blockage", "blocked at the base")
    r = result_json([ok, bad], mode="baseline", scene="table3", seed=0, route=["P1", "P2"])
    assert r["success"] is False and [f["iterations"] for f in r["fixtures"]] == [2, 1]
    assert r["fixtures"][1]["attempts"][0]["diagnosis"] == "not estimated"
    text = format_table(r)
    assert "[0] (+1.0 mm, 18.0 N); [0, 1, 0] (-4.0 mm, 18.0 N)" in text
    assert "1/2 fixtures succeeded" in text
    assert result_json([ok], mode="estimation", scene="t", seed=1, route=["P1", "P2"])["success"] is False
