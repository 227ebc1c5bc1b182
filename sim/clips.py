"""Elastic snap-fit clip fixtures: their geometry and their catalogue.

Every clip is described in its own object frame, the paper's: x along the cable,
y the insertion direction, z the opening (actuation) axis; the origin is the
centre of the opening's throat. A clip is

- one or two compliant fingers hinged at the rear (torsion springs), converging
  towards the front to a throat narrower than the cable, with a flared lip in
  front that guides the cable into the throat;
- a pocket behind the throat, taller than the cable, into which the cable snaps
  once it has passed the throat (the fingers spring back: the force drops);
- a base below, whose front face blocks a cable that arrives too low, and a
  rigid lower lip (C type) or a second compliant finger (U type);
- a rear wall behind the pocket, which a cable pushed on after insertion hits,
  and a rigid roof from the upper finger's hinge to the rear wall, which closes
  the pocket above where the finger ends (without it, a cable pushed past the
  hinges was free to rise out of the clip behind them).

Too high, the cable passes over the clip; too low, the base blocks it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from common.errors import ConfigError

ClipKind = Literal["C", "U"]

# Collision bits shared by every environment geom (board, clips): they touch
# the cable (bit 4) and the robots (bit 2), never one another.
ENV_CONTYPE = 1
ENV_CONAFFINITY = 0

FINGER_THICKNESS_M = 0.0012
FLARE_LENGTH_Y_M = 0.004  # how far the flare reaches in front of the throat
FLARE_RISE_Z_M = 0.003  # how far the flare opens out over its length
FINGER_RANGE_RAD = 0.6  # how far a finger can open [rad]
FINGER_CLOSE_RAD = 0.02  # how far past its rest pose it can close [rad]
# The clip's back is a solid block, not a plate: a thin cable that snaps in
# whips into the pocket and can cross a thin wall within a few physics steps,
# which no moulded clip allows. 12 mm holds every cable of the catalogue, also
# with softer cable edges than the model's (``clipfix-bench physics --only rear-wall``).
REAR_WALL_THICKNESS_M = 0.012
LIP_DEPTH_M = 0.002
CLIP_FRICTION = 0.3


def _positive(name: str, value: float) -> None:
    if not (value > 0.0 and math.isfinite(value)):
        raise ConfigError(name, value, "must be finite and > 0")


@dataclass(frozen=True)
class ClipSpec:
    """Geometry and compliance of one clip type.

    Attributes:
        name: catalogue name, e.g. "C1".
        kind: "C" (one compliant upper finger, rigid lower lip) or "U" (two
            compliant fingers).
        throat_gap_m: opening at the throat [m]; narrower than the cable.
        pocket_half_height_m: half height of the pocket behind the throat [m].
        finger_length_m: hinge-to-throat distance along y [m]; the rear wall
            stands here.
        half_width_m: half the clip's extent along the cable (x) [m].
        hinge_stiffness_nm_rad: torsion spring of each finger [Nm/rad].
        opening_height_m: height of the throat centre above the board [m].
        rear_gap_m: free travel of the pocket behind the hinges, up to the rear
            wall [m].
        preload_rad: how far past its closed stop each finger's spring would
            rest [rad]: the finger sits on the stop pressed by
            ``hinge_stiffness_nm_rad * preload_rad``, so even a thin cable must
            first overcome that torque (a moulded snap-fit's fingers are
            preloaded against their root so).
        friction: sliding friction coefficient of the clip's surfaces [-].
    """

    name: str
    kind: ClipKind
    throat_gap_m: float
    pocket_half_height_m: float
    finger_length_m: float
    half_width_m: float
    hinge_stiffness_nm_rad: float
    opening_height_m: float = 0.03
    rear_gap_m: float = 0.010
    preload_rad: float = 0.0
    friction: float = CLIP_FRICTION

    def __post_init__(self) -> None:
        _positive("throat_gap_m", self.throat_gap_m)
        _positive("finger_length_m", self.finger_length_m)
        _positive("half_width_m", self.half_width_m)
        _positive("hinge_stiffness_nm_rad", self.hinge_stiffness_nm_rad)
        _positive("pocket_half_height_m", self.pocket_half_height_m)
        _positive("opening_height_m", self.opening_height_m)
        _positive("rear_gap_m", self.rear_gap_m)
        if not (math.isfinite(self.preload_rad) and 0.0 <= self.preload_rad <= 1.5):
            raise ConfigError("preload_rad", self.preload_rad, "must be within [0, 1.5] rad")
        if not (math.isfinite(self.friction) and 0.0 <= self.friction <= 2.0):
            raise ConfigError("friction", self.friction, "must be within [0, 2]")
        if self.kind not in ("C", "U"):
            raise ConfigError("kind", self.kind, "must be one of 'C', 'U'")
        if self.pocket_half_height_m <= self.throat_gap_m / 2:
            raise ConfigError(
                "pocket_half_height_m",
                self.pocket_half_height_m,
                f"must be > throat_gap_m / 2 = {self.throat_gap_m / 2}",
            )
        if self.opening_height_m <= self.pocket_half_height_m + 0.002:
            raise ConfigError(
                "opening_height_m",
                self.opening_height_m,
                f"must be > pocket_half_height_m + 2 mm = {self.pocket_half_height_m + 0.002}",
            )

    @property
    def rear_wall_y_m(self) -> float:
        """Front face of the rear wall along y [m]."""
        return self.finger_length_m + self.rear_gap_m

    @property
    def top_z_m(self) -> float:
        """Highest point of the clip above the throat centre [m]."""
        return self.pocket_half_height_m + FINGER_THICKNESS_M + 0.001


# The catalogue, fitted to the paper's protocol with the scripted trials of
# sim/trials.py (linear and exponential pushes; clipfix-experiment shows them):
# - no cable (L, M, S) snaps into a C clip under the contact MP's 6 N push:
#   the fingers are preloaded on their stops, so even the thin S cable meets
#   ~6.6 N at once, while a soft spring keeps the thick cables' peak low (M
#   12-13 N, L 14-15 N, all below the insertion's 20 N);
# - S passes U1 almost freely (its 5 mm throat is about S's diameter: the
#   paper's "radius almost the same as the clip opening");
# - sizes: C2 the largest C clip, C3 the smallest, U1 two-fingered.
# The C clips' surfaces are smooth moulded plastic (friction 0.1, as POM's):
# with 0.3 a preloaded finger wedged the thick cables against the lip.
CLIP_CATALOGUE: dict[str, ClipSpec] = {
    "C1": ClipSpec("C1", "C", 0.00375, 0.0055, 0.012, 0.006, 0.12, preload_rad=0.30, friction=0.10),
    "C2": ClipSpec("C2", "C", 0.00375, 0.0060, 0.014, 0.007, 0.14, preload_rad=0.30, friction=0.10),
    "C3": ClipSpec("C3", "C", 0.00375, 0.0055, 0.010, 0.005, 0.10, preload_rad=0.30, friction=0.10),
    "U1": ClipSpec("U1", "U", 0.005, 0.0055, 0.012, 0.006, 1.6),
}


def clip_spec(name: str) -> ClipSpec:
    """The catalogue entry ``name``, or a ConfigError listing the valid names."""
    try:
        return CLIP_CATALOGUE[name]
    except KeyError:
        raise ConfigError("clip", name, f"must be one of {sorted(CLIP_CATALOGUE)}") from None
