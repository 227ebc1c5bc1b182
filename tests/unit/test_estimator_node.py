"""The estimator's EstimatorNode on an in-memory bus: restarts and absurd input are counted, not fatal."""

from __future__ import annotations

import dataclasses

import msgpack  # only to forge a payload; the project encodes via common.wire.messages
import numpy as np
import pytest

from common.bus import InMemoryBus
from common.wire.keys import Keys
from common.wire.messages import ArmState, Indicators, MPContext, encode
from services.core.estimator import EstimatorConfig
from services.estimator.node import EstimatorNode

KEYS = Keys("cell0")
EPOCH, NEXT_EPOCH = 11, 12
MP_ID = 2


def state(seq: int, arm: str, epoch: int, f_y_n: float = 1.0) -> ArmState:
    z7 = np.zeros(7)
    return ArmState(
        stamp_ns=seq * 1_000_000, seq=seq, arm=arm, q_rad=z7, dq_rad_s=z7, tau_J_Nm=z7,
        O_T_EE=np.eye(4).reshape(16, order="F"), O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.array([0.0, f_y_n, 0.0, 0.0, 0.0, 0.0]), O_F_ff_K=np.array([0.0, 2.0, 0, 0, 0, 0]),
        control_command_success_rate=1.0, mp_id=MP_ID, grasping=True, wall_ns=seq, epoch=epoch,
    )  # fmt: skip


@pytest.fixture
def cell() -> tuple[InMemoryBus, EstimatorNode, list[Indicators]]:
    bus = InMemoryBus()
    node = EstimatorNode(bus, KEYS, EstimatorConfig())
    got: list[Indicators] = []
    bus.subscribe(KEYS.estimator_indicators(), got.append, expect=Indicators)
    bus.publisher(KEYS.supervisor_context()).put(
        MPContext(
            stamp_ns=0, seq=1, commander="t", mp_id=MP_ID, mp_name="contact", attempt=1, fixture="P1",
            frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), wall_ns=0,
        )
    )  # fmt: skip
    return bus, node, got


def publish(bus: InMemoryBus, seqs: range, epoch: int) -> None:
    pubs = {a: bus.publisher(KEYS.arm_state(a)) for a in ("left", "right")}
    for seq in seqs:
        for arm, pub in pubs.items():
            pub.put(state(seq, arm, epoch))


def test_a_sim_restart_restarts_the_stream_and_ticks_flow_on(
    cell: tuple[InMemoryBus, EstimatorNode, list[Indicators]],
) -> None:
    bus, node, got = cell
    publish(bus, range(200), EPOCH)
    publish(bus, range(100), NEXT_EPOCH)
    status = node.publish_status()
    assert [m.seq for m in got] == list(range(200)) + list(range(100))
    assert status.restarts == 1 and status.stale == 0 and status.nonfinite == 0
    node.close()


def test_an_absurd_force_on_the_wire_is_a_bad_sample_and_the_indicators_stay_finite(
    cell: tuple[InMemoryBus, EstimatorNode, list[Indicators]],
) -> None:
    bus, node, got = cell
    publish(bus, range(50), EPOCH)
    wire = msgpack.unpackb(encode(state(50, "left", EPOCH)))
    wire["O_F_ext_hat_K"][1] = 1e308  # finite, and far beyond any Franka
    bus.put_raw(KEYS.arm_state("left"), msgpack.packb(wire))
    publish(bus, range(51, 100), EPOCH)
    status = node.publish_status()
    assert status.bad_samples == 1
    assert all(np.isfinite(m.f_c_n) for m in got) and got[-1].seq == 99
    node.close()


def test_a_lossy_stream_s_gaps_duplicates_and_forged_seqs_are_counted_in_the_status_and_logged(
    cell: tuple[InMemoryBus, EstimatorNode, list[Indicators]], caplog: pytest.LogCaptureFixture
) -> None:
    bus, node, got = cell
    pubs = {a: bus.publisher(KEYS.arm_state(a)) for a in ("left", "right")}
    for seq in range(100):
        if seq % 10 == 5:
            pubs["left"].put(state(seq, "left", EPOCH))  # its right sample is lost
            continue
        for arm, pub in pubs.items():
            pub.put(state(seq, arm, EPOCH))
        if seq % 10 == 7:
            pubs["right"].put(state(seq, "right", EPOCH))  # sent twice
    forged = dataclasses.replace(state(1, "left", EPOCH), seq=2**62)
    pubs["left"].put(forged)  # held aside, changes nothing
    publish(bus, range(100, 110), EPOCH)
    with caplog.at_level("WARNING", logger="clipfix.estimator"):
        status = node.publish_status()
    assert (status.gaps, status.unmatched, status.duplicates, status.outliers) == (10, 10, 10, 1)
    assert status.restarts == 0 and len(got) == 100
    assert "gaps=10" in status.message and "outliers=1" in status.message
    assert any("lost or repeated" in r.getMessage() for r in caplog.records)
    node.close()
