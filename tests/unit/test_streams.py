"""common.streams.StreamGate: one forged seq or epoch is held aside; a real new stream is followed."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.errors import ConfigError
from common.streams import ADOPT_SAMPLES, JUMP_TICKS, REWIND_TICKS, StreamGate, Verdict

EPOCH = 5


def test_samples_of_the_stream_are_taken_as_they_come() -> None:
    gate: StreamGate[str] = StreamGate()
    for seq in range(100):
        assert gate.admit(EPOCH, seq, f"s{seq}") == (Verdict.TAKEN, [(seq, f"s{seq}")])
    assert gate.newest == 99 and gate.outliers == 0


def test_a_lone_far_future_seq_is_held_aside_and_the_stream_goes_on() -> None:
    gate: StreamGate[int] = StreamGate()
    for seq in range(10):
        gate.admit(EPOCH, seq, seq)
    assert gate.admit(EPOCH, 2**62, -1) == (Verdict.HELD, [])
    assert gate.admit(EPOCH, 10, 10) == (Verdict.TAKEN, [(10, 10)])
    assert gate.newest == 10 and gate.outliers == 1


def test_the_bounds_are_inclusive_and_one_past_them_is_held() -> None:
    gate: StreamGate[int] = StreamGate()
    gate.admit(EPOCH, 5000, 0)
    assert gate.admit(EPOCH, 5000 - REWIND_TICKS, 0)[0] is Verdict.TAKEN
    assert gate.admit(EPOCH, 5000 - REWIND_TICKS - 1, 0)[0] is Verdict.HELD
    assert gate.admit(EPOCH, 5000 + JUMP_TICKS, 0)[0] is Verdict.TAKEN
    assert gate.admit(EPOCH, 5000 + 2 * JUMP_TICKS + 1, 0)[0] is Verdict.HELD


def test_a_new_epoch_is_followed_after_enough_consistent_samples_which_are_all_handed_back() -> None:
    gate: StreamGate[int] = StreamGate()
    for seq in range(3000):
        gate.admit(EPOCH, seq, seq)
    verdicts = [gate.admit(EPOCH + 1, seq, seq) for seq in (1, 0, 2, 3)]  # out of order too
    assert [v for v, _ in verdicts[:-1]] == [Verdict.HELD] * (ADOPT_SAMPLES - 1)
    assert verdicts[-1] == (Verdict.NEW_STREAM, [(0, 0), (1, 1), (2, 2), (3, 3)])
    assert gate.epoch == EPOCH + 1 and gate.newest == 3 and gate.outliers == 0


def test_random_forged_samples_never_add_up_to_a_new_stream() -> None:
    import numpy as np

    rng = np.random.default_rng(3)
    gate: StreamGate[int] = StreamGate()
    gate.admit(EPOCH, 0, 0)
    for i in range(10_000):
        epoch = EPOCH if i % 2 else int(rng.integers(1, 2**62))
        verdict, _ = gate.admit(epoch, int(rng.integers(JUMP_TICKS + 1, 2**62)), i)
        assert verdict is Verdict.HELD
    assert gate.epoch == EPOCH and gate.newest == 0 and gate.outliers == 10_000


def test_a_real_restart_among_a_flood_of_forgeries_is_still_followed() -> None:
    import numpy as np

    rng = np.random.default_rng(4)
    gate: StreamGate[int] = StreamGate()
    for seq in range(2000):
        gate.admit(EPOCH, seq, seq)
    verdicts = []
    for seq in range(3):
        for _ in range(50):
            gate.admit(int(rng.integers(1, 2**62)), int(rng.integers(0, 2**62)), -1)
        verdicts += [gate.admit(EPOCH + 1, seq, seq)[0], gate.admit(EPOCH + 1, seq, seq)[0]]
    assert Verdict.NEW_STREAM in verdicts and gate.epoch == EPOCH + 1


@pytest.mark.parametrize("name", ["rewind_ticks", "jump_ticks", "adopt_samples", "window_ticks"])
def test_bounds_below_1_are_refused(name: str) -> None:
    with pytest.raises(ConfigError, match=name):
        StreamGate(**{name: 0})


@settings(max_examples=200, deadline=None)
@given(
    forged=st.lists(
        st.tuples(
            st.integers(0, 399),  # after which real sample it comes
            st.integers(1, 2**62),  # its epoch
            st.integers(0, 2**63 - 1),  # its seq
        ),
        max_size=60,
    )
)
def test_forged_samples_that_agree_on_nothing_never_take_a_real_sample_s_place(
    forged: list[tuple[int, int, int]],
) -> None:
    # A forged sample is off the stream (another epoch, or far from its seqs); forgeries
    # differ from each other in epoch, so no ADOPT_SAMPLES of them agree.
    by_slot: dict[int, list[tuple[int, int]]] = {}
    for i, (slot, epoch, seq) in enumerate(forged):
        epoch = EPOCH + 1 + i  # pairwise distinct, never the stream's
        by_slot.setdefault(slot, []).append((epoch, seq))
    gate: StreamGate[int] = StreamGate()
    for seq in range(400):
        assert gate.admit(EPOCH, seq, seq) == (Verdict.TAKEN, [(seq, seq)])
        for epoch, fseq in by_slot.get(seq, []):
            assert gate.admit(epoch, fseq, -1)[0] is Verdict.HELD
    assert gate.epoch == EPOCH and gate.newest == 399 and gate.outliers == len(forged)
