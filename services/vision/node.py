"""The vision stub process: the sim's true cable shape in, a late and noisy 30 Hz estimate out.

A thin shell around ``services.core.vision.VisionStub``: every true shape on
``sim/shape`` goes into the core, and the core's frames go out on
``vision/shape`` as ``CableShape(source="vision")``, stamped with the sim time
the shape was observed at. The process keeps no clock of its own: sim time is
the stamp of the latest true shape, so the frames keep 30 Hz of sim time
whether the sim runs in real time or free (a frame goes out with the first true
shape at or after its slot, up to one shape period later). Like the core, it sees the cable
only: the fixtures' offsets δz stay invisible to it. Malformed or wrong-kind
samples are counted and skipped; the loop never stops on them.

With ``--lockstep`` it follows the sim's lock-step clock (``common.clock``,
``clipfix-sim --follow vision``): after each true shape's frames are out it
acks the shape, counting the frames, so the sim's next tick and a reader of
the frames wait until they are there; and no frame is dropped.

    clipfix-vision --connect tcp/127.0.0.1:7447 --cell cell0
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from contextlib import ExitStack

import numpy as np

from common.bus import Bus, add_bus_arguments
from common.cli import add_log_level, parser_from_doc, run_in_background
from common.clock import ClockFollower
from common.errors import ConfigError
from common.node import Node, Running, Setup, add_cell_argument, run_node
from common.streams import StreamGate, Verdict
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import VISION_CLOCK_ROLE, CableShape
from common.wire.vocabulary import Role
from services.core.vision import VisionConfig, VisionFrame, VisionStub

logger = logging.getLogger("clipfix.vision")

ROLE = Role.VISION
STATUS_PERIOD_S = 5.0  # status line in the log [s, wall]
WAKE_S = 0.5  # how often the main thread checks the input's silence [s, wall]
# No true shape for this long: warn once (the sim may be restarting) and keep waiting [s, wall].
NO_INPUT_WARN_S = 5.0


class VisionNode:
    """The vision stub over any bus: true shapes in (bus thread), frames out.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        stub: the core.
        lockstep: follow the sim's lock-step clock: ack each true shape once its
            frames are out, counting them, and never drop a frame.
    """

    def __init__(self, bus: Bus, keys: Keys, stub: VisionStub, *, lockstep: bool = False) -> None:
        self.bus = bus
        self.keys = keys
        self.stub = stub
        self.lock = threading.Lock()
        self.wrong_source = 0  # well-formed shapes on sim/shape not from the sim
        # A shape whose seq lies far off the stream's (a forged one) is ignored: acked, its
        # seq would end the sim's waits for this stub; observed, it would be shown.
        self._gate: StreamGate[None] = StreamGate()
        self.off_stream = 0
        self._log = ThrottledLog(logger)
        self.last_input_wall = time.monotonic()
        self._seq = 0
        self._closing = False
        # A latest-value topic, droppable; in lock-step a reader counts every frame.
        self._pub = bus.publisher(keys.vision_shape(), drop=not lockstep)
        self._sub = bus.subscribe(keys.sim_shape(), self._on_shape, expect=CableShape)
        # Last: its token lets the sim's first tick start, and the subscription must be in place.
        self.clock = ClockFollower(bus, keys, VISION_CLOCK_ROLE) if lockstep else None

    def _on_shape(self, msg: CableShape) -> None:
        with self.lock:
            if self._closing:
                return
            self.last_input_wall = time.monotonic()
            if msg.source != "sim":
                self.wrong_source += 1
                if self.wrong_source == 1 or self.wrong_source % 1000 == 0:
                    logger.warning(
                        "%s: skipped a shape from %r (%d so far)",
                        self.keys.sim_shape(),
                        msg.source,
                        self.wrong_source,
                    )
                return
            if self._gate.admit(0, msg.seq, None)[0] is Verdict.HELD:
                self.off_stream += 1
                self._log.warning(
                    "off_stream",
                    "skipped a shape of seq %d, off the stream (%d so far)",
                    msg.seq,
                    self.off_stream,
                )
                return
            now_s = msg.stamp_ns * 1e-9
            self.stub.observe(now_s, msg.points)
            for frame in self.stub.due(now_s):
                self._publish(frame)
                if self.clock is not None:
                    self.clock.count()
            if self.clock is not None:
                self.clock.ack(msg.seq, msg.stamp_ns)

    def _publish(self, frame: VisionFrame) -> None:
        self._seq += 1
        self._pub.put(
            CableShape(
                stamp_ns=round(frame.stamp_s * 1e9),
                seq=self._seq,
                source="vision",
                points_m=frame.points_m.reshape(-1),
                noise_m=self.stub.config.noise_m,
                wall_ns=time.monotonic_ns(),
            )
        )

    @property
    def bad_samples(self) -> int:
        """Samples skipped: undecodable, of another kind, or not from the sim."""
        return self.bus.decode_errors + self.wrong_source + self.off_stream

    def status(self) -> str:
        """One line of counters for the log."""
        with self.lock:
            s = self.stub
            return (
                f"in={s.observed} out={s.published} bad={self.bad_samples} "
                f"empty_slots={s.empty_slots} skipped_slots={s.skipped_slots} resets={s.resets}"
            )

    def idle_s(self) -> float:
        """Wall time since the last sample arrived [s]."""
        with self.lock:
            return time.monotonic() - self.last_input_wall

    def close(self) -> None:
        # A callback still in flight must not publish on a closing bus.
        with self.lock:
            self._closing = True
        self._sub.undeclare()
        if self.clock is not None:
            self.clock.close()


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-vision", __doc__)
    d = VisionConfig()
    add_cell_argument(p)
    p.add_argument(
        "--rate-hz", type=float, default=d.rate_hz, help=f"frame rate in sim time (default {d.rate_hz:g})"
    )
    p.add_argument(
        "--noise-mm",
        type=float,
        default=d.noise_m * 1e3,
        help=f"noise per coordinate, standard deviation [mm] (default {d.noise_m * 1e3:g})",
    )
    p.add_argument(
        "--latency-ms",
        type=float,
        default=d.latency_s * 1e3,
        help=f"least age of the shape shown [ms] (default {d.latency_s * 1e3:g})",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed (default: 0)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the sim's lock-step clock (clipfix-sim --clock lockstep --follow vision): "
        "ack each true shape once its frames are out",
    )
    add_log_level(p)
    add_bus_arguments(p)
    return p


def configure(args: argparse.Namespace, keys: Keys) -> VisionConfig:
    """The stub's config from the command line; refuses a negative seed."""
    config = VisionConfig(
        rate_hz=args.rate_hz, noise_m=args.noise_mm * 1e-3, latency_s=args.latency_ms * 1e-3
    )
    if args.seed < 0:
        raise ConfigError("seed", args.seed, "must be >= 0")
    return config


def prepare(setup: Setup[VisionConfig], stack: ExitStack) -> None:
    """Log the config; off the lock-step clock, run at low priority."""
    args = setup.args
    if not args.lockstep:  # in lock-step the sim's shape ticks wait for it
        run_in_background()  # 30 Hz: it yields to the 1 kHz loops
    logger.info("config %s, seed %d%s", setup.config, args.seed, ", lock-step" if args.lockstep else "")
    logger.info("bus %s, cell %s", setup.bus_config, args.cell)


def serve(run: Running[VisionConfig]) -> int:
    """Publish frames until shutdown, saying when the sim's shapes stop and come back."""
    keys = run.keys
    stub = VisionStub(run.config, np.random.default_rng(run.args.seed))
    node = VisionNode(run.bus, keys, stub, lockstep=run.args.lockstep)
    run.alive()
    warned = False
    last_status = time.monotonic()
    try:
        while not run.shutdown.wait(WAKE_S):
            idle = node.idle_s()
            if idle > NO_INPUT_WARN_S and not warned:
                logger.warning("no cable shape for %.0f s on %s; still waiting", idle, keys.sim_shape())
                warned = True
            elif idle < NO_INPUT_WARN_S and warned:
                logger.info("cable shapes again on %s", keys.sim_shape())
                warned = False
            if time.monotonic() - last_status >= STATUS_PERIOD_S:
                logger.info("status: %s", node.status())
                last_status = time.monotonic()
    finally:
        node.close()
        logger.info("stopped: %s", node.status())
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-vision", ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
