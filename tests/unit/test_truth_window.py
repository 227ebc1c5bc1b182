"""The sim's ground truth sent as windows of ticks: nothing seen in a tick is lost."""

from __future__ import annotations

import numpy as np

from sim.truth import ClipContacts


def contacts(
    opening: tuple[bool, bool] = (False, False),
    base: tuple[bool, bool] = (False, False),
    rear: tuple[bool, bool] = (False, False),
    force: tuple[float, float] = (0.0, 0.0),
) -> ClipContacts:
    """Two clips' contacts at one tick."""
    f = np.array(force)
    return ClipContacts(np.array(opening), np.array(base), np.array(rear), f, -f)


def test_a_contact_seen_in_any_tick_of_the_window_counts() -> None:
    w = contacts(opening=(True, False)).then(contacts(base=(False, True))).then(contacts(rear=(False, True)))
    np.testing.assert_array_equal(w.touching_opening, [True, False])
    np.testing.assert_array_equal(w.touching_base, [False, True])
    np.testing.assert_array_equal(w.at_rear_wall, [False, True])


def test_the_window_keeps_the_largest_force_of_each_clip() -> None:
    w = contacts(force=(2.0, 0.5)).then(contacts(force=(7.0, 0.1))).then(contacts(force=(1.0, 0.2)))
    np.testing.assert_array_equal(w.force_n, [7.0, 0.5])


def test_then_builds_a_new_window_and_the_pocket_is_given_at_its_end() -> None:
    first = contacts(opening=(True, False))
    first.then(contacts(opening=(False, True)))
    np.testing.assert_array_equal(first.touching_opening, [True, False])
    truth = first.with_pocket(np.array([False, True]))
    np.testing.assert_array_equal(truth.in_pocket, [False, True])
    np.testing.assert_array_equal(truth.touching_opening, [True, False])
