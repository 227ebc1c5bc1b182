"""Where the pictures go: an MP4 file (imageio's ffmpeg, whose wheel carries the binary) or PNG frames."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
from PIL import Image

from common.errors import ConfigError
from common.files import WriteFailed

VIDEO_SUFFIXES = (".mp4",)
PNG_PATTERN = "frame_{:05d}.png"
PNG_GLOB = "frame_*.png"
CODEC = "libx264"
PIXEL_FORMAT = "yuv420p"  # what every player reads; needs even width and height
QUALITY = 8  # imageio-ffmpeg's 0..10 scale


class FrameSink(Protocol):
    """Takes the pictures of a run, in order."""

    frames: int  # frames written so far
    path: Path

    def write(self, picture: np.ndarray, repeat: int = 1) -> None: ...

    def close(self) -> None: ...


def check_out(out: str | Path, width: int, height: int) -> None:
    """Raises what :func:`open_sink` would raise about ``out`` itself, and makes nothing."""
    _sink(out, 1.0, width, height, make=False)


def open_sink(out: str | Path, fps: float, width: int, height: int) -> FrameSink:
    """A sink for ``out``: a file ending in ``.mp4``, or a directory (``DIR/``, or an existing one) for PNGs.

    Raises:
        ConfigError: an output it cannot make (another suffix, an odd size for a video).
        WriteFailed: the file or directory cannot be created.
    """
    sink = _sink(out, fps, width, height, make=True)
    assert sink is not None
    return sink


def _sink(out: str | Path, fps: float, width: int, height: int, *, make: bool) -> FrameSink | None:
    p = Path(out)
    if str(out).endswith("/") or p.is_dir():
        if p.is_dir() and next(p.glob(PNG_GLOB), None) is not None:
            # Frames of an earlier, longer render would stay behind the new ones.
            raise ConfigError("out", str(out), "must be a new or an empty directory: it holds frames already")
        return PngSink(p) if make else None
    if p.suffix.lower() in VIDEO_SUFFIXES:
        if width % 2 or height % 2:
            even = f"must both be even for a video ({PIXEL_FORMAT})"
            raise ConfigError("width/height", (width, height), even)
        if not p.parent.is_dir():
            raise WriteFailed(f"cannot write {p}: no such directory {p.parent}")
        return Mp4Sink(p, fps) if make else None
    suffixes = " or ".join(VIDEO_SUFFIXES)
    raise ConfigError("out", str(out), f"must end in {suffixes} (a video) or '/' (PNG frames)")


class PngSink:
    """One PNG per frame, ``DIR/frame_00000.png`` on; a picture filling several frames is written to each."""

    def __init__(self, directory: Path) -> None:
        self.path = directory
        self.frames = 0
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriteFailed(f"cannot create {directory}: {exc.strerror or exc}") from exc

    def write(self, picture: np.ndarray, repeat: int = 1) -> None:
        img = Image.fromarray(picture)
        for _ in range(repeat):
            target = self.path / PNG_PATTERN.format(self.frames)
            try:
                img.save(target)
            except OSError as exc:
                raise WriteFailed(f"cannot write {target}: {exc.strerror or exc}") from exc
            self.frames += 1

    def close(self) -> None:
        pass


class Mp4Sink:
    """An H.264 MP4 at ``fps``, written by the ffmpeg binary that ships in imageio-ffmpeg's wheel."""

    def __init__(self, path: Path, fps: float) -> None:
        import imageio.v2 as imageio  # here: only a video needs ffmpeg

        self.path = path
        self.frames = 0
        try:
            self._writer: Any = imageio.get_writer(
                path,
                format="FFMPEG",
                mode="I",
                fps=fps,
                codec=CODEC,
                quality=QUALITY,
                pixelformat=PIXEL_FORMAT,
                macro_block_size=2,  # sizes are even: no silent rescaling
                ffmpeg_log_level="error",
            )
        except OSError as exc:
            raise WriteFailed(f"cannot write {path}: {exc}") from exc

    def write(self, picture: np.ndarray, repeat: int = 1) -> None:
        for _ in range(repeat):
            try:
                self._writer.append_data(picture)
            except OSError as exc:  # ffmpeg's pipe broke: a full disk, a killed encoder
                raise WriteFailed(f"cannot write {self.path}: {exc}") from exc
            self.frames += 1

    def close(self) -> None:
        try:
            self._writer.close()
        except OSError as exc:
            raise WriteFailed(f"cannot write {self.path}: {exc}") from exc
