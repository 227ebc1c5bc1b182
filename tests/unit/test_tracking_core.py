"""The shape-tracking core: the regrasp point, the paths, and the collision checks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import ConfigError
from services.core.tracking import (
    Frame,
    PlanError,
    TrackingConfig,
    check_path,
    follower_carry,
    interpolate,
    master_path,
    point_along,
)

CFG = TrackingConfig()


def frame(name: str, x: float, y: float, yaw_deg: float = -90.0, z: float = 0.06) -> Frame:
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Frame(name, np.array([x, y, z]), rot)


def straight_cable(n: int = 33, length: float = 0.48) -> np.ndarray:
    """Tail at y = +length, master's end at y = 0 (ordered tail -> end)."""
    y = np.linspace(length, 0.0, n)
    return np.column_stack([np.full(n, 0.5), y, np.full(n, 0.06)])


def test_the_regrasp_point_lies_span_along_the_cable_from_the_masters_end() -> None:
    p = point_along(straight_cable(), 0.12)
    np.testing.assert_allclose(p, [0.5, 0.12, 0.06], atol=1e-9)


def test_the_regrasp_point_survives_vision_noise() -> None:
    rng = np.random.default_rng(3)
    errs = [
        np.linalg.norm(
            point_along(straight_cable() + rng.normal(0, 0.002, (33, 3)), 0.12) - [0.5, 0.12, 0.06]
        )
        for _ in range(200)
    ]
    assert float(np.percentile(errs, 95)) < 0.01  # well inside the gripper's 20 mm capture


def test_a_cable_shorter_than_the_span_is_a_plan_error() -> None:
    with pytest.raises(PlanError, match="shorter"):
        point_along(straight_cable(length=0.1), 0.12)
    with pytest.raises(PlanError, match="2 or more points"):
        point_along(np.zeros((1, 3)), 0.12)


def test_the_master_ends_at_its_approach_pose_of_the_next_fixture() -> None:
    a, b = frame("A", 0.52, 0.165), frame("B", 0.56, 0.055, -100.0)
    here = a.to_world((0.06, 0.004, 0.0))
    path = master_path(here, a, b, CFG)
    np.testing.assert_allclose(path[-1], b.to_world((0.06, -0.02, 0.0)), atol=1e-12)
    # It rises where it is, and travels raised.
    np.testing.assert_allclose(path[0], here + np.array([0.0, 0.0, CFG.rise_m]), atol=1e-12)
    assert path[1][2] == pytest.approx(path[2][2] + CFG.rise_m)


# The Table III board's fixtures: (x, y, yaw).
TABLE3 = [(0.52, 0.165, -90.0), (0.56, 0.055, -100.0), (0.52, -0.055, -80.0), (0.56, -0.165, -90.0)]
MAX_PULL_DEG = 15.0


@pytest.mark.parametrize("k", range(len(TABLE3) - 1))
def test_leaving_a_fixed_clip_the_master_pulls_the_cable_along_its_axis_not_out_of_its_throat(k: int) -> None:
    """Seen from the clip just fixed, the master stays within MAX_PULL_DEG of
    the clip's axis until it reaches the next stand-off: a hand pulling the
    cable towards the clip's front pulls it out through the throat."""
    a, b = frame("A", *TABLE3[k]), frame("B", *TABLE3[k + 1])
    here = a.to_world((CFG.span_m / 2, 0.004, 0.0))
    path = master_path(here, a, b, CFG)
    for p in interpolate(here, path[:3], 0.002):
        x, y, _ = a.rot.T @ (p - a.origin)
        assert x > 0.0
        assert math.degrees(math.atan2(abs(y), x)) < MAX_PULL_DEG


def test_a_path_through_a_fixture_is_refused_unless_high_enough() -> None:
    f = frame("F", 0.5, 0.0)
    start, end = np.array([0.5, 0.1, 0.06]), np.array([0.5, -0.1, 0.06])
    far_hand = np.array([0.0, 0.5, 0.5])
    with pytest.raises(PlanError, match="fixture F"):
        check_path(start, [end], far_hand, [f], CFG)
    high = np.array([0.0, 0.0, CFG.fixture_top_m + CFG.fixture_clear_z_m + 0.001])
    check_path(start + high, [end + high], far_hand, [f], CFG)
    check_path(start, [end], far_hand, [f], CFG, allowed=("F",))


def test_a_path_that_brings_the_hands_together_is_refused() -> None:
    other = np.array([0.5, 0.0, 0.06])
    with pytest.raises(PlanError, match="hands would come"):
        check_path(np.array([0.5, 0.2, 0.06]), [np.array([0.5, 0.03, 0.06])], other, [], CFG)
    check_path(np.array([0.5, 0.2, 0.06]), [np.array([0.5, 0.07, 0.06])], other, [], CFG)


def test_the_follower_carries_the_cable_to_its_approach_pose() -> None:
    b = frame("B", 0.56, 0.055)
    out = follower_carry(np.array([0.5, 0.2, 0.06]), b, CFG)
    np.testing.assert_allclose(out[-1], b.to_world((-0.06, -0.02, 0.0)), atol=1e-12)


def test_interpolation_steps_evenly_and_ends_on_the_waypoint() -> None:
    pts = interpolate(np.zeros(3), [np.array([0.1, 0.0, 0.0]), np.array([0.1, 0.05, 0.0])], 0.01)
    assert len(pts) == 15
    np.testing.assert_allclose(pts[-1], [0.1, 0.05, 0.0])
    steps = np.linalg.norm(np.diff(np.vstack([np.zeros(3), *pts]), axis=0), axis=1)
    assert steps.max() <= 0.01 + 1e-12


def test_bad_clearances_are_refused_with_the_value() -> None:
    with pytest.raises(ConfigError, match="tracking.hand_gap_m=-1"):
        TrackingConfig(hand_gap_m=-1.0)
    with pytest.raises(ConfigError, match="tracking.span_m"):
        TrackingConfig(span_m=0.0)
