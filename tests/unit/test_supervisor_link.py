"""The supervisor's bus-side bookkeeping: zeta, the reflexes' switches, truth labels, the report."""

from __future__ import annotations

import numpy as np

from common.wire.messages import ArmState, CableShape, ClipTruth, ContactEvent
from services.core.supervisor import Attempt, Seen
from services.supervisor import SHAPES_KEPT, FixtureResult, Link, format_table, result_json


def event(attempt: int, zeta: list[int], detector: str = "cci") -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=0, mp_id=1, attempt=attempt, fixture="P1", detector=detector, state=zeta[-1],
        zeta=np.array(zeta, float), zeta_t_s=np.zeros(len(zeta)), wall_ns=0,
    )  # fmt: skip


def truth(**flags: bool) -> ClipTruth:
    one = {k: np.array([flags.get(k, False)]) for k in ("touching_opening", "touching_base", "in_pocket")}
    force = np.array([5.0 if any(flags.values()) else 0.0])
    return ClipTruth(
        stamp_ns=0,
        seq=0,
        clips=("P1",),
        at_rear_wall=np.array([False]),
        force_n=force,
        resist_y_n=force,
        **one,
    )


def state(arm: str, mp_id: int) -> ArmState:
    z = np.zeros
    return ArmState(
        stamp_ns=0, seq=0, arm=arm, q_rad=z(7), dq_rad_s=z(7), tau_J_Nm=z(7), O_T_EE=np.eye(4).ravel(),
        O_dP_EE=z(6), O_F_ext_hat_K=z(6), O_F_ff_K=z(6), control_command_success_rate=1.0,
        mp_id=mp_id, grasping=False, wall_ns=0,
    )  # fmt: skip


def test_zeta_is_kept_per_attempt_from_the_skills_detector_only() -> None:
    link = Link()
    link.on_event(event(3, [0, 1]))
    link.on_event(event(2, [0, 1, 0]))  # another attempt's event
    link.on_event(event(3, [0, 1, 0], detector="fc"))  # a baseline detector
    assert link.zeta(3) == (0, 1)
    link.on_event(event(3, [0, 1, 0]))
    assert link.zeta(3) == (0, 1, 0)
    assert link.zeta(2) == (0, 1, 0)
    assert link.zeta(9) == (0,)


def test_a_reflex_counts_as_fired_once_both_arms_report_its_mp_id() -> None:
    link = Link()
    assert not link.in_force(5)
    link.on_state(state("left", 5))
    assert not link.in_force(5)  # the other arm has not been heard under it
    link.on_state(state("right", 4))
    assert not link.in_force(5)
    link.on_state(state("right", 5))
    assert link.in_force(5)
    link.on_state(state("left", 6))  # a later set-point: 5 was in force before it
    assert link.in_force(5) and not link.in_force(6)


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
    vetoed = FixtureResult(
        "P3", "C3", [Attempt(0.0, 18.0, (0, 1, 0), vision_y_m=-0.0042, seen=Seen.FRONT)], "failed", ""
    )
    f = result_json([vetoed], mode="estimation", scene="t", seed=1, route=["P3"])["fixtures"][0]["attempts"][
        0
    ]
    assert (f["diagnosis"], f["vision_y_mm"], f["seen"]) == ("false detachment", -4.2, "in front")
    assert "[0, 1, 0] (+0.0 mm, 18.0 N, vision: in front)" in format_table(
        result_json([vetoed], mode="estimation", scene="t", seed=1, route=["P3"])
    )
    assert result_json([ok], mode="estimation", scene="t", seed=1, route=["P1", "P2"])["success"] is False


def test_the_link_keeps_the_recent_vision_frames_and_returns_those_since_a_time() -> None:
    link = Link()
    for i in range(SHAPES_KEPT + 10):  # 30 Hz frames, 33.3 ms apart
        link.on_shape(
            CableShape(
                stamp_ns=i * 33_333_333,
                seq=i,
                source="vision",
                points_m=np.zeros(6),
                noise_m=0.002,
                wall_ns=0,
            )
        )
    assert link.shape is not None and link.shape.seq == SHAPES_KEPT + 9
    assert len(link.shapes_since(0.0)) == SHAPES_KEPT  # bounded: the oldest went first
    since = link.shapes_since((SHAPES_KEPT + 6) * 0.0333334)
    assert [m.seq for m in since] == [SHAPES_KEPT + 7, SHAPES_KEPT + 8, SHAPES_KEPT + 9]


def test_the_link_keeps_every_clips_latest_pocket_flag_for_the_routes_end() -> None:
    link = Link()
    link.watch("P1")
    link.on_truth(truth(in_pocket=True))
    assert link.in_pocket_now == {"P1": True}
    link.on_truth(truth())  # a later fixture pulled the cable out
    assert link.in_pocket_now == {"P1": False} and link.truth_label() == "left the pocket"
    lost = FixtureResult("P1", "U1", [], "success", "in pocket", truth_at_end="out of the pocket")
    r = result_json([lost], mode="estimation", scene="t", seed=0, route=["P1"])
    assert r["fixtures"][0]["truth_at_end"] == "out of the pocket"
    assert "at the end" in format_table(r) and "out of the pocket" in format_table(r)
    assert "truth at the route's end: the cable in 0/1 clips (out of P1)" in format_table(r)
