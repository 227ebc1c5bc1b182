"""The clip-fixing skill's pure core: the MP graph, the diagnosis of zeta, the re-sampling rule.

No bus here. The supervisor process (``services.supervisor``) feeds events
from the estimator and the arms' state, and reads which MP to run next.

The skill is a directed graph of manipulation primitives held as a table:
``TRANSITIONS[(mp, event)] -> next mp``. Every MP also exits on its time limit
and its displacement limit (``MPLimits``); those exits lead to ``retreat`` and
end the attempt, whose outcome is read from zeta.

Diagnosis (the paper's table): ``[0, 1, 0]`` success; ``[0]`` missed contact
(hand too high); ``[0, 1]`` at the limit entry blockage (too low, or the push
too weak for the clip); ``[0, 1, 0, 1]`` overforce (push too strong). The
insertion's displacement limit adds one case: a detachment that comes with the
hands already past the clip's rear wall (by more than the cable's radius plus
``PASSED_CLIP_MARGIN_M``) cannot have put the held segment into the pocket, so
it is a missed contact whatever zeta says. (On the route this happens when the
hands pass over a clip and the cable drags through the clip fixed last: a
contact and a release, but not this clip's: a true detachment comes with the
hands short of the wall.)

A detachment is also checked against the vision shape (``cable_y_at_clip``):
where the cable's centre line crosses the clip's mid-plane ``x = 0`` over the
fixed MP, the cable must lie in the pocket, past the throat by half its radius
and short of the rear wall. Vision sees x and y as designed (a fixture's δz
moves z alone), so this needs no height. Seen in front of the clip (the force
dropped, but not because the cable went in: the cable blocked at the base
after all), the attempt is a *false
detachment*, re-sampled as an entry blockage; seen behind the rear wall, the
cable went over the clip: a missed contact, as with the hands past it. The
test takes the median over the fixed MP's frames, not a single frame, so that
the vision noise does not decide. Without vision (no fresh shape) zeta decides
alone.

A pause that runs to its displacement limit (the hands went on 2 cm after the
establishment), or an insertion that ends on a limit with the hands past the
rear wall, is read by vision the same way. Near the top of a clip's opening
the contact push alone can open it: the cable snaps in during the pause, where
no detachment is watched for, and the hands run on. And a cable blocked at
the base lets the hands go past the rear wall under a strong push: the taut
segment bends round the clip's front. Seen in
the pocket, the MP leads to fixed (``SEEN_IN``) and the attempt is a success
(``in_undetected``) though zeta is ``[0, 1]``; seen behind with the hands past
the wall, the cable went over the clip: a missed contact; in front, an entry
blockage. Without vision the hands decide (past the wall at the insertion's
end: a miss; the pause: a blockage).

Re-sampling (Algorithm 1's ``SampleParam``): the hand height ``x_h^z`` and
``F_push`` are drawn from uniform ranges with a seeded generator; after each
failed attempt the ranges move by the anomaly:

- missed contact: the opening is below the height tried: the height range's
  top moves to ``h - step``; if that leaves less than ``min_width`` the range
  is shifted down by ``shift``;
- entry blockage: the force record tells which was at fault. The height was
  too low if the push was strong enough to open the clip (``F_push >=
  strong_push_n``, above the resistance the clips put up before a cable snaps
  in: ``clipfix-bench physics --only snap-forces``), or if the
  cable loaded the hands vertically as well (``|f_z / f_c| >=
  base_vertical_ratio`` at the end of the insertion: the base's edge holding
  the cable low loads the hands vertically, a push merely too weak does not;
  a cable lower still meets the base's vertical face and loads them no more
  than a weak push, hence the first test). Then the height range's bottom
  moves to ``h + step`` (shifted up like a miss shifts down); otherwise the
  force range's bottom moves to ``F + step_f``, clipped to ``F_max``. (The
  hands' travel tells nothing: the bowed cable lets them travel either way.)
  But a blockage with no room left between it and a height that already
  missed (``h + step + min_width > h_miss - step``) was a stop from above, on
  the far end of a finger: the range moves below the blockage instead;
- overforce: the force range's top moves to ``F - step_f``;
- false detachment: as an entry blockage (the cable stayed in front of the clip).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum

import numpy as np

from common.errors import ConfigError
from common.wire.vocabulary import MP, Outcome, Seen  # the skill's words; importable from here as well

PASSED_CLIP_MARGIN_M = 0.005
# The cable is in the pocket when its centre is past the throat by this share of
# its radius (the sim's ground truth tests the same along y) [-].
POCKET_ENTRY_FRACTION = 0.5


def passed_clip(hands_y_m: float, rear_wall_y_m: float, cable_radius_m: float) -> bool:
    """Were the hands (object-frame y) past the clip's rear wall, so the cable cannot be in it?"""
    return hands_y_m > rear_wall_y_m + cable_radius_m + PASSED_CLIP_MARGIN_M


def cable_y_at_clip(points_obj: np.ndarray) -> float | None:
    """Where the cable's centre line crosses the clip's mid-plane x = 0: its y there [m].

    Args:
        points_obj: (N, 3) the cable's ordered points in the clip's object frame
            (x along the cable, y the insertion axis, origin at the throat).

    Returns the crossing nearest the throat (in y and z) when the line crosses
    more than once, None when it does not cross or the points are not finite.
    """
    p = np.asarray(points_obj, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2 or not np.isfinite(p).all():
        return None
    x = p[:, 0]
    i = np.flatnonzero((x[:-1] <= 0.0) != (x[1:] <= 0.0))
    if not i.size:
        return None
    w = (-x[i] / (x[i + 1] - x[i]))[:, None]
    cross = p[i] + w * (p[i + 1] - p[i])
    best = int(np.argmin(np.hypot(cross[:, 1], cross[:, 2])))
    return float(cross[best, 1])


def where_seen(y_m: float, rear_wall_y_m: float, cable_radius_m: float) -> Seen:
    """Where a cable crossing the clip's mid-plane at ``y_m`` lies: the pocket is past
    the throat by half the cable's radius and short of the rear wall."""
    if y_m <= POCKET_ENTRY_FRACTION * cable_radius_m:
        return Seen.FRONT
    return Seen.POCKET if y_m < rear_wall_y_m else Seen.BEHIND


class Event(StrEnum):
    ARRIVED = "arrived"  # the hands reached the MP's target
    STRETCHED = "stretched"  # the stretch has been held long enough
    ESTABLISHED = "established"  # estimator: zeta [0, 1]
    STILL = "still"  # hands' speed ~0
    DETACHED = "detached"  # estimator: zeta [0, 1, 0]
    REESTABLISHED = "reestablished"  # estimator: zeta [0, 1, 0, 1]
    SETTLED = "settled"  # the fixed MP has held long enough, the cable in the pocket
    OVERRULED = "overruled"  # the fixed MP: the hands past the clip or vision say it is not in
    SEEN_IN = "seen_in"  # pause or insertion at a limit, no detachment: vision sees the cable in the pocket
    TIME_LIMIT = "time_limit"
    DISPLACEMENT_LIMIT = "displacement_limit"


# The skill's graph. Limits of any MP lead to RETREAT (the attempt ends there).
TRANSITIONS: dict[tuple[MP, Event], MP] = {
    (MP.APPROACH, Event.ARRIVED): MP.STRETCH,
    (MP.STRETCH, Event.STRETCHED): MP.CONTACT,
    (MP.CONTACT, Event.ESTABLISHED): MP.PAUSE,
    (MP.PAUSE, Event.STILL): MP.INSERTION,
    (MP.PAUSE, Event.SEEN_IN): MP.FIXED,
    (MP.INSERTION, Event.DETACHED): MP.FIXED,
    (MP.INSERTION, Event.SEEN_IN): MP.FIXED,
    (MP.INSERTION, Event.REESTABLISHED): MP.RETREAT,
    (MP.FIXED, Event.SETTLED): MP.DONE,
    (MP.FIXED, Event.OVERRULED): MP.RETREAT,
    (MP.RETREAT, Event.ARRIVED): MP.DONE,
}
LIMIT_EVENTS = (Event.TIME_LIMIT, Event.DISPLACEMENT_LIMIT)


@dataclass(frozen=True)
class MPLimits:
    """Time [s] and hand displacement [m] after which an MP gives up."""

    time_s: float
    displacement_m: float


DEFAULT_LIMITS: dict[MP, MPLimits] = {
    MP.APPROACH: MPLimits(5.0, 0.5),
    MP.STRETCH: MPLimits(1.0, 0.02),
    # Past the clip (rear wall at +10-14 mm, the hands start 20 mm in front): the cable went over.
    MP.CONTACT: MPLimits(3.0, 0.05),
    MP.PAUSE: MPLimits(2.0, 0.02),
    MP.INSERTION: MPLimits(4.0, 0.06),
    MP.FIXED: MPLimits(1.0, 0.02),
    MP.RETREAT: MPLimits(5.0, 0.5),
}


def next_mp(mp: MP, event: Event) -> MP | None:
    """The MP after ``event`` in ``mp``; None if the event does not move the skill."""
    if event in LIMIT_EVENTS and mp not in (MP.RETREAT, MP.DONE):
        return MP.RETREAT
    return TRANSITIONS.get((mp, event))


def limit_event(mp: MP, elapsed_s: float, displacement_m: float, limits: dict[MP, MPLimits]) -> Event | None:
    """The limit ``mp`` has hit, if any."""
    lim = limits.get(mp)
    if lim is None:
        return None
    if elapsed_s > lim.time_s:
        return Event.TIME_LIMIT
    if displacement_m > lim.displacement_m:
        return Event.DISPLACEMENT_LIMIT
    return None


def diagnose(zeta: tuple[int, ...]) -> Outcome:
    """The paper's reading of an attempt's contact-state sequence."""
    return {
        (0, 1, 0): Outcome.SUCCESS,
        (0,): Outcome.MISSED_CONTACT,
        (0, 1): Outcome.ENTRY_BLOCKAGE,
        (0, 1, 0, 1): Outcome.OVERFORCE,
    }.get(tuple(zeta), Outcome.UNEXPECTED)


@dataclass(frozen=True)
class Ranges:
    """Uniform sampling ranges of one fixture's parameters."""

    h_lo_m: float
    h_hi_m: float
    F_lo_n: float
    F_hi_n: float
    h_miss_m: float = math.inf  # the lowest height that missed so far: the opening is below it

    def __post_init__(self) -> None:
        for name in ("h_lo_m", "h_hi_m", "F_lo_n", "F_hi_n"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(name, getattr(self, name), "must be finite")
        if self.h_lo_m > self.h_hi_m:
            raise ConfigError("h_lo_m", self.h_lo_m, f"must be <= h_hi_m = {self.h_hi_m}")
        if not 0.0 < self.F_lo_n <= self.F_hi_n:
            raise ConfigError("F_lo_n", self.F_lo_n, f"must be within (0, F_hi_n = {self.F_hi_n}]")


@dataclass(frozen=True)
class ResampleRule:
    """How far the ranges move after each kind of failure."""

    step_m: float = 0.002
    shift_m: float = 0.004
    min_width_m: float = 0.002
    step_f_n: float = 2.0
    F_max_n: float = 30.0
    base_vertical_ratio: float = 0.011
    strong_push_n: float = 15.0

    def __post_init__(self) -> None:
        for name in (
            "step_m", "shift_m", "min_width_m", "step_f_n", "F_max_n", "base_vertical_ratio", "strong_push_n"
        ):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(name, v, "must be finite and > 0")


@dataclass(frozen=True)
class Attempt:
    """One clip-fixing attempt as the supervisor saw it."""

    height_m: float
    F_push_n: float
    zeta: tuple[int, ...]
    insertion_travel_m: float = 0.0  # hands' travel along y during the insertion MP
    vertical_ratio: float = 0.0  # |f_z / f_c| of the arms' estimate at the end of the insertion
    passed_clip: bool = False  # over the clip: the hands past its rear wall (vision, if asked, agrees)
    vision_y_m: float | None = None  # median cable y at the clip's mid-plane over the fixed MP
    seen: Seen | None = None  # where vision saw the cable at that y; None: no vision
    in_undetected: bool = False  # an MP at its limit, no detachment, the cable seen in the pocket

    @property
    def outcome(self) -> Outcome:
        """The diagnosis of zeta, checked: a detachment with the hands past the clip or
        the cable seen behind it is a miss, one with the cable seen in front of the
        clip a false detachment; an establishment after which the clip took the
        cable unseen by the estimator (seen in the pocket) is a success."""
        if self.passed_clip:
            return Outcome.MISSED_CONTACT
        o = diagnose(self.zeta)
        if self.in_undetected and o == Outcome.ENTRY_BLOCKAGE and self.seen == Seen.POCKET:
            return Outcome.SUCCESS
        if o == Outcome.SUCCESS and self.seen == Seen.BEHIND:
            return Outcome.MISSED_CONTACT
        if o == Outcome.SUCCESS and self.seen == Seen.FRONT:
            return Outcome.FALSE_DETACHMENT
        return o


def sample(r: Ranges, rng: np.random.Generator) -> tuple[float, float]:
    """(height, F_push) drawn uniformly from the ranges."""
    return float(rng.uniform(r.h_lo_m, r.h_hi_m)), float(rng.uniform(r.F_lo_n, r.F_hi_n))


def update(r: Ranges, a: Attempt, rule: ResampleRule) -> Ranges:
    """The ranges for the next attempt after ``a`` (unchanged after a success)."""
    o = a.outcome
    if o == Outcome.MISSED_CONTACT:
        hi = a.height_m - rule.step_m
        lo = min(r.h_lo_m, hi - rule.min_width_m)
        if hi - r.h_lo_m < rule.min_width_m:
            lo = hi - rule.shift_m
        return replace(r, h_lo_m=lo, h_hi_m=hi, h_miss_m=min(r.h_miss_m, a.height_m))
    if o in (Outcome.ENTRY_BLOCKAGE, Outcome.FALSE_DETACHMENT):  # the cable stayed in front
        if a.F_push_n >= rule.strong_push_n or abs(a.vertical_ratio) >= rule.base_vertical_ratio:
            lo = a.height_m + rule.step_m
            if lo + rule.min_width_m > r.h_miss_m - rule.step_m:
                # No room between this blockage and a height that missed: the
                # cable was stopped from above (the far end of a finger), the
                # opening is below.
                hi = a.height_m - rule.step_m
                return replace(r, h_lo_m=hi - rule.shift_m, h_hi_m=hi)
            hi = max(r.h_hi_m, lo + rule.min_width_m)
            if r.h_hi_m - lo < rule.min_width_m:
                hi = lo + rule.shift_m
            return replace(r, h_lo_m=lo, h_hi_m=hi)
        f_lo = min(a.F_push_n + rule.step_f_n, rule.F_max_n)
        return replace(r, F_lo_n=f_lo, F_hi_n=max(r.F_hi_n, f_lo))
    if o == Outcome.OVERFORCE:
        f_hi = max(a.F_push_n - rule.step_f_n, r.F_lo_n)
        return replace(r, F_hi_n=f_hi)
    return r
