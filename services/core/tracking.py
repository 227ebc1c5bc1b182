"""The shape-tracking skill's pure core: where the hands go between two fixtures.

Master–follower (the paper's Sec. V): the master holds the cable's end all
along; the follower holds the cable only while a clip is fixed. Moving on from
fixture k (its clip now holds the cable) to fixture k+1:

1. the follower opens its gripper and lifts ``lift_m`` clear of the clips;
2. the master rises ``rise_m`` where it is (25 mm: the clips stand 8-9 mm
   above their throat, which may sit 10 mm above its design height; at 10 mm
   the master's finger met P3's roof on the Table III board and pressed it
   with 126 N), travels to ``standoff_m`` in
   front of fixture k+1, ``overshoot_m`` beyond ``+span/2`` along its cable
   axis, and comes to the approach pose at ``+span/2``; the cable slides
   through the clips already fixed behind it. It does not back off in front
   of clip k first: at ``+span/2`` from it, backing off 4.5 cm pulled the
   cable 37 degrees towards that clip's throat and out of it (recorded at P2);
   the straight travel to the next stand-off pulls within 13 degrees of the
   clip's axis on the Table III board.
   An overshoot leaves that much slack behind the follower; it is off by
   default, since on this board 3-5 cm of slack made later iterations at C3
   (P3) erratic (the dz sweep), and the pull on the clip fixed last is
   handled by the passed-the-clip test of ``services.core.supervisor``;
3. once the cable has settled, the vision shape gives the point ``span`` along
   the cable from the master's end; the follower goes above it, down onto it,
   closes, and carries it to its approach pose at ``-span/2``.

Every path is checked before it is sent: a moving hand keeps ``hand_gap_m``
from the other hand, and passes no fixture closer than ``fixture_gap_m``
unless it is ``fixture_clear_z_m`` above the fixture's top. A plan that breaks
either raises :class:`PlanError`; the supervisor then fails the fixture
instead of driving the arms into each other or into the board.

Coordinates are world [m]; fixture frames are given as (origin, rotation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.errors import ConfigError


class PlanError(ValueError):
    """No collision-free motion for the next fixture."""


@dataclass(frozen=True)
class TrackingConfig:
    """Clearances and offsets of the shape-tracking skill [m]."""

    span_m: float = 0.12
    approach_m: float = 0.02
    standoff_m: float = 0.025
    rise_m: float = 0.025
    lift_m: float = 0.03
    overshoot_m: float = 0.0
    hand_gap_m: float = 0.06
    fixture_gap_m: float = 0.018
    fixture_clear_z_m: float = 0.02
    fixture_top_m: float = 0.02  # clip height above its throat centre, for the clearance test

    def __post_init__(self) -> None:
        for name in (
            "span_m",
            "approach_m",
            "standoff_m",
            "rise_m",
            "lift_m",
            "overshoot_m",
            "hand_gap_m",
            "fixture_gap_m",
            "fixture_clear_z_m",
            "fixture_top_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"tracking.{name}", v, "must be finite and >= 0")
        if self.span_m <= 0.0:
            raise ConfigError("tracking.span_m", self.span_m, "must be > 0")


@dataclass(frozen=True)
class Frame:
    """A fixture's object frame in world: x along the cable, y into the clip, z up."""

    name: str
    origin: np.ndarray  # (3,)
    rot: np.ndarray  # (3, 3), columns x, y, z

    def to_world(self, p_obj: tuple[float, float, float]) -> np.ndarray:
        return self.origin + self.rot @ np.asarray(p_obj, dtype=float)


def point_along(points: np.ndarray, arc_m: float, *, smooth: int = 3) -> np.ndarray:
    """The point ``arc_m`` along the polyline from its LAST point (the master's end).

    ``points`` (N, 3) are ordered from the tail to the master's end. A moving
    average over ``smooth`` points first takes the edge off the vision noise
    (which otherwise lengthens every segment).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise PlanError(f"a shape needs 2 or more points (N, 3), got {pts.shape}")
    if smooth > 1 and len(pts) > smooth:
        kernel = np.ones(smooth) / smooth
        inner = np.column_stack([np.convolve(pts[:, i], kernel, mode="valid") for i in range(3)])
        pts = np.vstack([pts[:1], inner, pts[-1:]])
    rev = pts[::-1]
    seg = np.linalg.norm(np.diff(rev, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if arc_m > cum[-1]:
        raise PlanError(f"the cable seen is {cum[-1]:.3f} m long, shorter than {arc_m:.3f} m")
    i = int(np.searchsorted(cum, arc_m, side="right")) - 1
    i = min(i, len(seg) - 1)
    t = (arc_m - cum[i]) / seg[i] if seg[i] > 0 else 0.0
    return rev[i] + t * (rev[i + 1] - rev[i])


def master_path(here: np.ndarray, frm: Frame, to: Frame, cfg: TrackingConfig) -> list[np.ndarray]:
    """Waypoints (world) of the master from its hold at ``frm`` to its approach pose at ``to``."""
    up = np.array([0.0, 0.0, cfg.rise_m])
    w1 = np.asarray(here, dtype=float) + up
    x = cfg.span_m / 2
    w3 = to.to_world((x + cfg.overshoot_m, -(cfg.approach_m + cfg.standoff_m), 0.0))
    w2 = w3 + up
    w4 = to.to_world((x, -cfg.approach_m, 0.0))
    return [w1, w2, w3, w4]


def follower_lift(here: np.ndarray, cfg: TrackingConfig) -> list[np.ndarray]:
    """The follower, gripper open, straight up off the cable."""
    return [here + np.array([0.0, 0.0, cfg.lift_m])]


def follower_path(here: np.ndarray, grasp_point: np.ndarray, cfg: TrackingConfig) -> list[np.ndarray]:
    """The follower from its lifted pose to above the grasp point and down onto it."""
    above = grasp_point + np.array([0.0, 0.0, cfg.lift_m])
    top = np.array([above[0], above[1], max(above[2], here[2])])
    return [top, above, grasp_point]


def follower_carry(grasp_point: np.ndarray, to: Frame, cfg: TrackingConfig) -> list[np.ndarray]:
    """The follower, cable in hand, to its approach pose at ``to``."""
    return [grasp_point + np.array([0.0, 0.0, 0.005]), to.to_world((-cfg.span_m / 2, -cfg.approach_m, 0.0))]


def check_path(
    start: np.ndarray,
    waypoints: list[np.ndarray],
    other_hand: np.ndarray,
    fixtures: list[Frame],
    cfg: TrackingConfig,
    *,
    allowed: tuple[str, ...] = (),
    step_m: float = 0.005,
) -> None:
    """Raise PlanError if the straight segments through ``waypoints`` collide.

    ``allowed`` names fixtures the hand may come near (the one it works at).
    """
    prev = np.asarray(start, dtype=float)
    for w in waypoints:
        w = np.asarray(w, dtype=float)
        n = max(1, int(math.ceil(float(np.linalg.norm(w - prev)) / step_m)))
        for s in np.linspace(0.0, 1.0, n + 1):
            p = prev + s * (w - prev)
            gap = float(np.linalg.norm(p - other_hand))
            if gap < cfg.hand_gap_m:
                raise PlanError(f"the hands would come {gap * 1e3:.0f} mm apart at {np.round(p, 3).tolist()}")
            for f in fixtures:
                if f.name in allowed:
                    continue
                d_xy = float(np.linalg.norm((p - f.origin)[:2]))
                clear = p[2] - (f.origin[2] + cfg.fixture_top_m)
                if d_xy < cfg.fixture_gap_m and clear < cfg.fixture_clear_z_m:
                    raise PlanError(
                        f"a hand would pass {d_xy * 1e3:.0f} mm from fixture {f.name}, "
                        f"only {clear * 1e3:.0f} mm above it"
                    )
        prev = w


def interpolate(start: np.ndarray, waypoints: list[np.ndarray], step_m: float) -> list[np.ndarray]:
    """Set-points every ``step_m`` along the straight segments through ``waypoints``."""
    out: list[np.ndarray] = []
    prev = np.asarray(start, dtype=float)
    for w in waypoints:
        w = np.asarray(w, dtype=float)
        n = max(1, int(math.ceil(float(np.linalg.norm(w - prev)) / step_m)))
        out.extend(prev + (w - prev) * (i / n) for i in range(1, n + 1))
        prev = w
    return out
