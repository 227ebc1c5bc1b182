"""The vision stub's pure core: the cable shape as a camera would report it, late and noisy.

It takes the sim's true cable shapes ``(stamp_s, points (N, 3))`` as they
arrive and, at ``rate_hz`` of *sim* time, hands out a frame: the newest true
shape whose stamp is at least ``latency_s`` old at the frame's slot, with
independent Gaussian noise N(0, ``noise_m``²) on every coordinate, stamped with
the sim time the shape was observed at (so a consumer knows its age).

Rules:

- Slot ``k`` is at sim time ``k / rate_hz``; :meth:`VisionStub.due` serves every
  slot up to ``now_s`` it has not served yet, oldest first, and at most
  ``max_burst`` of them (a longer gap skips the oldest slots, counted). A slot
  before the first shape that is old enough gives no frame.
- Input slower than ``rate_hz`` repeats the same true shape, with fresh noise.
- A shape stamped earlier than the previous one means the sim restarted: the
  buffer and the slot schedule start again from it (counted in ``resets``).
- Memory is bounded (``max_buffered`` shapes) and each input costs O(1): shapes
  no slot can pick any more are dropped as the slots advance.

What it cannot see: the fixtures' offsets δz from the board's design plane.
The stub sees the cable only, not the clips; the supervisor places the clips
from the scene's design frames, so δz stays invisible to everything but the
contact forces -- as on the real cell, where the camera cannot resolve it.

No zenoh, msgpack or MuJoCo here; time comes in with the data, randomness as an
``np.random.Generator``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.errors import ConfigError

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class VisionConfig:
    """Parameters of the vision stub.

    Attributes:
        rate_hz: frame rate in sim time [Hz].
        noise_m: standard deviation of the noise per coordinate [m].
        latency_s: least age of the shape a frame shows, at its slot [s].
        max_buffered: most true shapes kept; must cover ``latency_s`` of input
            (60 Hz input and 50 ms need 4).
        max_burst: most frames one :meth:`VisionStub.due` call returns.
    """

    rate_hz: float = 30.0
    noise_m: float = 0.002
    latency_s: float = 0.050
    max_buffered: int = 1024
    max_burst: int = 30

    def __post_init__(self) -> None:
        _check_float("rate_hz", self.rate_hz, 0.0, 1000.0, "must be within (0, 1000] Hz", open_lo=True)
        _check_float("noise_m", self.noise_m, 0.0, 0.1, "must be within [0, 0.1] m")
        _check_float("latency_s", self.latency_s, 0.0, 1.0, "must be within [0, 1] s")
        _check_int("max_buffered", self.max_buffered, 1, 100_000)
        _check_int("max_burst", self.max_burst, 1, 10_000)


def _check_float(name: str, value: float, lo: float, hi: float, valid: str, *, open_lo: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, value, valid)
    inside = lo < value <= hi if open_lo else lo <= value <= hi  # False for NaN
    if not inside:
        raise ConfigError(name, value, valid)


def _check_int(name: str, value: object, lo: int, hi: int) -> None:
    if type(value) is not int or not lo <= value <= hi:
        raise ConfigError(name, value, f"must be an integer within [{lo}, {hi}]")


@dataclass(frozen=True)
class VisionFrame:
    """One frame of the stub.

    Attributes:
        stamp_s: sim time the shown shape was observed at [s] (the true shape's stamp).
        slot_s: sim time of the frame's slot [s]; ``stamp_s <= slot_s - latency_s``.
        points_m: (N, 3) noisy points, world [m].
    """

    stamp_s: float
    slot_s: float
    points_m: FloatArray


class VisionStub:
    """True shapes in, late and noisy frames out at a fixed rate of sim time.

    Args:
        config: the stub's parameters.
        rng: the noise source (seed it: same seed, same frames).
    """

    def __init__(self, config: VisionConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        # (stamp_s, (N, 3) points), stamps non-decreasing
        self._shapes: deque[tuple[float, FloatArray]] = deque(maxlen=config.max_buffered)
        self._next_slot: int | None = None  # index of the first slot not served yet
        self.observed = 0  # true shapes taken
        self.published = 0  # frames handed out
        self.skipped_slots = 0  # slots passed over: more than max_burst were due at once
        self.empty_slots = 0  # slots with no shape old enough
        self.resets = 0  # times the input's time went backwards

    @property
    def buffered(self) -> int:
        """True shapes held now."""
        return len(self._shapes)

    def observe(self, stamp_s: float, points_m: npt.ArrayLike) -> None:
        """Take one true shape observed at sim time ``stamp_s`` [s].

        Args:
            stamp_s: observation time [s].
            points_m: (N, 3) points, world [m]; copied.

        Raises:
            ValueError: ``points_m`` is not an (N, 3) array with N >= 1.
        """
        points = np.array(points_m, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or not len(points):
            raise ValueError(f"points_m: expected shape (N, 3) with N >= 1, got {points.shape}")
        if self._shapes and stamp_s < self._shapes[-1][0]:
            self.resets += 1
            self._shapes.clear()
            self._next_slot = None
        if self._next_slot is None:
            self._next_slot = math.floor(stamp_s * self.config.rate_hz) + 1
        self._shapes.append((stamp_s, points))
        self.observed += 1

    def due(self, now_s: float) -> list[VisionFrame]:
        """The frames of every slot up to sim time ``now_s`` [s] not served yet, oldest first."""
        if self._next_slot is None:
            return []
        rate, latency = self.config.rate_hz, self.config.latency_s
        last = math.floor(now_s * rate)
        if last / rate > now_s:  # floor of a rounded product: never serve a slot after now
            last -= 1
        first = self._next_slot
        if last < first:
            return []
        if last - first + 1 > self.config.max_burst:
            self.skipped_slots += last - first + 1 - self.config.max_burst
            first = last - self.config.max_burst + 1
        self._next_slot = last + 1
        shapes = self._shapes
        frames = []
        for k in range(first, last + 1):
            slot_s = k / rate
            cutoff = slot_s - latency
            # Slots only move forward: a shape with a newer one old enough is never shown again.
            while len(shapes) > 1 and shapes[1][0] <= cutoff:
                shapes.popleft()
            if not shapes or shapes[0][0] > cutoff:
                self.empty_slots += 1
                continue
            stamp_s, points = shapes[0]
            if self.config.noise_m > 0.0:
                points = points + self._rng.normal(0.0, self.config.noise_m, points.shape)
            else:
                points = points.copy()
            frames.append(VisionFrame(stamp_s, slot_s, points))
        self.published += len(frames)
        return frames
