"""The four outcomes of pushing a cable at a clip, from the physics and from the arms' estimate.

Each clip of the catalogue sits on its own fixture (δz = 0) and is pushed with
the paper's MPs (contact at 6 N, insertion rising to 20 N). Assertions read the
ground truth *and* ``O_F_ext_hat_K``, the wrench the arms estimate from their
joint torques, which is all an estimator will ever see.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

from common.primitives import SkillParams
from sim.trials import CATALOGUE_BOARD, CATALOGUE_FIXTURES, TrialRecord, TrialSpec, run_trial

F_CONTACT_N = 6.0
F_PUSH_N = 20.0
# Heights relative to the clip's throat [m].
AT_OPENING_M = 0.0
TOO_LOW_M = -0.006
TOO_HIGH_M = 0.012
# "Abrupt": the true force falls this far within this window after snap-in.
DROP_WINDOW_S = 0.015
DROP_FRACTION = 0.2
# The arms' estimate sees the drop (raw samples) within this window.
MEASURED_DROP_WINDOW_S = 0.04
MEASURED_DROP_FRACTION = 0.3
MEASURED_PEAK_TOLERANCE = 0.2  # relative, estimate vs truth at the peak
SMOOTH_S = 0.01
CEI_ESTABLISHED = 0.75
CEI_NO_CONTACT = 0.3
CARRIES_PUSH_TOLERANCE = 0.2  # relative, final force vs applied push
FIXED_RESIDUAL_N = 1.5
NO_CONTACT_N = 1.0
PASSED_BEYOND_M = 0.03  # hands beyond the rear wall after a miss
LIFT_M = 0.02  # the hands' set-point rise after an insertion
LIFTED_AT_LEAST_M = 0.01  # how far the hands must really have risen

CLIPS = CATALOGUE_FIXTURES
SCENE = CATALOGUE_BOARD


@functools.cache
def trial(clip: str, case: str) -> TrialRecord:
    rel = {"insert": AT_OPENING_M, "fixed": AT_OPENING_M, "blocked": TOO_LOW_M, "missed": TOO_HIGH_M}
    rel |= {"insert+lift": AT_OPENING_M, "fixed+lift": AT_OPENING_M}
    spec = TrialSpec(
        CLIPS[clip], rel[case], fix_on_pocket=case.startswith("fixed"), seed=7,
        lift_after_m=LIFT_M if case.endswith("+lift") else 0.0,
    )  # fmt: skip
    return run_trial(spec, SCENE)


def ticks(r: TrialRecord, seconds: float) -> int:
    return round(seconds / float(r.t_s[1] - r.t_s[0]))


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="same")


def snap_index(r: TrialRecord) -> int:
    k = r.first(r.in_pocket)
    assert k is not None, "the cable never entered the pocket"
    return k


def cei_at_end_of_contact(r: TrialRecord) -> float:
    k = r.first(r.phase_mask("pause"))
    assert k is not None
    return float(np.mean(r.f_meas_n[k - ticks(r, 0.05) : k]) / F_CONTACT_N)


@pytest.mark.parametrize("clip", CLIPS)
def test_pushing_at_the_opening_snaps_the_cable_in_with_an_abrupt_force_drop(clip: str) -> None:
    r = trial(clip, "insert")
    k = snap_index(r)
    assert r.phase[k] == 3, "the snap must happen in the insertion MP, not under the 6 N contact push"
    assert r.touching_opening[:k].any()
    peak = float(r.f_true_n[:k].max())
    assert F_CONTACT_N < peak < F_PUSH_N, "f_push(contact) < max f_c < F_push"
    after = r.f_true_n[k : k + ticks(r, DROP_WINDOW_S)]
    assert after.min() < DROP_FRACTION * peak
    meas_peak = float(smooth(r.f_meas_n, ticks(r, SMOOTH_S))[:k].max())
    assert abs(meas_peak - peak) < MEASURED_PEAK_TOLERANCE * peak
    meas_after = r.f_meas_n[k : k + ticks(r, MEASURED_DROP_WINDOW_S)]
    assert meas_after.min() < MEASURED_DROP_FRACTION * peak


@pytest.mark.parametrize("clip", CLIPS)
def test_pushing_on_after_insertion_presses_the_rear_wall(clip: str) -> None:
    r = trial(clip, "insert")
    k = snap_index(r)
    assert r.at_rear_wall[k:].any()
    end = slice(-ticks(r, 0.05), None)
    push = float(r.f_push_n[end].mean())
    assert abs(float(r.f_true_n[end].mean()) - push) < CARRIES_PUSH_TOLERANCE * push
    assert abs(float(r.f_meas_n[end].mean()) - push) < CARRIES_PUSH_TOLERANCE * push


@pytest.mark.parametrize("clip", CLIPS)
def test_removing_the_forces_at_snap_in_leaves_the_cable_fixed_in_the_pocket(clip: str) -> None:
    r = trial(clip, "fixed")
    k = snap_index(r)
    assert r.in_pocket[-1]
    assert r.phase[-1] == 4
    end = slice(-ticks(r, 0.05), None)
    assert abs(float(r.f_true_n[end].mean())) < FIXED_RESIDUAL_N
    assert abs(float(r.f_meas_n[end].mean())) < FIXED_RESIDUAL_N
    assert abs(float(r.f_push_n[k + 1 :].max())) < 1e-9


@pytest.mark.parametrize("case", ["fixed+lift", "insert+lift"])
@pytest.mark.parametrize("clip", CLIPS)
def test_a_cable_in_the_pocket_stays_there_when_the_hands_pull_it_up(clip: str, case: str) -> None:
    """The pocket is closed above, behind the fingers too: the route's later
    moves pull the cable up through the clips fixed before (an open roof
    let every clip lose it, from the fingers' tips or from the rear wall)."""
    r = trial(clip, case)
    lift = r.phase_mask("lift")
    before = r.first(lift)
    assert before is not None
    assert r.in_pocket[before - 1]
    assert r.hand_z_m[lift][-1] - r.hand_z_m[before - 1] > LIFTED_AT_LEAST_M
    assert r.in_pocket[lift].all()


@pytest.mark.parametrize("clip", CLIPS)
def test_too_low_the_base_blocks_the_cable_entry(clip: str) -> None:
    r = trial(clip, "blocked")
    assert not r.in_pocket.any()
    assert r.touching_base.any()
    assert cei_at_end_of_contact(r) > CEI_ESTABLISHED
    end = slice(-ticks(r, 0.05), None)
    push = float(r.f_push_n[end].mean())
    assert abs(float(r.f_meas_n[end].mean()) - push) < CARRIES_PUSH_TOLERANCE * push


@pytest.mark.parametrize("clip", CLIPS)
def test_too_high_the_cable_passes_over_the_clip(clip: str) -> None:
    r = trial(clip, "missed")
    assert not r.in_pocket.any()
    assert float(np.abs(r.f_true_n).max()) < NO_CONTACT_N
    assert cei_at_end_of_contact(r) < CEI_NO_CONTACT
    rear_wall_y = SCENE.fixture(CLIPS[clip]).spec.rear_wall_y_m
    assert r.hand_y_m[-1] > rear_wall_y + PASSED_BEYOND_M


def test_equal_seeds_give_equal_rollouts_and_other_seeds_other_noise() -> None:
    short = SkillParams(T_push_s=0.5)
    a, b, c = (
        run_trial(TrialSpec("Q3", seed=s, params=short, insertion_extra_s=0.0), SCENE) for s in (1, 1, 2)
    )
    assert np.array_equal(a.f_meas_n, b.f_meas_n) and np.array_equal(a.hand_y_m, b.hand_y_m)
    n = min(len(a.f_meas_n), len(c.f_meas_n))
    assert not np.array_equal(a.f_meas_n[:n], c.f_meas_n[:n])
    for r in (a, c):
        assert np.isfinite(r.f_meas_n).all() and np.isfinite(r.f_true_n).all()
