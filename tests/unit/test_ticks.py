"""The estimator's TickAssembler: joining both arms by tick, and starting a new stream when the sender did."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import ConfigError
from common.wire.messages import ArmState, MPContext
from services.core.estimator import ContactEstimator
from services.estimator.node import step
from services.estimator.ticks import JUMP_TICKS, REWIND_TICKS, Tick, TickAssembler

EPOCH = 41  # a sim run
NEXT_EPOCH = 42  # the same sim, restarted
MP_ID = 3


def state(seq: int, arm: str, *, epoch: int = EPOCH, f_y_n: float = 1.0) -> ArmState:
    z7 = np.zeros(7)
    return ArmState(
        stamp_ns=min(seq * 1_000_000, 2**63 - 1), seq=seq, arm=arm, q_rad=z7, dq_rad_s=z7, tau_J_Nm=z7,
        O_T_EE=np.eye(4).reshape(16, order="F"), O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.array([0.0, f_y_n, 0.0, 0.0, 0.0, 0.0]), O_F_ff_K=np.zeros(6),
        control_command_success_rate=1.0, mp_id=MP_ID, grasping=True, wall_ns=seq, epoch=epoch,
    )  # fmt: skip


def context() -> MPContext:
    return MPContext(
        stamp_ns=0, seq=1, commander="test", mp_id=MP_ID, mp_name="insertion", attempt=1, fixture="P1",
        frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), wall_ns=0,
    )  # fmt: skip


def feed(asm: TickAssembler, seqs: range | list[int], epoch: int = EPOCH) -> list[Tick]:
    return [
        t for seq in seqs for arm in ("left", "right") for t in asm.add_state(state(seq, arm, epoch=epoch))
    ]


def assembler() -> TickAssembler:
    asm = TickAssembler()
    asm.add_context(context())
    return asm


def test_ticks_of_one_run_come_out_in_order_on_one_stream() -> None:
    asm = assembler()
    ticks = feed(asm, range(100))
    assert [t.seq for t in ticks] == list(range(100))
    assert {t.stream for t in ticks} == {0} and asm.stream == 0


def test_one_sample_with_a_huge_seq_is_ignored_and_counted_and_the_stream_goes_on() -> None:
    asm, control = assembler(), assembler()
    feed(asm, range(100))
    feed(control, range(100))
    assert asm.add_state(state(2**62, "left")) == []  # a lie: held aside, changes nothing
    ticks = feed(asm, range(100, 200))
    assert ticks == feed(control, range(100, 200))
    assert [t.seq for t in ticks] == list(range(100, 200))
    assert asm.stream == 0 and asm.outliers == 1
    assert asm.unmatched == asm.stale == asm.gaps == 0


def test_a_flood_of_forged_seqs_and_epochs_changes_neither_the_ticks_nor_the_core() -> None:
    rng = np.random.default_rng(7)
    asm, core = assembler(), ContactEstimator()
    control, core0 = assembler(), ContactEstimator()
    out, expected = [], []
    for seq in range(2000):
        for arm in ("left", "right"):
            out += [step(core, t) for t in asm.add_state(state(seq, arm))]
            expected += [step(core0, t) for t in control.add_state(state(seq, arm))]
            for _ in range(3):  # forged: the right epoch with a far seq, or a made-up epoch
                forged_epoch = EPOCH if rng.random() < 0.5 else int(rng.integers(1, 2**62))
                forged_seq = int(rng.integers(seq + JUMP_TICKS + 1, 2**62))
                arm_of = str(rng.choice(["left", "right"]))
                forged = state(forged_seq, arm_of, epoch=forged_epoch, f_y_n=1e5)
                out += [step(core, t) for t in asm.add_state(forged)]
    assert out == expected and len(out) == 2000
    assert asm.stream == 0 and core.restarts == 0
    assert asm.outliers == 2000 * 2 * 3


def test_a_jump_past_the_bound_is_taken_once_consistent_samples_confirm_it_without_a_restart() -> None:
    asm = assembler()
    feed(asm, range(10))
    far = 10 + JUMP_TICKS + 5000  # the link came back after a long silence
    assert feed(asm, [far]) == []  # held: one tick's two samples are not enough
    ticks = feed(asm, [far + 1])
    assert [t.seq for t in ticks] == [far, far + 1]  # the held ones are not lost
    assert asm.stream == 0 and asm.outliers == 0


def test_a_tick_that_lost_a_sample_is_given_up_as_soon_as_a_later_tick_is_whole() -> None:
    asm = assembler()
    feed(asm, range(10))
    assert asm.add_state(state(10, "left")) == []  # its right sample is lost
    assert asm.add_state(state(11, "left")) == []
    ticks = asm.add_state(state(11, "right"))
    assert [t.seq for t in ticks] == [11]  # at once, not after a window of ticks
    assert asm.unmatched == 1 and asm.gaps == 1


def test_a_sample_sent_one_place_late_still_completes_its_tick() -> None:
    asm = assembler()
    feed(asm, range(10))
    out = []
    for arm, seq in (("left", 10), ("left", 11), ("right", 10), ("right", 11)):  # right 10 swapped
        out += asm.add_state(state(seq, arm))
    assert [t.seq for t in out] == [10, 11] and asm.unmatched == 0


def test_a_duplicated_sample_is_counted_and_skipped() -> None:
    asm = assembler()
    out = []
    for arm in ("left", "left", "right", "right"):
        out += asm.add_state(state(5, arm))
    assert [t.seq for t in out] == [5]
    assert asm.duplicates == 2 and asm.bad_samples == 0


def test_a_restarted_sim_whose_seq_starts_again_from_0_is_a_new_stream() -> None:
    asm = assembler()
    feed(asm, range(5000))
    ticks = feed(asm, range(50), epoch=NEXT_EPOCH)
    assert [t.seq for t in ticks] == list(range(50))
    assert {t.stream for t in ticks} == {1}
    assert asm.stale == 0


def test_a_new_epoch_is_a_new_stream_even_where_seq_goes_on() -> None:
    asm = assembler()
    feed(asm, range(10))
    ticks = feed(asm, range(10, 20), epoch=NEXT_EPOCH)
    assert [t.seq for t in ticks] == list(range(10, 20)) and asm.stream == 1


def test_a_seq_far_behind_without_a_new_epoch_is_a_new_stream() -> None:
    # e.g. a sender from before the epoch field (epoch 0) that restarted
    asm = assembler()
    feed(asm, range(REWIND_TICKS + 500), epoch=0)
    ticks = feed(asm, range(10), epoch=0)
    assert [t.seq for t in ticks] == list(range(10)) and asm.stream == 1


def test_a_sample_a_little_late_is_stale_not_a_new_stream() -> None:
    asm = assembler()
    feed(asm, range(100))
    assert asm.add_state(state(50, "left")) == []
    assert asm.stale == 1 and asm.stream == 0


def test_a_jump_ahead_within_the_bound_is_a_gap_not_a_new_stream() -> None:
    asm = assembler()
    feed(asm, range(10))
    ticks = feed(asm, [10 + JUMP_TICKS - 1])
    assert len(ticks) == 1 and asm.stream == 0 and asm.gaps == JUMP_TICKS - 1


def test_the_core_restarts_on_a_new_stream_and_then_computes_what_a_fresh_core_does() -> None:
    asm, core = assembler(), ContactEstimator()
    for t in feed(asm, range(300)):
        step(core, t)
    restarted = [step(core, t) for t in feed(asm, range(300), epoch=NEXT_EPOCH)]

    asm2, fresh = assembler(), ContactEstimator()
    expected = [step(fresh, t) for t in feed(asm2, range(300), epoch=NEXT_EPOCH)]

    assert core.restarts == 1
    assert restarted == expected


@pytest.mark.parametrize(("rewind", "jump"), [(20, 1000), (100, 99)])
def test_stream_windows_out_of_range_are_refused(rewind: int, jump: int) -> None:
    with pytest.raises(ConfigError):
        TickAssembler(match_window_ticks=20, rewind_ticks=rewind, jump_ticks=jump)
