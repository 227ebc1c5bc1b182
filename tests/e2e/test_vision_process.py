"""The vision stub as its own process, fed by the sim's true cable shape over zenoh."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from common.bus import ZenohBus
from common.wire.messages import CableShape, SimStatus, encode
from services.launch.processes import Child, python_module, spawn
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, Cell, wait_for

pytestmark = pytest.mark.e2e

TICK_NS = 1_000_000
SHAPE_EVERY_TICKS = 17  # the sim's default 60 Hz: round(1 / (60 * 1 ms))
SHAPE_PERIOD_S = SHAPE_EVERY_TICKS * TICK_NS * 1e-9
RATE_HZ = 30.0
LATENCY_S = 0.050
NOISE_M = 0.002
MESSAGE_TIMEOUT_S = 30.0  # a failure bound on a loaded 2-core VM, not a speed requirement
FRAMES = 60  # two seconds of sim time at 30 Hz
FRAMES_AFTER_BAD = 15  # half a second of sim time
RATE_REL_TOL = 0.1  # frames per second of sim time, counted by sequence number
MIN_DELIVERED_FRACTION = 0.8  # a latest-value topic may drop under load
# A frame goes out with the first true shape at or after its slot, and the test
# may see one more true shape before the frame: its age against the newest true
# shape the test holds is the latency plus up to a frame and two shape periods.
AGE_MAX_S = LATENCY_S + 1 / RATE_HZ + 2 * SHAPE_PERIOD_S
NOISE_STD_REL_TOL = 0.2  # ~2000 coordinates per test: the sample std is within 3 %
NOISE_MAX_SIGMAS = 6.0  # no coordinate further from the truth


class Shapes:
    """True shapes and vision frames as they arrive (bus threads)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.truth: dict[int, CableShape] = {}
        self.newest_truth_ns = -1
        self.frames: list[CableShape] = []
        self.ages_s: list[float] = []  # newest true stamp seen minus the frame's stamp, at its arrival

    def on_truth(self, msg: CableShape) -> None:
        with self.lock:
            self.truth[msg.stamp_ns] = msg
            self.newest_truth_ns = max(self.newest_truth_ns, msg.stamp_ns)

    def on_frame(self, msg: CableShape) -> None:
        with self.lock:
            self.frames.append(msg)
            if self.newest_truth_ns >= 0:
                self.ages_s.append((self.newest_truth_ns - msg.stamp_ns) * 1e-9)

    def n_frames(self) -> int:
        with self.lock:
            return len(self.frames)


def listen(bus: ZenohBus, cell: Cell) -> Shapes:
    shapes = Shapes()
    bus.subscribe(cell.keys.sim_shape(), shapes.on_truth, expect=CableShape)
    bus.subscribe(cell.keys.vision_shape(), shapes.on_frame, expect=CableShape)
    return shapes


@pytest.fixture
def vision_factory() -> Iterator[Callable[..., Child]]:
    """Start ``clipfix-vision`` against a cell; stopped (SIGTERM, exit code 0) after the test."""
    started: list[Child] = []

    def make(cell: Cell, *args: str) -> Child:
        argv = python_module("services.vision", "--connect", cell.endpoint, "--cell", cell.keys.cell, *args)
        child = spawn("vision", argv, echo=None)
        started.append(child)
        return child

    yield make
    for child in started:
        code = child.stop()
        assert code == 0, f"vision exited with {code}:\n" + "\n".join(child.lines[-30:])


def start_vision(vision_factory: Callable[..., Child], bus: ZenohBus, cell: Cell) -> Child:
    vision = vision_factory(cell)
    if not bus.wait_alive(cell.keys.alive("vision", "vision"), PROCESS_START_TIMEOUT_S):
        pytest.fail("the vision never declared its liveliness token:\n" + "\n".join(vision.lines[-30:]))
    return vision


def test_the_sim_publishes_the_true_cable_shape_at_60_hz_of_sim_time(sim_factory, bus_to) -> None:
    cell = sim_factory()
    bus = bus_to(cell)
    shapes = listen(bus, cell)
    wait_for(lambda: len(shapes.truth) >= 30, MESSAGE_TIMEOUT_S, "half a second of true shapes")
    with shapes.lock:
        truth = sorted(shapes.truth.values(), key=lambda m: m.stamp_ns)
    stamps = np.array([m.stamp_ns for m in truth])
    seqs = np.array([m.seq for m in truth])
    assert np.all(stamps % (SHAPE_EVERY_TICKS * TICK_NS) == 0)
    assert np.all(np.diff(stamps) == SHAPE_EVERY_TICKS * TICK_NS * np.diff(seqs))
    assert all(m.source == "sim" and m.noise_m == 0.0 for m in truth)
    points = truth[-1].points
    assert points.shape[0] >= 2 and np.isfinite(points).all()
    assert np.all(np.abs(points[:, 2]) < 1.0)  # on the board, in metres


def test_vision_frames_come_at_30_hz_of_sim_time_50_ms_late_and_near_the_truth(
    sim_factory, bus_to, vision_factory
) -> None:
    cell = sim_factory("--clock", "free")  # faster than real time: the vision paces on sim time
    bus = bus_to(cell)
    shapes = listen(bus, cell)
    start_vision(vision_factory, bus, cell)
    wait_for(lambda: shapes.n_frames() >= FRAMES, MESSAGE_TIMEOUT_S, f"{FRAMES} vision frames")
    with shapes.lock:
        frames = list(shapes.frames)
        ages = np.array(shapes.ages_s)
        truth = dict(shapes.truth)

    assert all(f.source == "vision" and f.noise_m == pytest.approx(NOISE_M) for f in frames)
    seqs = np.array([f.seq for f in frames])
    stamps_s = np.array([f.stamp_ns for f in frames]) * 1e-9
    assert np.all(np.diff(seqs) > 0) and np.all(np.diff(stamps_s) > 0)
    assert (len(seqs) - 1) / (seqs[-1] - seqs[0]) > MIN_DELIVERED_FRACTION
    rate_hz = (seqs[-1] - seqs[0]) / (stamps_s[-1] - stamps_s[0])
    assert rate_hz == pytest.approx(RATE_HZ, rel=RATE_REL_TOL)

    # Every frame shows a shape the sim published, stamped with its sim time.
    assert all(f.stamp_ns % (SHAPE_EVERY_TICKS * TICK_NS) == 0 for f in frames)
    print(f"vision: {rate_hz:.2f} Hz of sim time, age p50 {np.median(ages) * 1e3:.1f} ms")
    assert LATENCY_S <= np.median(ages) <= AGE_MAX_S
    assert np.all(ages >= LATENCY_S - SHAPE_PERIOD_S)  # the test may see a frame before its trigger

    matched = [(f, truth[f.stamp_ns]) for f in frames if f.stamp_ns in truth]
    assert len(matched) > MIN_DELIVERED_FRACTION * len(frames)
    errors = np.concatenate([f.points - t.points for f, t in matched])
    assert np.abs(errors).max() < NOISE_MAX_SIGMAS * NOISE_M
    assert errors.std() == pytest.approx(NOISE_M, rel=NOISE_STD_REL_TOL)


def test_the_vision_skips_bad_samples_and_keeps_publishing(sim_factory, bus_to, vision_factory) -> None:
    cell = sim_factory()
    bus = bus_to(cell)
    shapes = listen(bus, cell)
    vision = start_vision(vision_factory, bus, cell)
    wait_for(lambda: shapes.n_frames() >= 3, MESSAGE_TIMEOUT_S, "the first vision frames")
    wrong_kind = SimStatus(
        stamp_ns=0, seq=0, level="info", code="x", arm="", field="", message="", mp_id=0, wall_ns=0
    )
    wrong_source = CableShape(stamp_ns=0, seq=0, source="vision", points_m=np.zeros(6), noise_m=0, wall_ns=0)
    for payload in (b"\xc1 not msgpack", encode(wrong_kind), encode(wrong_source)):
        bus.put_raw(cell.keys.sim_shape(), payload)
    enough = shapes.n_frames() + FRAMES_AFTER_BAD
    wait_for(lambda: shapes.n_frames() >= enough, MESSAGE_TIMEOUT_S, "frames after the bad samples")
    assert vision.alive()
    wait_for(lambda: any("from 'vision'" in line for line in vision.lines), MESSAGE_TIMEOUT_S, "its warning")
    assert vision.stop() == 0
    [last] = [line for line in vision.lines if "stopped:" in line]
    assert " bad=3 " in last, last


@pytest.mark.parametrize(
    ("module", "args", "message"),
    [
        ("services.vision", ["--noise-mm", "-1"], "clipfix-vision: noise_m=-0.001 is invalid"),
        ("services.vision", ["--latency-ms", "5000"], "clipfix-vision: latency_s=5.0 is invalid"),
        ("services.sim", ["--shape-hz", "-1"], "clipfix-sim: shape_hz=-1.0 is invalid"),
        ("services.sim", ["--shape-hz", "2000"], "clipfix-sim: shape_hz=2000.0 is invalid"),
        ("services.sim", ["--truth-hz", "nan"], "clipfix-sim: truth_hz=nan is invalid"),
        ("services.sim", ["--cpu", "-1"], "clipfix-sim: cpu=-1 is invalid"),
        ("services.sim", ["--cpu", "4096"], "clipfix-sim: cpu=4096 is invalid"),
        ("services.sim", ["--pacing", "nap"], "--pacing: invalid choice: 'nap'"),
        ("services.estimator", ["--log-level", "loud"], "--log-level: invalid choice: 'LOUD'"),
        ("services.supervisor", ["status", "--log-level", "loud"], "--log-level: invalid choice: 'LOUD'"),
    ],
)
def test_a_bad_argument_stops_the_process_with_exit_code_2_and_a_reason(
    module: str, args: list[str], message: str
) -> None:
    out = subprocess.run([sys.executable, "-m", module, *args], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert message in out.stderr
