"""clipfix-render: a recorded run drawn offscreen by MuJoCo, as an MP4 or as PNG frames.

    clipfix-render run.cfxrec --out run.mp4 --fixture P2
    clipfix-render run.cfxrec --out frames/ --start-s 20 --end-s 25 --width 320 --height 240

Exit codes: 0 written; 2 bad input (a missing or damaged record, one without
arm states or true shapes, an unknown fixture or camera, a bad size, a cut
with no picture in it); 3 no OpenGL backend renders offscreen here; 4 the
output cannot be written; 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from pathlib import Path

from common.cli import EXIT_BAD_INPUT, EXIT_WRITE_FAILED, add_log_level, refuse, start_logging
from common.errors import ClipFixError, ConfigError
from common.files import WriteFailed
from services.tools.render import gl
from services.tools.render.timeline import RecordIndex, frames, open_run, scan, window
from sim.scene import Scene, load_scene

PROG = "clipfix-render"
EXIT_NO_RENDERER = 3
EXIT_INTERRUPTED = 130
DEFAULT_FPS = 30.0
DEFAULT_WIDTH, DEFAULT_HEIGHT = 640, 480
logger = logging.getLogger("clipfix.render")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG,
        description="Render a recorded run offscreen with MuJoCo: the arms from their recorded "
        "joint states, the cable from the sim's true shape.",
    )
    p.add_argument("record", type=Path, help="the run's record (.cfxrec, from clipfix-recorder)")
    p.add_argument(
        "--out",
        required=True,
        help="FILE.mp4 for a video, or DIR/ for one PNG per frame (frame_00000.png, ...)",
    )
    p.add_argument("--scene", help="the scene TOML the run used (default: the built-in Table III board)")
    p.add_argument(
        "--fixture",
        help="render only this fixture's part of the route, e.g. P2 (from the record's MP contexts)",
    )
    p.add_argument("--start-s", type=float, help="first sim time to render [s]")
    p.add_argument("--end-s", type=float, help="last sim time to render [s]")
    p.add_argument(
        "--fps",
        type=float,
        default=DEFAULT_FPS,
        help=f"frames per second of sim time (default {DEFAULT_FPS:g})",
    )
    p.add_argument(
        "--width", type=int, default=DEFAULT_WIDTH, help=f"picture width [px] (default {DEFAULT_WIDTH})"
    )
    p.add_argument(
        "--height", type=int, default=DEFAULT_HEIGHT, help=f"picture height [px] (default {DEFAULT_HEIGHT})"
    )
    p.add_argument(
        "--camera",
        default="clip",
        help="'clip' (default: a free camera aimed at the active clip), 'board' (the whole board), "
        "or the name of a camera in the model",
    )
    p.add_argument(
        "--azimuth-deg",
        type=float,
        help="free camera: azimuth (the clip camera's from the clip's cable axis)",
    )
    p.add_argument("--elevation-deg", type=float, help="free camera: elevation, negative looks down")
    p.add_argument("--distance-m", type=float, help="free camera: distance from the point it looks at [m]")
    add_log_level(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    # PyOpenGL's INFO line says only that an optional module is absent.
    logging.getLogger("OpenGL").setLevel(logging.WARNING)
    try:
        backend, chosen_here = gl.choose()
    except gl.NoRenderer as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_NO_RENDERER
    try:
        return _render(args, backend, chosen_here)
    except gl.NoRenderer as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_NO_RENDERER
    except WriteFailed as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    except ClipFixError as exc:
        return refuse(PROG, exc)
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED


def _render(args: argparse.Namespace, backend: str, chosen_here: bool) -> int:
    # After gl.choose(): importing mujoco fixes its OpenGL backend.
    from services.tools.render.picture import CameraSpec, CellPicture, check_size
    from services.tools.render.sinks import FrameSink, check_out, open_sink

    check_size(args.width, args.height)
    if not (math.isfinite(args.fps) and 0 < args.fps <= 1000):
        raise ConfigError("fps", args.fps, "must be within (0, 1000] frames per second")
    scene = load_scene(args.scene)
    if args.fixture is not None:
        scene.fixture(args.fixture)  # an unknown name fails here, before the record is read
    check_out(args.out, args.width, args.height)  # so does a bad --out
    started = time.monotonic()
    run = open_run(args.record)
    index = scan(run)
    _check_scene(index, scene, args.scene)
    w = window(index, args.fixture, args.start_s, args.end_s)
    scanned = time.monotonic()
    camera = CameraSpec(args.camera, args.azimuth_deg, args.elevation_deg, args.distance_m)
    try:
        picture = CellPicture(scene, args.width, args.height, camera)
    except ClipFixError:
        raise
    except Exception as exc:  # the OpenGL layer's own errors: no context on this backend
        raise gl.fall_back(backend, chosen_here, exc) from None
    ready = time.monotonic()
    logger.info(
        "%s: %d records, %d true shapes (%d points), fixtures %s; rendering %s with %s at %dx%d, %g fps",
        args.record,
        index.records,
        index.shapes,
        index.shape_points,
        [s.fixture for s in index.spans],
        f"fixture {args.fixture}" if args.fixture else "the whole run",
        backend,
        args.width,
        args.height,
        args.fps,
    )
    sink: FrameSink | None = None  # made at the first picture: a window without one leaves no file
    pictures = 0
    first_s = last_s = math.nan
    try:
        for frame in frames(run, w, args.fps):
            image = picture.render(frame, args.fixture)
            if sink is None:
                sink = open_sink(args.out, args.fps, args.width, args.height)
                first_s = frame.t_s
            sink.write(image, frame.repeat)
            pictures += 1
            last_s = frame.t_s
    finally:
        if sink is not None:
            sink.close()
        picture.close()
    if sink is None:
        cut = (args.fixture, args.start_s, args.end_s)
        raise ConfigError("window", cut, "holds no true shape with both arms' states before it")
    done = time.monotonic()
    print(
        f"{sink.path}: {sink.frames} frames ({pictures} pictures), sim time {first_s:.3f} to {last_s:.3f} s, "
        f"{args.width}x{args.height} at {args.fps:g} fps; scan {scanned - started:.1f} s, model and "
        f"{backend} context {ready - scanned:.1f} s, render {done - ready:.1f} s "
        f"({(done - ready) / pictures * 1e3:.0f} ms a picture)"
    )
    return 0


def _check_scene(index: RecordIndex, scene: Scene, path: str | None) -> None:
    """Raises ConfigError when the record names fixtures the scene does not have (a wrong --scene)."""
    names = [f.name for f in scene.fixtures]
    unknown = [s.fixture for s in index.spans if s.fixture not in names]
    if unknown:
        raise ConfigError(
            "scene",
            path or "table3 (built in)",
            f"must be the scene of the run: the record works at {unknown}, which it does not have ({names})",
        )


__all__ = ["EXIT_BAD_INPUT", "EXIT_NO_RENDERER", "main"]
