"""The detection scoring rules on hand-made event lists: early, late, missing, extra and double events."""

from __future__ import annotations

import pytest

from services.core.scoring import LENIENT_LATE_S, REESTABLISH_WINDOW_S, Truth, describe, lenient, strict

# A snap: the force peaks at 1.000 s, the cable enters the pocket at 1.040 s and
# meets the rear wall at 1.050 s. The group delay is 30 ms.
TRUTH = Truth(force_peak_s=1.000, pocket_s=1.040, rear_wall_s=1.050)
GD = 0.030


def test_a_detachment_after_the_peak_and_a_reestablishment_after_the_wall_succeed() -> None:
    v = strict([(1.045, 0), (1.120, 1)], TRUTH, GD)
    assert v.success and v.reason == "" and v.false_events == 0
    assert v.delay_ms == pytest.approx(45.0)
    assert v.reestablish_delay_ms == pytest.approx(70.0)


def test_a_detachment_before_the_true_peak_is_too_early() -> None:
    v = strict([(0.950, 0), (1.120, 1)], TRUTH, GD)
    assert not v.success and "before the true force peak" in v.reason


def test_a_detachment_well_after_the_wall_contact_plus_the_group_delay_is_too_late() -> None:
    v = strict([(1.050 + GD + 0.020, 0), (1.150, 1)], TRUTH, GD)
    assert not v.success and "after the rear-wall contact" in v.reason


def test_a_missing_detachment_or_reestablishment_fails() -> None:
    assert strict([], TRUTH, GD).reason == "no detachment"
    v = strict([(1.045, 0)], TRUTH, GD)
    assert not v.success and v.reason == "no re-establishment"


def test_a_reestablishment_beyond_the_window_fails() -> None:
    v = strict([(1.045, 0), (1.050 + REESTABLISH_WINDOW_S + 0.030, 1)], TRUTH, GD)
    assert not v.success and "later than the window" in v.reason


def test_an_event_before_between_or_after_the_pair_fails_and_counts_as_false() -> None:
    before = strict([(0.500, 1), (1.045, 0), (1.120, 1)], TRUTH, GD)
    assert not before.success and before.false_events == 1
    after = strict([(1.045, 0), (1.120, 1), (2.000, 0)], TRUTH, GD)
    assert not after.success and after.false_events == 1 and "after the re-establishment" in after.reason


def test_a_double_detachment_is_an_event_between_the_pair() -> None:
    v = strict([(1.045, 0), (1.060, 0), (1.120, 1)], TRUTH, GD)
    assert not v.success and "between" in v.reason and v.false_events == 1


def test_no_snap_fails_every_detector_alike() -> None:
    none = Truth(None, None, None)
    assert strict([(1.045, 0), (1.120, 1)], none, GD).reason == "the cable did not snap in"
    assert not lenient([(1.045, 0)], none).success


def test_the_lenient_rule_takes_the_first_detachment_up_to_its_late_limit_and_ignores_the_rest() -> None:
    assert lenient([(1.045, 0), (1.120, 1), (2.0, 0)], TRUTH).success
    assert lenient([(1.040 + LENIENT_LATE_S - 0.010, 0)], TRUTH).success
    assert not lenient([(1.040 + LENIENT_LATE_S + 0.010, 0)], TRUTH).success
    assert not lenient([(0.990, 0)], TRUTH).success


def test_the_rules_print_their_numbers() -> None:
    words = describe(GD)
    assert "30.0 ms" in words["strict"] and "150 ms" in words["strict"] and "50 ms" in words["lenient"]


def test_a_negative_group_delay_is_refused() -> None:
    with pytest.raises(ValueError, match="group_delay_s"):
        strict([], TRUTH, -1.0)


def test_a_graze_of_the_rear_wall_is_not_its_contact_a_lasting_touch_is() -> None:
    import numpy as np

    from services.tools.experiment.trials import REAR_CONTACT_HOLD_S, truth_of
    from sim.trials import TrialRecord

    n = 300
    t = np.arange(n) * 0.001
    force = np.zeros(n)
    force[40] = 9.0  # the peak before the snap
    pocket = np.zeros(n, bool)
    pocket[50:] = True
    wall = np.zeros(n, bool)
    wall[55:60] = True  # a 5 ms graze as it snaps in
    wall[120:] = True  # then for good
    r = TrialRecord(
        t, np.full(n, 3), force, force, force, wall, wall, pocket, wall, force, force, np.full(n, 4)
    )
    truth = truth_of(r)
    assert (truth.force_peak_s, truth.pocket_s) == pytest.approx((0.040, 0.050))
    assert truth.rear_wall_s == pytest.approx(0.120)
    assert REAR_CONTACT_HOLD_S > 0.005


def test_without_a_lasting_wall_contact_the_detachment_alone_is_expected() -> None:
    loose = Truth(force_peak_s=1.000, pocket_s=1.040, rear_wall_s=None)
    assert strict([(1.045, 0)], loose, GD).success
    assert not strict([(1.045, 0), (1.500, 1)], loose, GD).success
    assert not strict([(1.040 + GD + 0.010, 0)], loose, GD).success
    assert not strict([(0.990, 0)], loose, GD).success
    assert strict([], loose, GD).reason == "no detachment"
