"""clipfix-render on a real record: sim, estimator and recorder as processes push the cable into P4,
then the command renders the clip fixing offscreen with MuJoCo's EGL renderer."""

from __future__ import annotations

import ctypes.util
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image

from common.bus import BusConfig, ZenohBus
from common.wire.record import RecordWriter
from services.launch.processes import Child, free_port
from services.tools.render.timeline import frames, open_run, scan, window
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, start_sim
from tests.e2e.test_estimator_process import Supervisor, params
from tests.e2e.test_replay import start_estimator_to, start_recorder

pytestmark = pytest.mark.e2e

FIXTURE = "P4"
WIDTH, HEIGHT = 160, 120
FPS = 10.0
BEFORE_ENTRY_S = 1.5  # rendered before the truth first has the cable in the pocket [s]
AFTER_ENTRY_S = 0.1  # and after (the scripted fixing holds 0.2 s after its detachment, then ends) [s]
RENDER_TIMEOUT_S = 120.0
# A picture is a real one: its pixels spread over many values [0..255]...
MIN_PIXEL_STD = 10.0
# ...the cable shows in it: pixels of the sim's orange (0.9, 0.3, 0.1), shaded [-]...
MIN_CABLE_SHARE = 0.005
# ...and the cable moves between the first picture and the last: mean absolute
# difference over the picture [0..255].
MIN_MOTION = 0.5


@dataclass
class RenderRun:
    record: Path
    entry_s: float  # sim time of the first truth with the cable in P4's pocket [s]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RenderRun]:
    """One scripted clip fixing in P4, recorded: the sim's true shapes and both arms' states."""
    path = tmp_path_factory.mktemp("render") / "run.cfxrec"
    cell = start_sim("--start-fixture", FIXTURE)
    keys = cell.keys
    try:
        with ZenohBus(BusConfig(connect=(cell.endpoint,))) as bus:
            assert bus.wait_alive(keys.alive("sim", "sim"), PROCESS_START_TIMEOUT_S), cell.sim.lines[-30:]
            recorder_endpoint = f"tcp/127.0.0.1:{free_port()}"
            recorder = start_recorder(cell, recorder_endpoint, path)
            estimator: Child | None = None
            try:
                alive = bus.wait_alive(keys.alive("recorder", "recorder"), PROCESS_START_TIMEOUT_S)
                assert alive, recorder.lines[-30:]
                estimator = start_estimator_to(cell, recorder_endpoint)
                alive = bus.wait_alive(keys.alive("estimator", "estimator"), PROCESS_START_TIMEOUT_S)
                assert alive, estimator.lines[-30:]
                sup = Supervisor(bus, keys, FIXTURE)
                sup.clip_fixing(params())
            finally:
                if estimator is not None:
                    assert estimator.stop() == 0, "\n".join(estimator.lines[-30:])
                assert recorder.stop() == 0, "\n".join(recorder.lines[-30:])
    finally:
        assert cell.sim.stop() == 0, "\n".join(cell.sim.lines[-30:])
    assert sup.snap_ns is not None, "the cable never entered the pocket: nothing to render"
    yield RenderRun(path, sup.snap_ns * 1e-9)


def render(*args: object, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """clipfix-render as a user runs it, in a process of its own."""
    return subprocess.run(
        [sys.executable, "-m", "services.tools.render", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=RENDER_TIMEOUT_S,
        env=env,
    )


def frames_written(stdout: str) -> tuple[int, float, float]:
    """The frames the command says it wrote, and the sim time of its first and last picture [s]."""
    m = re.search(r": (\d+) frames .*sim time ([\d.]+) to ([\d.]+) s", stdout)
    assert m, stdout
    return int(m.group(1)), float(m.group(2)), float(m.group(3))


def cable_share(picture: np.ndarray) -> float:
    r, g, b = (picture[..., i].astype(int) for i in range(3))
    return float(np.mean((r > 120) & (r > 2 * g) & (g > b) & (r - b > 80)))


def cut(run: RenderRun) -> list[str]:
    return [
        "--start-s",
        f"{run.entry_s - BEFORE_ENTRY_S:.3f}",
        "--end-s",
        f"{run.entry_s + AFTER_ENTRY_S:.3f}",
    ]


def test_the_frames_of_the_clip_fixing_show_the_cable_moving_into_the_clip(
    recorded: RenderRun, tmp_path: Path
) -> None:
    out = tmp_path / "frames"
    done = render(
        recorded.record,
        "--out",
        f"{out}/",
        "--width",
        WIDTH,
        "--height",
        HEIGHT,
        "--fps",
        FPS,
        *cut(recorded),
    )
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    files = sorted(out.glob("frame_*.png"))
    written, first_s, last_s = frames_written(done.stdout)
    assert len(files) == written
    # One frame every 1/FPS of sim time; a true shape (59 Hz) is at most 17 ms late for its frame.
    assert len(files) == pytest.approx((last_s - first_s) * FPS + 1, abs=1)
    assert first_s == pytest.approx(recorded.entry_s - BEFORE_ENTRY_S, abs=0.02)
    assert last_s > recorded.entry_s
    pictures = [np.asarray(Image.open(f).convert("RGB")) for f in files]
    for f, p in zip(files, pictures, strict=True):
        assert p.shape == (HEIGHT, WIDTH, 3)
        assert p.std() > MIN_PIXEL_STD, f"{f.name} is blank"
        assert cable_share(p) > MIN_CABLE_SHARE, f"{f.name} shows no cable"
    first, last = pictures[0].astype(float), pictures[-1].astype(float)
    assert np.abs(first - last).mean() > MIN_MOTION, "the cable did not move"
    # The record says what the pictures show: the cable outside the pocket, then inside.
    run = open_run(recorded.record)
    w = window(scan(run), None, recorded.entry_s - BEFORE_ENTRY_S, recorded.entry_s + AFTER_ENTRY_S)
    inside = [FIXTURE in f.in_pocket for f in frames(run, w, FPS)]
    assert not inside[0] and inside[-1]


def test_the_video_holds_as_many_frames_as_the_command_wrote(recorded: RenderRun, tmp_path: Path) -> None:
    out = tmp_path / "run.mp4"
    done = render(
        recorded.record,
        "--out",
        out,
        "--width",
        WIDTH,
        "--height",
        HEIGHT,
        "--fps",
        FPS,
        "--fixture",
        FIXTURE,
        *cut(recorded),
    )
    assert done.returncode == 0, done.stderr
    reader: Any = imageio.get_reader(out, format="FFMPEG")  # the library that wrote it
    with reader:
        # iter_data, not list(reader): the reader's len() is a guess from the container
        video = np.stack([f for f in reader.iter_data()])
    assert video.shape[0] == frames_written(done.stdout)[0]
    assert video.shape[1:] == (HEIGHT, WIDTH, 3)
    assert video.std() > MIN_PIXEL_STD
    assert np.abs(video[0].astype(float) - video[-1].astype(float)).mean() > MIN_MOTION


# ------------------------------------------------------------------- bad input: a message and an exit code


def assert_refused(done: subprocess.CompletedProcess[str], code: int, *words: str) -> None:
    assert done.returncode == code, (done.returncode, done.stderr)
    assert "Traceback" not in done.stderr, done.stderr
    for w in words:
        assert w in done.stderr, done.stderr


def test_a_missing_record_is_refused(tmp_path: Path) -> None:
    assert_refused(render(tmp_path / "none.cfxrec", "--out", tmp_path / "x.mp4"), 2, "no such file")


def test_a_record_without_arm_states_or_shapes_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "empty.cfxrec"
    with RecordWriter(path, "e2e"):
        pass
    assert_refused(render(path, "--out", tmp_path / "x.mp4"), 2, "arm states")


def test_an_unknown_fixture_a_bad_size_or_output_is_refused(recorded: RenderRun, tmp_path: Path) -> None:
    rec, out = recorded.record, tmp_path / "x.mp4"
    assert_refused(render(rec, "--out", out, "--fixture", "P9"), 2, "fixture='P9'")
    assert_refused(render(rec, "--out", out, "--fixture", "P2"), 2, "MP contexts name: ['P4']")
    assert_refused(render(rec, "--out", out, "--width", 5), 2, "width=5")
    assert_refused(render(rec, "--out", out, "--width", 161), 2, "even")
    assert_refused(render(rec, "--out", tmp_path / "x.avi"), 2, ".mp4")
    assert_refused(render(rec, "--out", out, "--camera", "top"), 2, "camera='top'")
    assert not out.exists()
    used = tmp_path / "used"
    used.mkdir()
    (used / "frame_00000.png").write_bytes(b"")
    assert_refused(render(rec, "--out", f"{used}/"), 2, "holds frames already")


def test_without_a_working_egl_it_falls_back_to_osmesa_or_says_neither_renders(
    recorded: RenderRun, tmp_path: Path
) -> None:
    # glvnd finds no EGL vendor with this, so EGL cannot make a display.
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "none.json"))
    env.pop("MUJOCO_GL", None)
    out = tmp_path / "frames"
    done = render(
        recorded.record,
        "--out",
        f"{out}/",
        "--width",
        WIDTH,
        "--height",
        HEIGHT,
        "--fps",
        FPS,
        *cut(recorded),
        env=env,
    )
    if ctypes.util.find_library("OSMesa"):
        assert done.returncode == 0, done.stderr
        assert "osmesa" in done.stdout
    else:
        assert_refused(done, 3, "no OpenGL backend", "egl:", "osmesa:")
