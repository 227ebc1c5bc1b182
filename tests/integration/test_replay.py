"""Recording and replay in one process: the estimator node and the recorder on the in-memory bus.

A synthetic run that the recorder sees whole, then the recording edited to play
what a recorder on a loaded network sees. (tests/e2e/test_replay.py records and
replays the real processes.)
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from common.bus import InMemoryBus, InMemoryNetwork
from common.wire.keys import Keys
from common.wire.messages import ArmState, ContactEvent, Indicators, MPContext, decode, encode
from common.wire.record import Record, RecordReader, RecordWriter
from services.core.estimator import EstimatorConfig
from services.estimator.node import EstimatorNode
from services.recorder.node import Recorder
from services.tools.replay import ReplayResult, replay

FIXTURE = "P4"


def mismatch_text(r: ReplayResult) -> str:
    return "\n".join(str(m) for m in r.mismatches)


Transform = Callable[[Record], list[Record]]


def rewrite(src: Path, dst: Path, transform: Transform) -> None:
    """Copy a recording, each record through ``transform`` (which may drop, change or add records)."""
    reader = RecordReader(src)
    with RecordWriter(dst, reader.header.cell) as w:
        for rec in reader:
            for out in transform(rec):
                w.write(out.key, out.payload, out.recv_ns)


KEYS = Keys("inproc")
SEED = 11
ARMS = ("left", "right")
TICKS = 3000
INSERTION_SEQ = 600  # the insertion MP (mp_id 2) starts here


def arm_state(seq: int, arm: str, f_y_n: float, push_n: float, mp_id: int) -> ArmState:
    return ArmState(
        stamp_ns=seq * 1_000_000,
        seq=seq,
        arm=arm,
        q_rad=np.zeros(7),
        dq_rad_s=np.zeros(7),
        tau_J_Nm=np.zeros(7),
        O_T_EE=np.eye(4).reshape(-1, order="F"),
        O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.array([0.0, f_y_n, 0.0, 0.0, 0.0, 0.0]),
        O_F_ff_K=np.array([0.0, push_n, 0.0, 0.0, 0.0, 0.0]),
        control_command_success_rate=1.0,
        mp_id=mp_id,
        grasping=True,
        wall_ns=seq,
    )


def context(mp_id: int, mp_name: str) -> MPContext:
    return MPContext(
        stamp_ns=0,
        seq=mp_id,
        commander="test",
        mp_id=mp_id,
        mp_name=mp_name,
        attempt=1,
        fixture=FIXTURE,
        frame_pos_m=np.zeros(3),
        frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        wall_ns=0,
    )


def synthetic_run(path: Path, *, estimator_misses: int | None = None) -> EstimatorNode:
    """3 s: contact at 3 N, then a linear push to 10 N whose force drops at 2 s (a snap-in).

    ``estimator_misses``: the tick whose right-arm sample only the recorder gets.
    """
    rng = np.random.default_rng(SEED)
    network = InMemoryNetwork()
    sim, est_bus, rec_bus = InMemoryBus(network), InMemoryBus(network), InMemoryBus(network)
    with RecordWriter(path, KEYS.cell) as writer:
        recorder = Recorder(writer)
        rec_bus.subscribe_raw(KEYS.everything(), recorder.on_sample)
        node = EstimatorNode(est_bus, KEYS, EstimatorConfig())
        states = {a: sim.publisher(KEYS.arm_state(a)) for a in ARMS}
        contexts = sim.publisher(KEYS.supervisor_context())
        for seq in range(TICKS):
            if seq in (0, INSERTION_SEQ):
                contexts.put(context(1, "contact") if seq == 0 else context(2, "insertion"))
            if seq < INSERTION_SEQ:
                mp_id, push = 1, 3.0
                f = push if seq > 200 else 0.0
            else:
                mp_id, push = 2, 10.0 * (seq - INSERTION_SEQ) / 2000
                f = push if seq < 2000 else 0.2
            for arm in ARMS:
                msg = arm_state(seq, arm, f + float(rng.normal(0.0, 0.05)), push, mp_id)
                if seq == estimator_misses and arm == "right":
                    recorder.on_sample(KEYS.arm_state(arm), encode(msg))  # the recorder only
                else:
                    states[arm].put(msg)
            if seq % 50 == 0:
                recorder.drain()
        recorder.close()
    return node


def test_every_event_goes_to_the_reflexes_key_first_then_to_the_events_key() -> None:
    """The sim's reflexes get each event before anyone else (``Keys.estimator_reflex``)."""
    network = InMemoryNetwork()
    sim, est_bus, spy = InMemoryBus(network), InMemoryBus(network), InMemoryBus(network)
    heard: list[tuple[str, ContactEvent, bytes]] = []  # (which key, event, payload), in delivery order

    def hear(which: str, _key: str, payload: bytes) -> None:
        heard.append((which, decode(payload, ContactEvent), payload))

    for which, key in (("reflex", f"{KEYS.prefix}/estimator/reflex/*"), ("events", KEYS.estimator_events())):
        spy.subscribe_raw(key, functools.partial(hear, which))
    EstimatorNode(est_bus, KEYS, EstimatorConfig())
    states = {a: sim.publisher(KEYS.arm_state(a)) for a in ARMS}
    sim.publisher(KEYS.supervisor_context()).put(context(1, "contact"))
    for seq in range(INSERTION_SEQ):  # the contact MP: the cable meets the clip at tick 200
        for arm in ARMS:
            states[arm].put(arm_state(seq, arm, 3.0 if seq > 200 else 0.0, 3.0, 1))
    reflex = [(e.seq, d) for which, e, d in heard if which == "reflex"]
    assert any(e.detector == "cci" for _, e, _ in heard), "no skill event"
    assert [(e.seq, d) for which, e, d in heard if which == "events"] == reflex  # the same, in order
    for stamp in {e.stamp_ns for _, e, _ in heard}:  # a tick's reflex copies go out before its events
        order = [which for which, e, _ in heard if e.stamp_ns == stamp]
        assert order == sorted(order, key=("reflex", "events").index), order


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("synthetic") / "run.cfxrec"
    node = synthetic_run(path)
    assert node.processed == TICKS
    return path


def state_seq(rec: Record) -> tuple[str, int] | None:
    """(arm, seq) of a recorded arm state, else None."""
    if rec.key not in {KEYS.arm_state(a) for a in ARMS}:
        return None
    m = decode(rec.payload, ArmState)
    return m.arm, m.seq


def test_a_run_the_recorder_saw_whole_replays_identically_tick_for_tick(synthetic: Path) -> None:
    r = replay(synthetic)
    assert r.identical, mismatch_text(r)
    assert r.ticks_replayed == r.ticks_compared == TICKS
    assert (r.ticks_unpublished, r.ticks_skipped, r.inputs_from_online) == (0, 0, {})
    assert r.zeta_per_attempt[1]["cci"] == (0, 1, 0)
    assert r.throughput.samples_fed == 2 * TICKS + 2


def test_a_tick_the_online_estimator_never_processed_is_skipped_in_the_replay_too(tmp_path: Path) -> None:
    path = tmp_path / "run.cfxrec"
    node = synthetic_run(path, estimator_misses=1500)
    assert node.ticks.unmatched == 1 and node.processed == TICKS - 1
    r = replay(path)
    assert r.identical, mismatch_text(r)
    assert r.ticks_replayed == TICKS - 1
    assert r.ticks_skipped == 1


def test_ticks_whose_indicators_the_recorder_lost_are_found_processed(
    synthetic: Path, tmp_path: Path
) -> None:
    lost = range(1000, 1010)

    def lose(rec: Record) -> list[Record]:
        if rec.key == KEYS.estimator_indicators() and decode(rec.payload, Indicators).seq in lost:
            return []
        return [rec]

    rewrite(synthetic, tmp_path / "lossy.cfxrec", lose)
    r = replay(tmp_path / "lossy.cfxrec")
    assert r.identical, mismatch_text(r)
    assert r.ticks_unpublished == len(lost)
    assert r.ticks_compared == TICKS - len(lost)


def test_a_tick_whose_arm_sample_the_recorder_lost_takes_its_input_from_its_indicators(
    synthetic: Path, tmp_path: Path
) -> None:
    rewrite(
        synthetic, tmp_path / "lossy.cfxrec", lambda rec: [] if state_seq(rec) == ("right", 1200) else [rec]
    )
    r = replay(tmp_path / "lossy.cfxrec")
    assert r.identical, mismatch_text(r)
    assert r.inputs_from_online == {"missing_sample": 1}
    assert r.ticks_replayed == TICKS


def test_a_context_recorded_late_is_read_as_the_estimator_read_it(synthetic: Path, tmp_path: Path) -> None:
    # The recorder gets the insertion MP's context 40 ticks after the estimator did.
    held: list[Record] = []

    def delay(rec: Record) -> list[Record]:
        if rec.key == KEYS.supervisor_context() and decode(rec.payload, MPContext).mp_id == 2:
            held.append(rec)
            return []
        if held and state_seq(rec) == ("right", INSERTION_SEQ + 40):
            return [rec, held.pop()]
        return [rec]

    rewrite(synthetic, tmp_path / "late.cfxrec", delay)
    r = replay(tmp_path / "late.cfxrec")
    assert r.identical, mismatch_text(r)
    assert r.inputs_from_online.get("context_order", 0) > 0


def test_a_changed_force_in_one_recorded_arm_sample_is_a_mismatch(synthetic: Path, tmp_path: Path) -> None:
    def push_harder(rec: Record) -> list[Record]:
        if state_seq(rec) != ("right", 1200):
            return [rec]
        m = decode(rec.payload, ArmState)
        f = m.O_F_ext_hat_K.copy()
        f[1] += 0.5
        return [rec._replace(payload=encode(dataclasses.replace(m, O_F_ext_hat_K=f)))]

    rewrite(synthetic, tmp_path / "changed.cfxrec", push_harder)
    r = replay(tmp_path / "changed.cfxrec")
    assert not r.identical
    assert (r.mismatches[0].seq, r.mismatches[0].field) == (1200, "f_c_raw_n")
    assert r.inputs_from_online == {}


def test_a_recording_without_estimator_output_is_replayed_and_not_compared(
    synthetic: Path, tmp_path: Path
) -> None:
    prefix = f"{KEYS.prefix}/estimator/"
    rewrite(synthetic, tmp_path / "inputs.cfxrec", lambda rec: [] if rec.key.startswith(prefix) else [rec])
    r = replay(tmp_path / "inputs.cfxrec")
    assert not r.compared and not r.identical
    assert r.ticks_replayed == TICKS
    assert r.events_online == ()
    assert r.events_replayed == replay(synthetic).events_online


def test_the_recorder_counts_what_it_drops_when_its_queue_is_full(tmp_path: Path) -> None:
    with RecordWriter(tmp_path / "r.cfxrec", KEYS.cell) as writer:
        recorder = Recorder(writer, max_queue=3)
        for i in range(5):
            recorder.on_sample(KEYS.sim_status(), bytes([i]))
        assert recorder.drain() == 3
        recorder.on_sample(KEYS.sim_status(), b"after the drain")
        assert recorder.close() == 1
        recorder.on_sample(KEYS.sim_status(), b"after close")
    assert recorder.written[KEYS.sim_status()] == 4
    assert recorder.dropped[KEYS.sim_status()] == 2  # the queue was full
    assert recorder.after_close == 1  # the recording had ended
    assert "DROPPED" in recorder.summary()
    payloads = [rec.payload for rec in RecordReader(tmp_path / "r.cfxrec")]
    assert payloads == [b"\x00", b"\x01", b"\x02", b"after the drain"]
