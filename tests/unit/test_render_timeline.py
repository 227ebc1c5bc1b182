"""services.tools.render.timeline: which recorded samples each rendered picture shows."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from common.errors import ConfigError
from common.wire.keys import Keys
from common.wire.messages import ArmState, CableShape, ClipTruth, MPContext, encode
from common.wire.record import RecordWriter
from services.tools.render.timeline import ARMS, Window, frames, open_run, scan, window

CELL = "cell0"
KEYS = Keys(CELL)
TICK_NS = 1_000_000
SHAPE_EVERY = 17  # ticks, as the sim's 60 Hz on a 1 ms tick
TRUTH_EVERY = 10
TICKS = 2000
P2_FROM = 800  # the tick whose MP context first names P2
POCKET_FROM = 1500  # the first tick whose truth has the cable in P2's pocket
POINTS = 9


def arm_state(seq: int, arm: str) -> ArmState:
    q = np.full(7, seq * 1e-4)  # the tick, readable back from the pose
    return ArmState(
        stamp_ns=seq * TICK_NS,
        seq=seq,
        arm=arm,
        q_rad=q,
        dq_rad_s=np.zeros(7),
        tau_J_Nm=np.zeros(7),
        O_T_EE=np.eye(4).reshape(-1, order="F"),
        O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.zeros(6),
        O_F_ff_K=np.zeros(6),
        control_command_success_rate=1.0,
        mp_id=1,
        grasping=True,
        wall_ns=seq,
    )


def shape(seq: int, stamp_ns: int, source: str = "sim") -> CableShape:
    pts = np.zeros((POINTS, 3))
    pts[:, 0] = np.linspace(0.0, 0.12, POINTS)
    pts[:, 2] = stamp_ns * 1e-12  # moves with time
    return CableShape(
        stamp_ns=stamp_ns, seq=seq, source=source, points_m=pts.reshape(-1), noise_m=0.0, wall_ns=0
    )


def context(seq: int, fixture: str, mp: str) -> MPContext:
    return MPContext(
        stamp_ns=0,  # a scripted commander's context may carry no sim time: spans go by record order
        seq=seq,
        commander="test",
        mp_id=seq,
        mp_name=mp,
        attempt=1,
        fixture=fixture,
        frame_pos_m=np.zeros(3),
        frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        wall_ns=0,
    )


def truth(seq: int) -> ClipTruth:
    inside = seq >= POCKET_FROM
    n = 4
    return ClipTruth(
        stamp_ns=seq * TICK_NS,
        seq=seq,
        clips=("P1", "P2", "P3", "P4"),
        touching_opening=np.zeros(n, bool),
        touching_base=np.zeros(n, bool),
        in_pocket=np.array([False, inside, False, False]),
        at_rear_wall=np.zeros(n, bool),
        force_n=np.zeros(n),
        resist_y_n=np.zeros(n),
    )


def write_run(
    path: Path, *, ticks: int = TICKS, arms: tuple[str, ...] = ARMS, shapes: bool = True, restart_at: int = -1
) -> Path:
    """A run as the sim publishes it: per tick the shape and truth when due, then each arm's state.

    ``restart_at``: the tick at which the sim starts again from time 0 (a new epoch).
    """
    with RecordWriter(path, CELL) as w:
        w.write(KEYS.supervisor_context(), encode(context(1, "P1", "track")), 0)
        for tick in range(ticks):
            seq = tick if restart_at < 0 or tick < restart_at else tick - restart_at
            if tick == P2_FROM:
                w.write(KEYS.supervisor_context(), encode(context(2, "P2", "contact")), tick)
            if shapes and seq % SHAPE_EVERY == 0:
                w.write(KEYS.sim_shape(), encode(shape(seq // SHAPE_EVERY, seq * TICK_NS)), tick)
                w.write(KEYS.vision_shape(), encode(shape(seq, seq * TICK_NS, "vision")), tick)
            if seq % TRUTH_EVERY == 0:
                w.write(KEYS.sim_truth(), encode(truth(seq)), tick)
            for a in arms:
                w.write(KEYS.arm_state(a), encode(arm_state(seq, a)), tick)
    return path


@pytest.fixture(scope="module")
def run_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_run(tmp_path_factory.mktemp("render") / "run.cfxrec")


def reference_pictures(shape_ns: list[int], fps: float) -> list[tuple[int, int]]:
    """(shape time [ns], frames it fills), the slow way: each frame time's first shape at or after it."""
    t0, last = shape_ns[0], shape_ns[-1]
    frame_ns = []
    k = 0
    while t0 + round(k * 1e9 / fps) <= last:
        frame_ns.append(t0 + round(k * 1e9 / fps))
        k += 1
    shown = [min(s for s in shape_ns if s >= t) for t in frame_ns]
    out: list[tuple[int, int]] = []
    for s in shown:
        if out and out[-1][0] == s:
            out[-1] = (s, out[-1][1] + 1)
        else:
            out.append((s, 1))
    return out


def shape_times(ticks: int = TICKS) -> list[int]:
    """The true shapes a picture can show: tick 0's has no arm state before it."""
    return [t * TICK_NS for t in range(SHAPE_EVERY, ticks, SHAPE_EVERY)]


@pytest.mark.parametrize("fps", [10.0, 30.0, 59.0, 120.0])
def test_each_picture_is_the_first_true_shape_at_or_after_its_frame_times(run_path: Path, fps: float) -> None:
    run = open_run(run_path)
    got = [(round(f.t_s * 1e9), f.repeat) for f in frames(run, window(scan(run), None, None, None), fps)]
    assert got == reference_pictures(shape_times(), fps)


def test_above_the_shape_rate_a_picture_fills_several_frames_and_the_timing_is_kept(run_path: Path) -> None:
    run = open_run(run_path)
    pics = list(frames(run, window(scan(run), None, None, None), 120.0))
    duration_s = pics[-1].t_s - pics[0].t_s
    assert max(p.repeat for p in pics) >= 2
    assert sum(p.repeat for p in pics) == pytest.approx(duration_s * 120.0, abs=2)


def test_the_arms_are_posed_from_their_latest_states_before_the_shape(run_path: Path) -> None:
    run = open_run(run_path)
    for f in frames(run, Window(), 30.0):
        tick = round(f.t_s * 1e9 / TICK_NS)
        # The sim publishes a tick's shape before its states: the latest state is the tick before.
        for a in ARMS:
            assert f.q_rad[a] == pytest.approx(np.full(7, (tick - 1) * 1e-4)) or tick == 0
        assert f.cable_m.shape == (POINTS, 3)
        assert f.cable_m[0, 2] == pytest.approx(f.t_s * 1e-3)


def test_the_vision_shape_is_never_drawn_as_the_cable(run_path: Path) -> None:
    run = open_run(run_path)
    assert scan(run).shapes == len(shape_times()) + 1
    assert len(list(frames(run, Window(), 1000.0))) == len(shape_times())


def test_a_fixture_window_holds_only_that_fixtures_part_of_the_route(run_path: Path) -> None:
    run = open_run(run_path)
    index = scan(run)
    assert [s.fixture for s in index.spans] == ["P1", "P2"]
    pics = list(frames(run, window(index, "P2", None, None), 30.0))
    assert pics and all(p.fixture == "P2" and p.mp == "contact" for p in pics)
    assert pics[0].t_s == pytest.approx(math.ceil(P2_FROM / SHAPE_EVERY) * SHAPE_EVERY * 1e-3)
    p1 = list(frames(run, window(index, "P1", None, None), 30.0))
    assert p1[-1].t_s < P2_FROM * 1e-3


def test_the_truth_says_when_the_cable_is_in_the_pocket(run_path: Path) -> None:
    run = open_run(run_path)
    pics = list(frames(run, Window(), 30.0))
    inside = [p.t_s for p in pics if "P2" in p.in_pocket]
    outside = [p.t_s for p in pics if "P2" not in p.in_pocket]
    assert inside and outside
    assert max(outside) < POCKET_FROM * 1e-3 <= min(inside) + TRUTH_EVERY * 1e-3


def test_a_time_cut_starts_and_ends_at_the_shapes_inside_it(run_path: Path) -> None:
    run = open_run(run_path)
    pics = list(frames(run, window(scan(run), None, 0.5, 1.5), 30.0))
    assert 0.5 <= pics[0].t_s < 0.5 + SHAPE_EVERY * 1e-3
    assert 1.5 - 1 / 30 - SHAPE_EVERY * 1e-3 < pics[-1].t_s <= 1.5


def test_a_sim_that_starts_again_goes_on_from_its_new_time(tmp_path: Path) -> None:
    run = open_run(write_run(tmp_path / "restart.cfxrec", restart_at=1000))
    pics = list(frames(run, Window(), 30.0))
    times = [p.t_s for p in pics]
    back = [i for i in range(1, len(times)) if times[i] < times[i - 1]]
    assert len(back) == 1
    assert times[back[0]] < 0.02  # the new epoch's first shape
    assert sum(p.repeat for p in pics[back[0] :]) == pytest.approx(1.0 * 30, abs=2)


def test_a_record_without_one_arms_states_is_refused_naming_it(tmp_path: Path) -> None:
    run = open_run(write_run(tmp_path / "left.cfxrec", ticks=200, arms=("left",)))
    with pytest.raises(ConfigError, match=r"both arms' states.*right"):
        window(scan(run), None, None, None)


def test_a_record_without_true_shapes_is_refused(tmp_path: Path) -> None:
    run = open_run(write_run(tmp_path / "noshape.cfxrec", ticks=200, shapes=False))
    with pytest.raises(ConfigError, match=r"true cable shape \(sim/shape\)"):
        window(scan(run), None, None, None)


def test_an_unknown_fixture_is_refused_with_the_fixtures_the_record_names(run_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"P4.*\['P1', 'P2'\]"):
        window(scan(open_run(run_path)), "P4", None, None)


@pytest.mark.parametrize(("start_s", "end_s"), [(10.0, None), (None, -1.0), (2.0, 1.0)])
def test_a_time_cut_outside_the_record_or_backwards_is_refused(
    run_path: Path, start_s: float | None, end_s: float | None
) -> None:
    with pytest.raises(ConfigError):
        window(scan(open_run(run_path)), None, start_s, end_s)


@pytest.mark.parametrize("fps", [0.0, -1.0, math.nan, math.inf])
def test_a_frame_rate_that_is_not_a_positive_number_is_refused(run_path: Path, fps: float) -> None:
    with pytest.raises(ConfigError, match="fps"):
        next(frames(open_run(run_path), Window(), fps))
