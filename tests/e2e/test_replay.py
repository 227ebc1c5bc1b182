"""Recording and replay: sim, estimator and recorder as processes; the recording replays bit for bit."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from common.bus import BusConfig, ZenohBus
from common.wire.keys import Keys
from common.wire.messages import Indicators, decode, encode
from common.wire.record import Record, RecordReader
from services.launch.processes import Child, free_port, python_module, spawn
from services.tools.replay import replay
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, Cell, start_sim
from tests.e2e.test_estimator_process import Supervisor, params
from tests.integration.test_replay import mismatch_text, rewrite

pytestmark = pytest.mark.e2e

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


def test_a_recorded_clip_fixing_replays_bit_for_bit_with_the_online_events(recorded_run: RecordedRun) -> None:
    r = replay(recorded_run.path)
    print(json.dumps({k: v for k, v in r.to_json().items() if not k.startswith("events")}))
    # What the cell did is the wall clock's (a slow machine may see the detachment late, or the
    # rear wall after it: tests/e2e/test_estimator_process.py judges that); what the replay
    # makes of the recording is not. The run established contact, so there are events to replay.
    online = recorded_run.zeta_online
    assert online[:2] == (0, 1), online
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
    # The replay ends where the online estimator did; the scripted supervisor stopped listening a
    # little before the estimator stopped, so what it saw is a prefix of the replay's zeta.
    cci = [e for e in r.events_replayed if e.detector == "cci"]
    assert cci[-1].zeta[: len(online)] == online
    assert r.zeta_per_attempt[1]["cci"][: len(online)] == online
    assert r.truncated_bytes == 0 and r.bad_samples == 0


def test_the_recorder_logs_what_it_wrote_per_key_and_dropped_nothing(recorded_run: RecordedRun) -> None:
    keys = Keys(RecordReader(recorded_run.path).header.cell)
    text = "\n".join(recorded_run.recorder_lines)
    assert f"{keys.arm_state('left')}: " in text
    assert f"{keys.estimator_indicators()}: " in text
    assert "DROPPED" not in text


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
