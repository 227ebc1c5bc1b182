"""The MPs' set-points (common/primitives.py): those that move the hands from where they are, the preload."""

from __future__ import annotations

import numpy as np
import pytest

from common.frames import quat_to_mat
from common.primitives import RETREAT_SPEED_M_S, FixtureFrame, SkillParams, object_coords, set_points
from common.wire.messages import MPCommand

FRAME = FixtureFrame("P1", (0.5, 0.1, 0.08), (1.0, 0.0, 0.0, 0.0))
# Object-frame hand positions behind the clip (past its rear wall at y ~ 16 mm).
HANDS = {"left": (-0.06, 0.03, -0.004), "right": (0.06, 0.031, -0.003)}


def by_arm(mp: str, **kw: object) -> dict[str, MPCommand]:
    return {c.arm: c for c in set_points(mp, FRAME, SkillParams(), commander="t", mp_id=1, **kw)}  # type: ignore[arg-type]


@pytest.mark.parametrize("speed", [RETREAT_SPEED_M_S, -RETREAT_SPEED_M_S])
def test_lift_moves_each_hand_straight_up_or_down_from_where_it_is(speed: float) -> None:
    cmds = by_arm("lift", from_m=HANDS, speed_m_s=speed)
    for arm, c in cmds.items():
        np.testing.assert_array_equal(c.target_pos_m, HANDS[arm])
        np.testing.assert_array_equal(c.velocity_m_s, [0.0, 0.0, speed])
        assert np.all(c.stiffness_n_m > 0) and not np.any(c.force_n)


def test_retreat_backs_out_along_the_insertion_axis_at_the_current_height() -> None:
    for arm, c in by_arm("retreat", from_m=HANDS).items():
        np.testing.assert_array_equal(c.target_pos_m, HANDS[arm])
        np.testing.assert_array_equal(c.velocity_m_s, [0.0, -RETREAT_SPEED_M_S, 0.0])


def test_lift_needs_the_hands_position() -> None:
    with pytest.raises(ValueError, match="from_m"):
        set_points("lift", FRAME, SkillParams(), commander="t", mp_id=1)


def test_object_coords_takes_one_point_or_many_and_inverts_the_frame() -> None:
    q = np.array([np.cos(-0.8726), 0.0, 0.0, np.sin(-0.8726)])  # yaw -100 deg, as P2
    frame = FixtureFrame("P2", (0.56, 0.055, 0.083), tuple(q))
    local = np.random.default_rng(3).uniform(-0.05, 0.05, (7, 3))
    world = local @ quat_to_mat(q).T + np.array(frame.pos_m)
    np.testing.assert_allclose(object_coords(frame, world), local, atol=1e-12)
    for w, loc in zip(world, local, strict=True):
        assert object_coords(frame, w).shape == (3,)
        np.testing.assert_allclose(object_coords(frame, w), loc, atol=1e-12)


PRELOAD = {"left": -2.3, "right": 2.1}


@pytest.mark.parametrize("mp", ["contact", "pause", "insertion"])
def test_a_preload_adds_to_each_arms_push_along_y_only(mp: str) -> None:
    plain, loaded = by_arm(mp), by_arm(mp, preload_y_n=PRELOAD)
    for arm in ("left", "right"):
        np.testing.assert_allclose(loaded[arm].force_n[1] - plain[arm].force_n[1], PRELOAD[arm])
        np.testing.assert_array_equal(loaded[arm].force_n[[0, 2]], plain[arm].force_n[[0, 2]])
        assert loaded[arm].profile_f_max_n == plain[arm].profile_f_max_n


@pytest.mark.parametrize("mp", ["approach", "stretch", "retreat"])
def test_the_other_mps_ignore_the_preload(mp: str) -> None:
    for arm, c in by_arm(mp, preload_y_n=PRELOAD).items():
        np.testing.assert_array_equal(c.force_n, by_arm(mp)[arm].force_n)
