"""The vision stub's core against a slow reference, and its process shell on an in-memory bus."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from common.bus import InMemoryBus
from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.messages import CableShape, ClockAck, encode
from services.core.vision import VisionConfig, VisionFrame, VisionStub
from services.vision.node import VisionNode

SHAPE_PERIOD_S = 0.017  # the sim's true shape: every 17 ticks of 1 ms
N_POINTS = 13
NOISE_STD_REL_TOL = 0.10  # sample std within 10 % of the configured noise
KEYS = Keys("unit")


def true_points(stamp_s: float) -> np.ndarray:
    """A (N, 3) shape that moves with time, so stamps can be told apart by the points."""
    x = np.linspace(0.0, 0.12, N_POINTS)
    return np.stack([x, np.full(N_POINTS, stamp_s), 0.1 + 0.01 * np.sin(x + stamp_s)], axis=1)


def stamps(duration_s: float, period_s: float = SHAPE_PERIOD_S, t0_s: float = 0.0) -> list[float]:
    return [t0_s + i * period_s for i in range(1, int(duration_s / period_s) + 1)]


def run(stub: VisionStub, inputs: list[float]) -> list[VisionFrame]:
    """Feed shapes as the process does: each arrival is also the new sim time."""
    frames = []
    for t in inputs:
        stub.observe(t, true_points(t))
        frames += stub.due(t)
    return frames


def reference(config: VisionConfig, inputs: list[float]) -> list[tuple[float, float]]:
    """(slot_s, stamp_s) of every frame, by brute force over all inputs seen so far."""
    out = []
    seen: list[float] = []
    next_k = None
    for t in inputs:
        seen.append(t)
        if next_k is None:
            next_k = math.floor(t * config.rate_hz) + 1
        while next_k / config.rate_hz <= t:
            slot = next_k / config.rate_hz
            old_enough = [s for s in seen if s <= slot - config.latency_s]
            if old_enough:
                out.append((slot, max(old_enough)))
            next_k += 1
    return out


def stub(**kw: float) -> VisionStub:
    return VisionStub(VisionConfig(**kw), np.random.default_rng(7))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- rate and latency


def test_frames_come_at_30_hz_of_sim_time() -> None:
    frames = run(stub(), stamps(10.0))
    slots = np.array([f.slot_s for f in frames])
    assert np.allclose(np.diff(slots), 1 / 30)
    assert len(frames) == pytest.approx(30 * (10.0 - 0.05), abs=2)


def test_each_frame_shows_the_newest_shape_at_least_the_latency_old() -> None:
    config = VisionConfig()
    inputs = stamps(5.0)
    frames = run(VisionStub(config, np.random.default_rng(0)), inputs)
    assert [(f.slot_s, f.stamp_s) for f in frames] == reference(config, inputs)
    assert all(f.stamp_s <= f.slot_s - config.latency_s for f in frames)
    ages = np.array([f.slot_s - f.stamp_s for f in frames])
    assert ages.max() < config.latency_s + SHAPE_PERIOD_S


def test_frames_are_stamped_with_the_observation_time_of_the_shape_they_show() -> None:
    for f in run(stub(noise_m=0.0), stamps(2.0)):
        assert np.array_equal(f.points_m, true_points(f.stamp_s))


def test_irregular_input_and_other_rates_agree_with_the_reference() -> None:
    rng = np.random.default_rng(3)
    inputs = list(np.cumsum(rng.uniform(0.001, 0.08, 400)) + 12.3)
    for rate_hz, latency_s in [(30.0, 0.05), (7.5, 0.0), (100.0, 0.2)]:
        config = VisionConfig(rate_hz=rate_hz, latency_s=latency_s, max_burst=10_000)
        frames = run(VisionStub(config, np.random.default_rng(0)), inputs)
        assert [(f.slot_s, f.stamp_s) for f in frames] == reference(config, inputs), (rate_hz, latency_s)


def test_no_frame_before_a_shape_is_old_enough() -> None:
    s = stub(latency_s=0.09)
    s.observe(1.0, true_points(1.0))
    assert s.due(1.09) == []
    assert s.empty_slots == 2  # slots 1.033 and 1.067 s
    [frame] = s.due(1.11)
    assert frame.stamp_s == 1.0 and frame.slot_s == pytest.approx(1.1)


def test_a_long_gap_in_sim_time_yields_at_most_max_burst_frames_and_counts_the_rest() -> None:
    s = stub(max_burst=5)
    s.observe(0.0, true_points(0.0))
    s.observe(10.0, true_points(10.0))
    frames = s.due(10.0)
    assert len(frames) == 5
    assert s.skipped_slots == 300 - 5
    assert frames[-1].slot_s == pytest.approx(10.0)


def test_time_going_backwards_restarts_the_stub() -> None:
    s = stub()
    run(s, stamps(1.0, t0_s=50.0))
    frames = run(s, stamps(1.0))  # the sim restarted at 0
    assert s.resets == 1
    assert frames and all(f.stamp_s < 1.0 and f.slot_s < 1.1 for f in frames)


def test_the_same_seed_gives_the_same_frames() -> None:
    a = run(stub(), stamps(1.0))
    b = run(stub(), stamps(1.0))
    assert all(np.array_equal(x.points_m, y.points_m) for x, y in zip(a, b, strict=True))


# --------------------------------------------------------------------------- noise


def test_the_noise_is_gaussian_per_coordinate_with_the_configured_deviation() -> None:
    noise_m = 0.002
    s = stub(noise_m=noise_m)
    frames = run(s, stamps(40.0))
    errors = np.concatenate([f.points_m - true_points(f.stamp_s) for f in frames])
    assert errors.size > 10_000
    assert abs(errors.std() - noise_m) < NOISE_STD_REL_TOL * noise_m
    assert np.allclose(errors.mean(axis=0), 0.0, atol=4 * noise_m / math.sqrt(len(errors)))
    for axis in range(3):  # every coordinate gets noise
        assert abs(errors[:, axis].std() - noise_m) < NOISE_STD_REL_TOL * noise_m
    # independent coordinates: no correlation between x and y errors
    assert abs(np.corrcoef(errors[:, 0], errors[:, 1])[0, 1]) < 0.05


def test_zero_noise_gives_the_exact_points() -> None:
    frames = run(stub(noise_m=0.0), stamps(1.0))
    assert frames
    for f in frames:
        assert np.array_equal(f.points_m, true_points(f.stamp_s))


def test_a_frame_is_the_callers_to_change() -> None:
    s = stub(noise_m=0.0)
    given = true_points(0.0)
    s.observe(0.0, given)
    given[:] = 1.0  # the stub took a copy
    first, second = s.due(0.11)
    first.points_m[:] = 0.0  # and hands out copies
    assert np.array_equal(second.points_m, true_points(0.0))
    assert np.array_equal(s.due(0.2)[0].points_m, true_points(0.0))


# --------------------------------------------------------------------------- memory


def test_memory_stays_bounded_by_what_the_latency_needs() -> None:
    s = stub()
    run(s, stamps(60.0))
    c = VisionConfig()
    # the shapes newer than the last slot's cutoff, and the one that slot showed
    assert s.buffered <= math.ceil((c.latency_s + 1 / c.rate_hz) / SHAPE_PERIOD_S) + 1


def test_memory_stays_bounded_by_max_buffered_when_no_frame_is_asked_for() -> None:
    s = stub(max_buffered=8)
    for t in stamps(10.0):
        s.observe(t, true_points(t))
    assert s.buffered == 8


# --------------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    ("name", "value", "valid"),
    [
        ("rate_hz", 0.0, "must be within (0, 1000] Hz"),
        ("rate_hz", float("nan"), "must be within (0, 1000] Hz"),
        ("rate_hz", 5000.0, "must be within (0, 1000] Hz"),
        ("noise_m", -0.001, "must be within [0, 0.1] m"),
        ("noise_m", float("inf"), "must be within [0, 0.1] m"),
        ("latency_s", -0.01, "must be within [0, 1] s"),
        ("latency_s", 2.0, "must be within [0, 1] s"),
        ("max_buffered", 0, "must be an integer within [1, 100000]"),
        ("max_burst", 2.5, "must be an integer within [1, 10000]"),
    ],
)
def test_a_bad_parameter_is_refused_with_its_value_and_valid_range(
    name: str, value: object, valid: str
) -> None:
    with pytest.raises(ConfigError) as err:
        VisionConfig(**{name: value})  # type: ignore[arg-type]
    assert str(err.value) == f"{name}={value!r} is invalid: {valid}"


def test_points_that_are_not_n_by_3_are_refused() -> None:
    with pytest.raises(ValueError, match=r"points_m: expected shape \(N, 3\)"):
        stub().observe(0.0, np.zeros((4, 2)))


def test_the_core_imports_none_of_zenoh_msgpack_or_mujoco() -> None:
    # tests/unit/test_core_purity.py does this for the other cores
    forbidden = ["zenoh", "msgpack", "mujoco"]
    code = f"import sys, services.core.vision; print(','.join(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


# --------------------------------------------------------------------------- the process shell


def sim_shape(stamp_s: float, seq: int, source: str = "sim") -> CableShape:
    return CableShape(
        stamp_ns=round(stamp_s * 1e9),
        seq=seq,
        source=source,
        points_m=true_points(stamp_s).reshape(-1),
        noise_m=0.0,
        wall_ns=0,
    )


def test_the_node_turns_sim_shapes_into_vision_frames_and_skips_bad_samples() -> None:
    with InMemoryBus() as bus:
        out: list[CableShape] = []
        bus.subscribe(KEYS.vision_shape(), out.append, expect=CableShape)
        node = VisionNode(bus, KEYS, VisionStub(VisionConfig(noise_m=0.0), np.random.default_rng(0)))
        pub = bus.publisher(KEYS.sim_shape())
        bus.put_raw(KEYS.sim_shape(), b"\xc1 not msgpack")
        bus.put_raw(KEYS.sim_shape(), encode(sim_shape(0.0, 0, source="vision")))
        sent = {}
        for i, t in enumerate(stamps(1.0)):
            shape = sim_shape(t, i)
            sent[shape.stamp_ns] = shape
            pub.put(shape)
        node.close()
        assert node.bad_samples == 2
        expected = reference(VisionConfig(), stamps(1.0))
        assert len(out) == len(expected) > 20
        assert [m.seq for m in out] == list(range(1, len(expected) + 1))
        for m in out:
            assert m.source == "vision" and m.noise_m == 0.0
            assert np.array_equal(m.points_m, sent[m.stamp_ns].points_m)


def test_in_lockstep_the_node_acks_each_sim_shape_after_its_frames_counting_them() -> None:
    with InMemoryBus() as bus:
        order: list[tuple[str, int, int]] = []  # ("frame", seq, 0) or ("ack", shape seq, frames counted)
        bus.subscribe(KEYS.vision_shape(), lambda m: order.append(("frame", m.seq, 0)), expect=CableShape)
        bus.subscribe(
            KEYS.clock_ack("vision"), lambda m: order.append(("ack", m.seq, m.sent)), expect=ClockAck
        )
        token = KEYS.alive("clock", "vision")
        node = VisionNode(
            bus, KEYS, VisionStub(VisionConfig(noise_m=0.0), np.random.default_rng(0)), lockstep=True
        )
        assert bus.alive_now(token) == {token}
        pub = bus.publisher(KEYS.sim_shape())
        inputs = stamps(1.0)
        for i, t in enumerate(inputs, start=1):
            pub.put(sim_shape(t, i))
        node.close()
        assert bus.alive_now(token) == set()
    acks = [(seq, sent) for kind, seq, sent in order if kind == "ack"]
    assert [seq for seq, _ in acks] == list(range(1, len(inputs) + 1))  # every shape, once, in order
    frames = 0
    for kind, _, sent in order:  # each ack counts exactly the frames that went out before it
        if kind == "frame":
            frames += 1
        else:
            assert sent == frames
    assert frames == len(reference(VisionConfig(), inputs)) > 20
