"""MCAP records of a real cell: ``clipfix-launch --fast`` on one fixture, recorded by three recorders
(.cfxrec, MCAP, MCAP SIGKILLed mid-run); the export and the live MCAP hold every key, read back
with the ``mcap`` package's own reader, and replay as the .cfxrec does."""

from __future__ import annotations

import collections
import json
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from common.bus import BusConfig, ZenohBus
from common.wire import foxglove
from common.wire.keys import Keys
from common.wire.messages import decode, message_kinds
from common.wire.record import RecordReader
from common.wire.record_mcap import (
    KEY_META,
    VIEW_META,
    VIEW_SCENE_TOPIC,
    VIEW_TF_TOPIC,
    McapRecordReader,
    topic_of,
)
from common.wire.records import open_record
from services.launch.processes import Child, free_port, python_module, spawn
from services.recorder.node import SYNC_PERIOD_S
from services.tools.replay import replay
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S
from tests.e2e.test_launch import ROUTE_TIMEOUT_S
from tests.scenes import ONE_FIXTURE_SCENE

pytestmark = pytest.mark.e2e

CELL = "e2e-mcap"
KILL_AFTER_BYTES = 500_000  # on disk before the third recorder is SIGKILLed (a few seconds) [bytes]
POLL_S = 0.2  # how often the test looks at the growing file [s]
EXIT_TIMEOUT_S = 10.0
# On top of the recorder's SYNC_PERIOD_S, for a loaded machine (as in test_recorder_process) [s].
SLOW_MACHINE_MARGIN_S = 1.0
# Every message kind but the gripper's, which this route never sends (the hands keep their
# grasp at one fixture), and the message tests' own kind, registered when they are imported.
KINDS_OF_A_ROUTE = set(message_kinds()) - {"gripper_command", "test_polyline"}


@dataclass
class Recorded:
    cfxrec: Path
    mcap: Path  # recorded live as MCAP
    killed: Path  # recorded live as MCAP, SIGKILLed mid-run
    killed_ns: int  # time.monotonic_ns() when it was killed [ns]
    launch_code: int
    launch_lines: list[str]


def recorder(endpoint: str, out: Path, *extra: str) -> Child:
    # Each listens too: the estimator learns of it by gossip and sends it its indicators directly.
    listen = f"tcp/127.0.0.1:{free_port()}"
    argv = python_module(
        "services.recorder",
        "--connect",
        endpoint,
        "--listen",
        listen,
        "--cell",
        CELL,
        "--out",
        str(out),
        *extra,
    )
    return spawn("recorder", argv, echo=None)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Recorded]:
    d = tmp_path_factory.mktemp("mcap")
    (d / "p4.toml").write_text(ONE_FIXTURE_SCENE)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = python_module(
        "services.launch",
        "--fast",
        "--json",
        "--scene",
        str(d / "p4.toml"),
        "--listen",
        endpoint,
        "--cell",
        CELL,
    )
    launcher = spawn("launch", argv, echo=None)
    children: list[Child] = []
    killed_ns = 0
    try:
        keys = Keys(CELL)
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            assert bus.wait_alive(keys.alive("sim", "sim"), PROCESS_START_TIMEOUT_S), launcher.lines[-30:]
            children = [
                recorder(endpoint, d / "run.cfxrec"),
                recorder(endpoint, d / "live.dat", "--format", "mcap"),  # the flag, not the suffix
                recorder(endpoint, d / "killed.mcap"),
            ]
            deadline = time.monotonic() + ROUTE_TIMEOUT_S
            while launcher.alive():
                assert time.monotonic() < deadline, "the route never ended"
                killed = d / "killed.mcap"
                if children[2].alive() and killed.exists() and killed.stat().st_size >= KILL_AFTER_BYTES:
                    killed_ns = time.monotonic_ns()  # the clock the recorder stamps recv_ns with
                    children[2].signal_group(signal.SIGKILL)
                    children[2].popen.wait(EXIT_TIMEOUT_S)
                time.sleep(POLL_S)
        code = launcher.stop()
        for child in children[:2]:
            assert child.stop() == 0, "\n".join(child.lines[-30:])
        assert children[2].returncode == -signal.SIGKILL, "the route ended before the kill"
    finally:
        for child in [launcher, *children]:
            child.stop()
    yield Recorded(d / "run.cfxrec", d / "live.dat", d / "killed.mcap", killed_ns, code, list(launcher.lines))


@pytest.fixture(scope="module")
def exported(recorded: Recorded) -> Path:
    out = recorded.cfxrec.with_suffix(".mcap")
    done = subprocess.run(
        python_module("services.tools.record", "export", str(recorded.cfxrec), "--mcap", str(out)),
        capture_output=True,
        text=True,
        timeout=PROCESS_START_TIMEOUT_S,
    )
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    return out


def counts_by_key(path: Path) -> collections.Counter[str]:
    return collections.Counter(r.key for r in RecordReader(path))


def mcap_counts(path: Path) -> tuple[collections.Counter[str], dict[str, set[str]], Any]:
    """Messages per bus key and the schemas of each topic, read with the mcap package's reader."""
    counts: collections.Counter[str] = collections.Counter()
    schemas: dict[str, set[str]] = collections.defaultdict(set)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            json.loads(message.data)
            schemas[channel.topic].add(schema.name if schema else "")
            if KEY_META in channel.metadata:
                counts[channel.metadata[KEY_META]] += 1
            else:
                assert channel.metadata.get(VIEW_META) == "true", channel
        f.seek(0)
        summary = make_reader(f).get_summary()
    return counts, schemas, summary


def test_every_channel_of_the_export_holds_as_many_messages_as_its_key_in_the_cfxrec(
    recorded: Recorded, exported: Path
) -> None:
    assert recorded.launch_code == 0, "\n".join(recorded.launch_lines[-30:])
    expected = counts_by_key(recorded.cfxrec)
    counts, schemas, summary = mcap_counts(exported)
    assert counts == expected
    # the summary's own statistics say the same, channel by channel
    per_topic: collections.Counter[str] = collections.Counter()
    for cid, channel in summary.channels.items():
        if KEY_META in channel.metadata:
            per_topic[channel.metadata[KEY_META]] += summary.statistics.channel_message_counts.get(cid, 0)
    assert per_topic == expected
    # a schema per kind, named after it; nothing needed base64
    kinds = {name.removeprefix("clipfix.") for topic, names in schemas.items() for name in names}
    assert kinds >= KINDS_OF_A_ROUTE, KINDS_OF_A_ROUTE - kinds
    assert "clipfix.raw" not in {n for names in schemas.values() for n in names}
    assert {topic_of(k) for k in expected} <= set(schemas)


def test_the_export_draws_both_hands_and_both_cables_for_foxglove_s_3d_panel(exported: Path) -> None:
    keys = Keys(CELL)
    with open(exported, "rb") as f:
        docs = [
            (channel.topic, json.loads(message.data))
            for _, channel, message in make_reader(f).iter_messages(topics=[VIEW_TF_TOPIC, VIEW_SCENE_TOPIC])
        ]
    frames = {doc["child_frame_id"] for topic, doc in docs if topic == VIEW_TF_TOPIC}
    assert frames == {foxglove.hand_frame("left"), foxglove.hand_frame("right")}
    entities = {e["id"] for topic, doc in docs if topic == VIEW_SCENE_TOPIC for e in doc["entities"]}
    assert entities == {"hand/left", "hand/right", "cable/sim", "cable/vision"}
    hands = [doc for topic, doc in docs if topic == VIEW_TF_TOPIC]
    states = sum(1 for r in RecordReader(exported.with_suffix(".cfxrec")) if r.key == keys.arm_state("left"))
    assert 0 < len(hands) < states  # decimated: at most every 20 ms of sim time per hand


def test_a_replay_of_the_export_gives_the_replay_of_the_cfxrec_field_for_field(
    recorded: Recorded, exported: Path
) -> None:
    original, again = (replay(p).to_json() for p in (recorded.cfxrec, exported))
    print(json.dumps({k: v for k, v in original.items() if not k.startswith("events")}))
    assert original["compared"] and original["ticks_replayed"] > 0
    for doc in (original, again):  # what depends on the file's name and the machine's speed
        del doc["path"], doc["wall_s"]
        doc["throughput"] = {k: v for k, v in doc["throughput"].items() if not k.endswith("s")}
    assert again == original
    # the samples themselves, byte for byte and in order
    assert list(open_record(exported)) == list(open_record(recorded.cfxrec))


def test_the_live_mcap_recorder_wrote_every_key_and_its_file_replays(recorded: Recorded) -> None:
    counts, _, summary = mcap_counts(recorded.mcap)
    assert set(counts) == set(counts_by_key(recorded.cfxrec))
    reader = open_record(recorded.mcap)
    records = list(reader)
    assert isinstance(reader, McapRecordReader) and reader.finished and reader.truncated_bytes == 0
    assert (
        len(records)
        == sum(counts.values())
        == summary.statistics.message_count
        - sum(
            n
            for cid, n in summary.statistics.channel_message_counts.items()
            if VIEW_META in summary.channels[cid].metadata
        )
    )
    r = replay(recorded.mcap)
    assert r.compared and r.ticks_replayed > 0 and r.bad_samples == 0


def test_a_sigkilled_mcap_recorder_leaves_a_file_that_reads_up_to_its_last_sync(recorded: Recorded) -> None:
    reader = open_record(recorded.killed)
    records = list(reader)  # the chunk the kill cut is logged and ignored
    assert isinstance(reader, McapRecordReader) and not reader.finished
    assert records
    for r in records[-100:]:
        decode(r.payload)
    missing_s = (recorded.killed_ns - records[-1].recv_ns) / 1e9
    assert 0.0 <= missing_s <= SYNC_PERIOD_S + SLOW_MACHINE_MARGIN_S, missing_s
    done = subprocess.run(
        python_module("services.tools.replay", str(recorded.killed)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode in (0, 1) and "Traceback" not in done.stderr, done.stderr
