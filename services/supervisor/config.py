"""The supervisor's timing, limits and tolerances: one frozen, validated dataclass."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from common.errors import ConfigError
from services.core.supervisor import DEFAULT_LIMITS, MP, Ranges

_CONTACT, _PAUSE, _INSERTION = (
    DEFAULT_LIMITS[MP.CONTACT],
    DEFAULT_LIMITS[MP.PAUSE],
    DEFAULT_LIMITS[MP.INSERTION],
)
# Counts, not durations or lengths: whole numbers of at least one.
_COUNTS = ("force_record_samples", "truth_inbox_depth", "vision_min_frames", "shapes_kept", "preload_polls")


@dataclass(frozen=True)
class SupervisorConfig:
    """How long the supervisor waits, how far the hands may go, what counts as arrived.

    Times are of sim time [s] unless said otherwise; lengths in [m], forces in
    [N]. Every field must be finite and > 0 (``max_restarts`` >= 0); the counts
    are whole numbers.
    """

    start_timeout_s: float = 60.0  # for the cell's tokens and first states
    approach_settle_s: float = 0.4
    stretch_s: float = 0.3
    contact_time_limit_s: float = _CONTACT.time_s
    contact_travel_limit_m: float = _CONTACT.displacement_m
    pause_min_s: float = 0.3
    pause_max_s: float = _PAUSE.time_s
    pause_travel_limit_m: float = _PAUSE.displacement_m
    insertion_travel_limit_m: float = _INSERTION.displacement_m
    still_m_s: float = 0.002  # the hands are still below this speed [m/s]
    settled_for_s: float = 0.1  # baseline: the contact MP ends once the hands were still this long
    insertion_extra_s: float = 0.5  # the insertion's wait past its push ramp
    fixed_s: float = 0.3
    retreat_timeout_s: float = 10.0
    # Hands behind the clip rise this much before backing out: the clips stand
    # 8-9 mm above their throat, which may sit 10 mm above its design height.
    lift_m: float = 0.025
    lift_timeout_s: float = 3.0  # 25 mm at the retreat's 50 mm/s takes 0.5 s
    arrived_m: float = 0.004
    half_span_min_m: float = 0.04  # what the stretched segment may measure, half of it
    half_span_max_m: float = 0.09
    # The loop's wait between checks of its conditions [s of wall time; in lock-step, of sim time].
    poll_s: float = 0.002
    force_record_samples: int = 100  # polls (poll_s each) at the end of the insertion: its last ~0.2 s
    truth_inbox_depth: int = 1000  # truth windows held between the loop's reads (10 s at the sim's 100 Hz)
    track_speed_m_s: float = 0.05  # shape tracking: hand speed along its path
    track_period_s: float = 0.02  # shape tracking: one set-point every 20 ms of sim time
    track_arrive_s: float = 2.0  # wait at most this long for a hand to reach its last set-point
    cable_settle_s: float = 0.5  # after the master's travel, before reading the shape
    grip_s: float = 0.1  # gripper closing/opening time
    shape_max_age_s: float = 0.5
    shape_wait_s: float = 5.0  # tracking waits this long for a recent shape
    # The detachment's check by vision: frames observed from vision_settle_s after the
    # switch to "fixed" (the cable has come to rest), at least vision_min_frames of
    # them (30 Hz), waited for at most vision_wait_s past the fixed MP.
    vision_settle_s: float = 0.1
    vision_min_frames: int = 4
    vision_wait_s: float = 0.5
    shapes_kept: int = 64  # vision frames the link holds (2 s at 30 Hz)
    force_touch_n: float = 1.0  # truth: the cable touched a clip harder than this
    # Each arm's preload along y before the push: averaged over this many polls
    # (poll_s apart: ~40 ms, the arms' 0.15 N noise down to ~0.03 N), bounded.
    preload_polls: int = 20
    preload_max_s: float = 0.1  # of sim time, should the polls come slower
    preload_max_n: float = 4.0
    max_restarts: int = 3  # sim restarts one fixture may see before the route stops

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "max_restarts":
                if not (isinstance(v, int) and v >= 0):
                    raise ConfigError(f.name, v, "must be a whole number >= 0")
            elif f.name in _COUNTS:
                if not (isinstance(v, int) and v >= 1):
                    raise ConfigError(f.name, v, "must be a whole number >= 1")
            elif not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise ConfigError(f.name, v, "must be finite and > 0")
        if self.half_span_min_m > self.half_span_max_m:
            raise ConfigError(
                "half_span_min_m",
                self.half_span_min_m,
                f"must be <= half_span_max_m = {self.half_span_max_m}",
            )


DEFAULT_CONFIG = SupervisorConfig()
# The first iteration's sampling ranges of the hand height and F_push.
DEFAULT_RANGES = Ranges(h_lo_m=-0.002, h_hi_m=0.002, F_lo_n=15.0, F_hi_n=20.0)
