"""Recording and replay: sim, estimator and recorder as processes; the recording replays bit for bit."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from common.bus import BusConfig, InMemoryBus, InMemoryNetwork, ZenohBus
from common.keys import Keys
from common.messages import ArmState, ContactEvent, Indicators, MPContext, decode, encode
from common.record import Record, RecordReader, RecordWriter
from services.core.estimator import EstimatorConfig
from services.estimator import EstimatorNode
from services.processes import Child, free_port, python_module, spawn
from services.recorder import Recorder
from services.replay import ReplayResult, replay
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, Cell, start_sim
from tests.e2e.test_estimator_process import Supervisor, params

FIXTURE = "P4"
MIN_TICKS = 1000
# Under load every subscriber of the sim's best-effort express state loses a few
# samples of its own (0-1.7 % of ticks measured on the 2-core VM); the replay then
# takes those ticks' inputs from the estimator's indicators. Allowed share of such
# ticks, so that the assembler is still checked on nearly every tick [-]:
MAX_INPUTS_FROM_ONLINE = 0.10
MIN_COVERAGE = 0.95  # of the estimator's own tick count, covered by the recording


# --------------------------------------------------------------------------- the real processes


@dataclass
class RecordedRun:
    path: Path
    zeta_online: tuple[int, ...]  # what the scripted supervisor saw the estimator report
    recorder_lines: list[str]


def start_recorder(cell: Cell, listen: str, out: Path) -> Child:
    argv = python_module(
        "services.recorder",
        *("--connect", cell.endpoint, "--listen", listen, "--cell", cell.keys.cell, "--out", str(out)),
    )
    return spawn("recorder", argv, echo=None)


def start_estimator_to(cell: Cell, recorder: str) -> Child:
    """The estimator, connected to the recorder too: it then knows the recorder's
    subscription when its session opens, before its first tick (through the sim
    alone it would learn of it by gossip a little later, and publish its first
    ticks to nobody)."""
    argv = python_module(
        "services.estimator", *("--connect", cell.endpoint, "--connect", recorder, "--cell", cell.keys.cell)
    )
    return spawn("estimator", argv, echo=None)


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RecordedRun]:
    """One scripted clip fixing in P4 with sim, recorder and estimator as processes."""
    path = tmp_path_factory.mktemp("replay") / "run.cfxrec"
    # The real-time clock, as the cell runs: free-running, the sim ran ahead of an estimator
    # slowed by the recorder beside it, and the scripted insertion's 4 s of sim time ended
    # before the detachment came (online zeta (0, 1), once in a fresh-clone test run).
    cell = start_sim("--start-fixture", FIXTURE)
    keys = cell.keys
    try:
        with ZenohBus(BusConfig(connect=(cell.endpoint,))) as bus:
            assert bus.wait_alive(keys.alive("sim", "sim"), PROCESS_START_TIMEOUT_S), cell.sim.lines[-30:]
            # The recorder first: the replay can only reproduce an estimator whose every tick is recorded.
            recorder_endpoint = f"tcp/127.0.0.1:{free_port()}"
            recorder = start_recorder(cell, recorder_endpoint, path)
            estimator: Child | None = None
            try:
                alive = bus.wait_alive(keys.alive("recorder", "recorder"), PROCESS_START_TIMEOUT_S)
                assert alive, recorder.lines[-30:]
                estimator = start_estimator_to(cell, recorder_endpoint)
                alive = bus.wait_alive(keys.alive("estimator", "estimator"), PROCESS_START_TIMEOUT_S)
                assert alive, estimator.lines[-30:]
                zeta = Supervisor(bus, keys, FIXTURE).clip_fixing(params())
            finally:
                # The estimator first, so that its last status (its tick count) is recorded.
                if estimator is not None:
                    assert estimator.stop() == 0, "\n".join(estimator.lines[-30:])
                assert recorder.stop() == 0, "\n".join(recorder.lines[-30:])
    finally:
        assert cell.sim.stop() == 0, "\n".join(cell.sim.lines[-30:])
    yield RecordedRun(path, zeta, list(recorder.lines))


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


@pytest.mark.e2e
def test_a_recorded_clip_fixing_replays_bit_for_bit_with_the_online_events(recorded_run: RecordedRun) -> None:
    r = replay(recorded_run.path)
    print(json.dumps({k: v for k, v in r.to_json().items() if not k.startswith("events")}))
    assert recorded_run.zeta_online[:3] == (0, 1, 0)
    assert r.compared
    assert r.identical, mismatch_text(r)
    assert r.ticks_replayed > MIN_TICKS
    assert r.ticks_compared == r.ticks_online
    # The recording covers (nearly) every tick the estimator says it processed.
    # Not exactly: the recorder's own view of best-effort topics can miss the
    # first or last ticks on a loaded machine (seen once in a fresh-clone CI
    # run beside other test runs); bit identity above stays exact.
    assert r.online_status_ticks is not None
    assert r.ticks_compared + r.ticks_unpublished >= MIN_COVERAGE * r.online_status_ticks
    assert sum(r.inputs_from_online.values()) <= MAX_INPUTS_FROM_ONLINE * r.ticks_replayed
    assert r.events_replayed == r.events_online and r.events_online
    cci = [e for e in r.events_replayed if e.detector == "cci"]
    assert cci[-1].zeta[:3] == (0, 1, 0)
    assert r.zeta_per_attempt[1]["cci"][:3] == (0, 1, 0)
    assert r.truncated_bytes == 0 and r.bad_samples == 0


@pytest.mark.e2e
def test_the_recorder_logs_what_it_wrote_per_key_and_dropped_nothing(recorded_run: RecordedRun) -> None:
    keys = Keys(RecordReader(recorded_run.path).header.cell)
    text = "\n".join(recorded_run.recorder_lines)
    assert f"{keys.arm_state('left')}: " in text
    assert f"{keys.estimator_indicators()}: " in text
    assert "DROPPED" not in text


@pytest.mark.e2e
def test_the_replay_finds_one_changed_bit_in_one_recorded_indicator(
    recorded_run: RecordedRun, tmp_path: Path
) -> None:
    keys = Keys(RecordReader(recorded_run.path).header.cell)
    tampered = tmp_path / "tampered.cfxrec"
    seen: list[int] = []
    target: list[int] = []

    def bump_one(rec: Record) -> list[Record]:
        if rec.key != keys.estimator_indicators():
            return [rec]
        m = decode(rec.payload, Indicators)
        seen.append(m.seq)
        # well inside the run, and right after its predecessor (no gap to resolve)
        if target or len(seen) < MIN_TICKS or seen[-2] != m.seq - 1:
            return [rec]
        target.append(m.seq)
        bumped = float(np.nextafter(m.f_c_n, np.inf))  # the least change a float can make
        return [rec._replace(payload=encode(dataclasses.replace(m, f_c_n=bumped)))]

    rewrite(recorded_run.path, tampered, bump_one)
    assert target
    r = replay(tampered)
    assert not r.identical
    assert r.mismatch_count == 1
    (m,) = r.mismatches
    assert (m.seq, m.field) == (target[0], "f_c_n")
    assert m.online == float(np.nextafter(m.replayed, np.inf))


# --------------------------------------------------------------------------- in one process
# The estimator node and the recorder on the in-memory bus, on a synthetic run
# that the recorder sees whole; then the recording is edited to play what a
# recorder on a loaded network sees.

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
        node = EstimatorNode(est_bus, KEYS, EstimatorConfig())  # type: ignore[arg-type]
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
    for which, key in (("reflex", f"{KEYS.prefix}/estimator/reflex/*"), ("events", KEYS.estimator_events())):
        spy.subscribe_raw(key, lambda k, d, which=which: heard.append((which, decode(d, ContactEvent), d)))
    EstimatorNode(est_bus, KEYS, EstimatorConfig())  # type: ignore[arg-type]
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
