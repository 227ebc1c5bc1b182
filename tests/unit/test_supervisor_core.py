"""The clip-fixing skill's MP graph and re-sampling rule, driven by scripted events."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from common.errors import ConfigError
from services.core.supervisor import (
    DEFAULT_LIMITS,
    MP,
    Attempt,
    Event,
    Outcome,
    Ranges,
    ResampleRule,
    Seen,
    cable_y_at_clip,
    diagnose,
    limit_event,
    next_mp,
    passed_clip,
    sample,
    update,
    where_seen,
)

RULE = ResampleRule()
START = Ranges(h_lo_m=-0.002, h_hi_m=0.002, F_lo_n=15.0, F_hi_n=20.0)
MAX_ITERATIONS = 12
MEAN_ITERATIONS_BOUND = 4.0  # the "within 4 iterations per fixture on average"


def walk(events: list[Event]) -> list[MP]:
    mp, path = MP.APPROACH, [MP.APPROACH]
    for e in events:
        nxt = next_mp(mp, e)
        if nxt is not None:
            mp = nxt
            path.append(mp)
    return path


def test_the_ideal_event_sequence_walks_approach_stretch_contact_pause_insertion_fixed_done() -> None:
    path = walk(
        [Event.ARRIVED, Event.STRETCHED, Event.ESTABLISHED, Event.STILL, Event.DETACHED, Event.SETTLED]
    )
    assert path == [MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.PAUSE, MP.INSERTION, MP.FIXED, MP.DONE]


def test_a_detachment_the_checks_overrule_walks_on_to_the_retreat() -> None:
    path = walk(
        [Event.ARRIVED, Event.STRETCHED, Event.ESTABLISHED, Event.STILL, Event.DETACHED, Event.OVERRULED]
    )
    assert path == [MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.PAUSE, MP.INSERTION, MP.FIXED, MP.RETREAT]
    assert next_mp(MP.RETREAT, Event.ARRIVED) is MP.DONE


def test_every_mp_but_retreat_exits_to_retreat_on_its_time_or_displacement_limit() -> None:
    for mp in (MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.PAUSE, MP.INSERTION, MP.FIXED):
        assert next_mp(mp, Event.TIME_LIMIT) is MP.RETREAT
        assert next_mp(mp, Event.DISPLACEMENT_LIMIT) is MP.RETREAT
    assert next_mp(MP.RETREAT, Event.ARRIVED) is MP.DONE


def test_events_that_do_not_belong_to_an_mp_do_not_move_the_skill() -> None:
    assert next_mp(MP.CONTACT, Event.DETACHED) is None
    assert next_mp(MP.PAUSE, Event.ESTABLISHED) is None
    assert walk([Event.STILL, Event.DETACHED]) == [MP.APPROACH]


def test_a_reestablishment_during_insertion_ends_the_attempt_as_overforce() -> None:
    path = walk([Event.ARRIVED, Event.STRETCHED, Event.ESTABLISHED, Event.STILL, Event.REESTABLISHED])
    assert path[-1] is MP.RETREAT


def test_the_limits_fire_on_time_then_on_displacement() -> None:
    lim = DEFAULT_LIMITS[MP.CONTACT]
    assert limit_event(MP.CONTACT, lim.time_s / 2, lim.displacement_m / 2, DEFAULT_LIMITS) is None
    assert limit_event(MP.CONTACT, lim.time_s + 0.001, 0.0, DEFAULT_LIMITS) is Event.TIME_LIMIT
    assert limit_event(MP.CONTACT, 0.0, lim.displacement_m + 1e-4, DEFAULT_LIMITS) is Event.DISPLACEMENT_LIMIT


@pytest.mark.parametrize(
    ("zeta", "outcome"),
    [
        ((0, 1, 0), Outcome.SUCCESS),
        ((0,), Outcome.MISSED_CONTACT),
        ((0, 1), Outcome.ENTRY_BLOCKAGE),
        ((0, 1, 0, 1), Outcome.OVERFORCE),
        ((0, 1, 0, 1, 0), Outcome.UNEXPECTED),
    ],
)
def test_zeta_is_diagnosed_as_in_the_papers_table(zeta: tuple[int, ...], outcome: Outcome) -> None:
    assert diagnose(zeta) is outcome


def test_a_missed_contact_moves_the_height_range_below_the_height_tried() -> None:
    r = update(START, Attempt(0.001, 18.0, (0,)), RULE)
    assert r.h_hi_m == pytest.approx(0.001 - RULE.step_m)
    assert r.h_hi_m - r.h_lo_m >= RULE.min_width_m - 1e-12


def test_a_blockage_that_loaded_the_hands_vertically_raises_the_height_otherwise_the_force() -> None:
    base = update(START, Attempt(-0.001, 12.0, (0, 1), vertical_ratio=-0.03), RULE)
    assert base.h_lo_m == pytest.approx(-0.001 + RULE.step_m) and base.F_lo_n == START.F_lo_n
    also_base = update(START, Attempt(-0.001, 12.0, (0, 1), vertical_ratio=+0.04), RULE)
    assert also_base.h_lo_m == pytest.approx(-0.001 + RULE.step_m)
    weak = update(START, Attempt(0.0, 12.0, (0, 1), vertical_ratio=0.005), RULE)
    assert weak.F_lo_n == pytest.approx(12.0 + RULE.step_f_n) and weak.h_lo_m == START.h_lo_m


def test_a_blockage_under_a_push_strong_enough_for_any_clip_raises_the_height() -> None:
    r = update(START, Attempt(0.0, RULE.strong_push_n, (0, 1), vertical_ratio=0.004), RULE)
    assert r.h_lo_m == pytest.approx(RULE.step_m) and r.F_lo_n == START.F_lo_n


def test_an_overforce_lowers_the_force_range_and_a_success_changes_nothing() -> None:
    assert update(START, Attempt(0.0, 19.0, (0, 1, 0, 1)), RULE).F_hi_n == pytest.approx(19.0 - RULE.step_f_n)
    assert update(START, Attempt(0.0, 19.0, (0, 1, 0)), RULE) == START


def test_equal_seeds_draw_equal_parameters_within_the_ranges() -> None:
    a = [sample(START, np.random.default_rng(3)) for _ in range(2)]
    assert a[0] == a[1]
    h, f = sample(START, np.random.default_rng(4))
    assert START.h_lo_m <= h <= START.h_hi_m and START.F_lo_n <= f <= START.F_hi_n


def test_bad_ranges_and_rules_are_refused_naming_the_value() -> None:
    with pytest.raises(ConfigError, match="h_lo_m"):
        Ranges(0.01, 0.0, 10.0, 20.0)
    with pytest.raises(ConfigError, match="F_lo_n"):
        Ranges(0.0, 0.01, 0.0, 20.0)
    with pytest.raises(ConfigError, match="step_m"):
        ResampleRule(step_m=-1.0)


def scripted_clip(dz_m: float, h_m: float, f_n: float) -> Attempt:
    """A clip like the catalogue's: inserts for a height within [dz - 2, dz + 5] mm
    and a push above its 10 N snap force; higher the cable passes over, lower the
    base blocks it."""
    rel = h_m - dz_m
    if rel > 0.006:
        return Attempt(h_m, f_n, (0,))
    if rel < -0.006:  # far below: the base's vertical face, no vertical load
        return Attempt(h_m, f_n, (0, 1), vertical_ratio=0.004)
    if rel < -0.002:
        return Attempt(h_m, f_n, (0, 1), vertical_ratio=-0.03)
    if f_n < 10.0:
        return Attempt(h_m, f_n, (0, 1), vertical_ratio=0.005)
    return Attempt(h_m, f_n, (0, 1, 0))


def iterations_to_fix(clip: Callable[[float, float, float], Attempt], seed: int) -> list[int]:
    """Iterations the rule needs against ``clip`` at every offset in ±10 mm (fails if any runs out)."""
    rng = np.random.default_rng(seed)
    counts = []
    for dz in np.linspace(-0.010, 0.010, 21):
        r = START
        for it in range(1, MAX_ITERATIONS + 1):
            h, f = sample(r, rng)
            a = clip(float(dz), h, f)
            if a.outcome is Outcome.SUCCESS:
                counts.append(it)
                break
            r = update(r, a, RULE)
        else:
            pytest.fail(f"dz={dz * 1e3:+.0f} mm not found in {MAX_ITERATIONS} iterations")
    return counts


def test_the_rule_finds_every_offset_within_ten_millimetres_within_4_iterations_on_average() -> None:
    counts = iterations_to_fix(scripted_clip, seed=7)
    assert np.mean(counts) <= MEAN_ITERATIONS_BOUND, counts


def test_a_detachment_with_the_hands_past_the_clip_is_a_missed_contact() -> None:
    wall, r = 0.012, 0.004
    assert not passed_clip(wall + r, wall, r)  # pressing the wall: still the clip's business
    assert passed_clip(wall + r + 0.0271, wall, r)  # 27 mm past, as measured on the route
    a = Attempt(0.0, 18.0, (0, 1, 0), passed_clip=True)
    assert a.outcome is Outcome.MISSED_CONTACT
    assert update(START, a, RULE).h_hi_m < START.h_hi_m  # and the height goes down, as after a miss


def cable(y_m: float, *, z_m: float = 0.0, n: int = 9, spacing_m: float = 0.015) -> np.ndarray:
    """A straight cable along the clip's x axis at (y, z), points spaced as the scene's 32 segments."""
    x = (np.arange(n) - (n - 1) / 2 + 0.3) * spacing_m  # no point on x = 0 itself
    return np.column_stack([x, np.full(n, y_m), np.full(n, z_m)])


def test_the_cable_is_read_where_it_crosses_the_clips_mid_plane() -> None:
    assert cable_y_at_clip(cable(0.009)) == pytest.approx(0.009)
    assert cable_y_at_clip(cable(-0.004)[::-1]) == pytest.approx(-0.004)  # either direction
    # A tilted segment: the line's y at x = 0, not a point's.
    tilted = np.array([[-0.01, -0.002, 0.0], [0.02, 0.004, 0.0]])
    assert cable_y_at_clip(tilted) == pytest.approx(0.0)
    # Two crossings (the free tail loops back far behind): the one at the throat.
    loop = np.vstack([cable(0.008), cable(0.20)[::-1]])
    assert cable_y_at_clip(loop) == pytest.approx(0.008)
    assert cable_y_at_clip(cable(0.008) + [0.2, 0.0, 0.0]) is None  # the cable is beside the clip
    assert cable_y_at_clip(np.array([[np.nan, 0.0, 0.0], [0.01, 0.0, 0.0]])) is None
    assert cable_y_at_clip(np.zeros((1, 3))) is None
    assert cable_y_at_clip(np.zeros((4, 2))) is None


def test_the_pocket_lies_past_the_throat_by_half_a_radius_and_short_of_the_rear_wall() -> None:
    wall, r = 0.022, 0.004
    # Medians measured on recorded routes: +7.2..+13.7 mm in the pocket, -3.1..-6.0 mm in front.
    for y in (0.0072, 0.0137, 0.0021):
        assert where_seen(y, wall, r) is Seen.POCKET
    for y in (-0.0031, -0.006, 0.0019, 0.0):
        assert where_seen(y, wall, r) is Seen.FRONT
    for y in (wall, 0.030):
        assert where_seen(y, wall, r) is Seen.BEHIND


def test_vision_overrules_a_detachment_with_the_cable_in_front_or_behind_the_clip() -> None:
    seen = Attempt(0.0, 18.0, (0, 1, 0), vision_y_m=0.009, seen=Seen.POCKET)
    blind = Attempt(0.0, 18.0, (0, 1, 0))  # no vision: zeta alone
    front = Attempt(0.0, 18.0, (0, 1, 0), vision_y_m=-0.004, seen=Seen.FRONT)
    behind = Attempt(0.004, 18.0, (0, 1, 0), vision_y_m=0.026, seen=Seen.BEHIND)
    assert seen.outcome is Outcome.SUCCESS and blind.outcome is Outcome.SUCCESS
    # In front: a false detachment, re-sampled as the blockage it was (F_push >= strong_push:
    # the height was at fault).
    assert front.outcome is Outcome.FALSE_DETACHMENT
    assert update(START, front, RULE) == update(START, Attempt(0.0, 18.0, (0, 1)), RULE) != START
    # Behind: the cable went over the clip, a miss: the height goes down.
    assert behind.outcome is Outcome.MISSED_CONTACT
    assert update(START, behind, RULE).h_hi_m == pytest.approx(0.004 - RULE.step_m)
    # Vision judges only a detachment: a blockage stays a blockage whatever it saw.
    assert Attempt(0.0, 18.0, (0, 1), seen=Seen.FRONT).outcome is Outcome.ENTRY_BLOCKAGE
    # A detachment past the clip is a miss before vision is asked.
    assert Attempt(0.0, 18.0, (0, 1, 0), passed_clip=True, seen=Seen.FRONT).outcome is Outcome.MISSED_CONTACT


def test_an_mp_that_ran_on_with_the_cable_seen_in_the_pocket_leads_to_fixed_and_succeeds() -> None:
    path = walk([Event.ARRIVED, Event.STRETCHED, Event.ESTABLISHED, Event.SEEN_IN, Event.SETTLED])
    assert path == [MP.APPROACH, MP.STRETCH, MP.CONTACT, MP.PAUSE, MP.FIXED, MP.DONE]
    assert next_mp(MP.INSERTION, Event.SEEN_IN) is MP.FIXED
    taken = Attempt(0.004, 16.0, (0, 1), vision_y_m=0.016, seen=Seen.POCKET, in_undetected=True)
    assert taken.outcome is Outcome.SUCCESS
    assert update(START, taken, RULE) == START
    # Only an MP that ran on, and only with the cable seen in the pocket, turns [0, 1] into a success.
    assert Attempt(0.004, 16.0, (0, 1), seen=Seen.POCKET).outcome is Outcome.ENTRY_BLOCKAGE
    front = Attempt(0.004, 16.0, (0, 1), seen=Seen.FRONT, in_undetected=True)
    assert front.outcome is Outcome.ENTRY_BLOCKAGE
    assert Attempt(0.004, 16.0, (0, 1), in_undetected=True).outcome is Outcome.ENTRY_BLOCKAGE  # no vision
    # Seen behind, with the hands past the clip: over it, a miss.
    over = Attempt(0.009, 16.0, (0, 1), seen=Seen.BEHIND, passed_clip=True)
    assert over.outcome is Outcome.MISSED_CONTACT
    assert update(START, over, RULE).h_hi_m == pytest.approx(0.009 - RULE.step_m)


def scripted_u_clip(dz_m: float, h_m: float, f_n: float) -> Attempt:
    """A U clip as measured on the route: its far finger stops a cable 4-6 mm too high."""
    rel = h_m - dz_m
    if rel > 0.006:
        return Attempt(h_m, f_n, (0,))
    if rel > 0.004:
        return Attempt(h_m, f_n, (0, 1), vertical_ratio=0.012)
    if rel < -0.002:
        return Attempt(h_m, f_n, (0, 1), vertical_ratio=-0.03)
    return Attempt(h_m, f_n, (0, 1, 0))


def test_a_blockage_just_below_a_miss_sends_the_search_below_the_blockage() -> None:
    r = update(START, Attempt(0.003, 18.0, (0,)), RULE)  # missed at +3 mm
    r = update(r, Attempt(0.0015, 18.0, (0, 1), vertical_ratio=0.012), RULE)  # blocked at +1.5 mm
    assert r.h_hi_m == pytest.approx(0.0015 - RULE.step_m) and r.h_lo_m < r.h_hi_m


def test_the_rule_finds_a_u_clip_at_every_offset_despite_its_far_finger() -> None:
    counts = iterations_to_fix(scripted_u_clip, seed=11)
    assert np.mean(counts) <= MEAN_ITERATIONS_BOUND, counts
