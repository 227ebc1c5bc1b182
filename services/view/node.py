"""clipfix-view: a live and recorded view of a running cell in rerun (3D scene, force plots, event markers).

A subscriber like any other, off the 1 kHz path: it never publishes to the
cell, runs niced (as the vision stub), and wakes at ``FRAME_HZ`` of wall time
to take what its drop-oldest inboxes hold. Of the latest-value topics it
draws only the newest sample each frame (arm states, cable shapes: the 3D
scene at ~30 Hz); of the 1 kHz indicators one in ``PLOT_EVERY`` (200 Hz of
sim time), decoded only then; events, MP contexts and the sim's truth are
all drawn, from inboxes sized never to fill between two frames. A sample
that does not decode, or that the drawing refuses, is counted and skipped.
``services.core.view`` turns the messages into rerun entities.

Where the view goes (``sink_plan``): with a display, rerun's native viewer
(shipped in the rerun-sdk wheel) is spawned; without one, ``--save FILE``
writes the .rrd alone, and with no ``--save`` the view is served (a gRPC
relay and rerun's web viewer on loopback) and the address to open is logged.
``--save FILE`` writes the same view to FILE as well, to open later with
``rerun FILE``; ``--serve`` serves it even with a display.

    clipfix-view --connect tcp/127.0.0.1:7447 --cell cell0
    clipfix-view --connect tcp/127.0.0.1:7447 --save run.rrd     # headless: the file alone

Exit codes: 0 stopped by SIGINT/SIGTERM (the file complete); 2 bad arguments;
3 no viewer could be started or served (a port taken, the viewer missing).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import socket
import sys
import time
import urllib.parse
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import rerun as rr
import rerun.blueprint as rrb

from common.bus import Bus, Inbox, add_bus_arguments
from common.cli import add_log_level, parser_from_doc, run_in_background
from common.errors import ClipFixError, ConfigError, MessageError
from common.node import Exit, Node, Running, Setup, add_cell_argument, run_node
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import (
    ArmState,
    CableShape,
    ClipTruth,
    ContactEvent,
    Indicators,
    Message,
    MPContext,
    decode,
    max_payload_bytes,
)
from common.wire.vocabulary import Role
from services.core.view import DETECTORS, TIMELINE, Logged, Series, ViewModel
from sim.scene import Scene, load_scene

logger = logging.getLogger("clipfix.view")

ROLE = Role.VIEW
APPLICATION_ID = "clipfix"
FRAME_HZ = 30.0  # the loop, and so the 3D scene [Hz, wall]
# Of the 1 kHz indicators, one in this many is drawn: 200 Hz of sim time, finer than a
# plot's pixels over a fixing's seconds, and a fifth of the decoding.
PLOT_EVERY = 5
INDICATOR_RING = 4096  # 4 s of 1 kHz indicators: a frame takes ~33
# Events, contexts and truth windows are never dropped: rings far larger than a frame's worth
# (the truth's 100 Hz, a handful of events and contexts a second).
EVENT_RING = 10_000
STATE_RING = 8  # arm states: the newest of each arm is all a frame draws
SHAPE_RING = 2
STATUS_PERIOD_S = 10.0  # the counters in the log [s, wall]
DEFAULT_GRPC_PORT = 9876  # rerun's own defaults
DEFAULT_WEB_PORT = 9090
EXIT_NO_VIEWER = 3
FLUSH_TIMEOUT_S = 10.0  # at exit, how long the sinks may take to take the last of the view [s]

M = TypeVar("M", bound=Message)
T = TypeVar("T")  # what a drawing takes: a message, or a batch of them
E = TypeVar("E", Logged, Series)  # what it gives


# --------------------------------------------------------------------------- where the view goes


@dataclass(frozen=True)
class SinkPlan:
    """Where the view is sent: a spawned native viewer, a served one, a file; any together."""

    spawn: bool
    serve: bool
    save: Path | None


def has_display(env: dict[str, str] | os._Environ[str] = os.environ, platform: str = sys.platform) -> bool:
    """True where a native window can open: on macOS and Windows, elsewhere with an X or Wayland display."""
    if platform in ("darwin", "win32"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def sink_plan(save: Path | None, serve: bool, display: bool) -> SinkPlan:
    """Decide where the view goes.

    With a display the native viewer is spawned (unless ``serve``); without
    one a ``save`` file is enough, and with neither the view is served, so
    that something can show it. ``save`` is written in every case.
    """
    spawn = display and not serve
    return SinkPlan(spawn=spawn, serve=serve or (not spawn and save is None), save=save)


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _viewer_executable() -> str | None:
    """The ``rerun`` viewer beside this interpreter (the wheel installs it there), else on PATH."""
    here = Path(sys.executable).parent / "rerun"
    return str(here) if here.exists() else shutil.which("rerun")


def blueprint() -> rrb.Blueprint:
    """The layout: the 3D scene on the left; forces, ratios, states and the events on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="cell"),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin="plots",
                    contents=["plots/forces/**", "plots/markers/mp", "plots/markers/truth"],
                    name="forces [N]",
                ),
                rrb.TimeSeriesView(origin="plots", contents=["plots/rho/**"], name="ρ_e, ρ_c, μ ± Zσ"),
                rrb.TimeSeriesView(
                    origin="plots", contents=["plots/states/**", "plots/markers/zeta/**"], name="detectors"
                ),
                rrb.TextLogView(origin="events", name="events"),
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def open_sinks(rec: rr.RecordingStream, plan: SinkPlan, grpc_port: int, web_port: int) -> list[str]:
    """Attach the plan's sinks to ``rec``; returns what to tell the user, a line each.

    Raises:
        ClipFixError: the viewer cannot be spawned or served (a port taken, no viewer).
    """
    sinks: list[Any] = []
    said: list[str] = []
    if plan.spawn:
        exe = _viewer_executable()
        if exe is None:
            raise ClipFixError("no rerun viewer found beside this Python or on PATH (pip install rerun-sdk)")
        # As rerun does: a viewer already listening on the port is sent the new recording
        # (one window for run after run); otherwise one is started there.
        port = grpc_port
        try:
            rr.spawn(port=port, connect=False, executable_path=exe, hide_welcome_screen=True, recording=rec)
        except Exception as exc:  # rerun raises several kinds; none is fatal to the cell
            raise ClipFixError(f"could not spawn the rerun viewer {exe}: {exc}") from exc
        sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/relay"))
        said.append(f"the view goes to the rerun viewer on port {port} (started unless one was open)")
    if plan.serve:
        port = grpc_port if _port_free(grpc_port) else _free_port()
        relay = rr.RelayServerSink("127.0.0.1", port)
        sinks.append(relay)
        uri = f"rerun+http://127.0.0.1:{port}/relay"
        said.append(f"view served at {uri}: open it with `rerun {uri}`")
    if plan.save is not None:
        sinks.append(rr.FileSink(plan.save))
        said.append(f"writing the view to {plan.save}; open it later with `rerun {plan.save}`")
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint())
        if plan.serve:
            web = web_port if _port_free(web_port) else _free_port()
            rr.serve_web_viewer(web_port=web, open_browser=False, connect_to=uri)
            said.append(f"or in a browser: http://127.0.0.1:{web}/?url={urllib.parse.quote(uri, safe='')}")
    except Exception as exc:
        raise ClipFixError(f"could not open the view's sinks: {exc}") from exc
    return said


def close_sinks(rec: rr.RecordingStream) -> None:
    """Flush every sink and close them (a file's footer is written here).

    A viewer that went away (its window closed) fails the flush of its sink:
    logged, and the others, the file among them, are still closed.
    """
    try:
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
    except Exception as exc:  # rerun raises RuntimeError for a sink it cannot reach
        logger.warning("could not flush the view to every sink: %s", exc)
    rec.disconnect()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# --------------------------------------------------------------------------- the node


class ViewNode:
    """The view over any bus: inboxes filled on the bus thread, drawn by :meth:`frame` on the caller's.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        model: the pure mapping from messages to entities.
        rec: the rerun recording the entities go to.
    """

    def __init__(self, bus: Bus, keys: Keys, model: ViewModel, rec: rr.RecordingStream) -> None:
        self.bus = bus
        self.keys = keys
        self.model = model
        self.rec = rec
        self.bad = 0  # samples skipped here: undecodable, or refused by the drawing
        self.drawn = 0  # entities and series logged
        self.indicators_seen = 0
        self._log = ThrottledLog(logger)
        # Raw where only some samples are decoded; decoded where every one is drawn.
        self._states = bus.queue_raw(keys.arm_state_all(), maxlen=STATE_RING, keep_latest=True)
        self._sim_shape = bus.queue_raw(keys.sim_shape(), maxlen=SHAPE_RING, keep_latest=True)
        self._vision_shape = bus.queue_raw(keys.vision_shape(), maxlen=SHAPE_RING, keep_latest=True)
        self._indicators = bus.queue_raw(keys.estimator_indicators(), maxlen=INDICATOR_RING, keep_latest=True)
        self._events = bus.queue(
            keys.estimator_events(), maxlen=EVENT_RING, keep_latest=True, expect=ContactEvent
        )
        self._contexts = bus.queue(
            keys.supervisor_context(), maxlen=EVENT_RING, keep_latest=True, expect=MPContext
        )
        self._truth = bus.queue(keys.sim_truth(), maxlen=EVENT_RING, keep_latest=True, expect=ClipTruth)
        self._inboxes: dict[str, Inbox[Any]] = {
            "states": self._states,
            "sim_shape": self._sim_shape,
            "vision_shape": self._vision_shape,
            "indicators": self._indicators,
            "events": self._events,
            "contexts": self._contexts,
            "truth": self._truth,
        }
        self._draw(self.model.static())

    # -- decoding and drawing, each guarded: a bad sample is counted, never raised
    def _decode(self, key: str, data: bytes, expect: type[M]) -> M | None:
        try:
            if len(data) > max_payload_bytes(expect):
                raise MessageError(expect.KIND, "payload", f"{len(data)} bytes, over its cap")
            return decode(data, expect)
        except MessageError as exc:
            self.bad += 1
            self._log.warning(key, "%s: skipped a sample: %s (%d so far)", key, exc, self.bad)
            return None

    def _guarded(self, what: str, make: Callable[[T], list[E]], msg: T) -> list[E]:
        try:
            return make(msg)
        except Exception as exc:  # a message that passed decoding but cannot be drawn (e.g. a bad q)
            self.bad += 1
            self._log.warning(what, "could not draw a %s: %s (%d skipped so far)", what, exc, self.bad)
            return []

    def _draw(self, entries: list[Logged]) -> None:
        for e in entries:
            if e.stamp_ns is None:
                self.rec.log(e.path, e.entity, static=True)
            else:
                self.rec.set_time(TIMELINE, duration=e.stamp_ns * 1e-9)
                self.rec.log(e.path, e.entity)
            self.drawn += 1

    def _send(self, series: list[Series]) -> None:
        for s in series:
            self.rec.send_columns(
                s.path,
                indexes=[rr.TimeColumn(TIMELINE, duration=s.stamp_ns * 1e-9)],
                columns=rr.Scalars.columns(scalars=s.values),
            )
            self.drawn += 1

    def _latest(self, inbox: Inbox[tuple[str, bytes]]) -> dict[str, bytes]:
        """The newest payload of each key waiting in ``inbox`` (the rest are decimated away)."""
        return {key: data for key, data in inbox.drain()}

    def frame(self) -> None:
        """Draw what arrived since the last frame."""
        m = self.model
        for msg in [*self._contexts.drain(), *self._events.drain(), *self._truth.drain()]:
            self._draw(self._guarded(msg.KIND, m.update, msg))
        for key, data in self._latest(self._states).items():
            if (state := self._decode(key, data, ArmState)) is not None:
                self._draw(self._guarded("arm state", m.arm, state))
        for inbox in (self._sim_shape, self._vision_shape):
            for key, data in self._latest(inbox).items():
                if (shape := self._decode(key, data, CableShape)) is not None:
                    self._draw(self._guarded("cable shape", m.shape, shape))
        batch: list[Indicators] = []
        for key, data in self._indicators.drain():
            self.indicators_seen += 1
            if self.indicators_seen % PLOT_EVERY:
                continue
            if (ind := self._decode(key, data, Indicators)) is not None:
                batch.append(ind)
        self._send(self._guarded("indicators", m.indicators, batch))

    @property
    def bad_samples(self) -> int:
        """Samples skipped: undecodable (here or on the bus) or refused by the drawing."""
        return self.bus.decode_errors + self.bad

    def status(self) -> str:
        """One line of counters for the log (drops on latest-value topics are the decimation)."""
        dropped = " ".join(f"{name}={inbox.dropped}" for name, inbox in self._inboxes.items())
        return f"drawn={self.drawn} markers={self.model.markers} bad={self.bad_samples} dropped: {dropped}"

    @property
    def events_dropped(self) -> int:
        """Events, contexts or truth windows lost to a full inbox (0 unless the view stalled for long)."""
        return self._events.dropped + self._contexts.dropped + self._truth.dropped

    def close(self) -> None:
        for inbox in self._inboxes.values():
            inbox.undeclare()


# --------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-view", __doc__, epilog_from=1)
    add_cell_argument(p)
    p.add_argument(
        "--scene", help="the cell's scene TOML file, for its board and clips (default: the built-in one)"
    )
    p.add_argument(
        "--save", metavar="FILE.rrd", help="also write the view to FILE (open it later: rerun FILE)"
    )
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve the view (gRPC relay + web viewer on loopback) instead of spawning a window",
    )
    p.add_argument(
        "--grpc-port", type=int, default=DEFAULT_GRPC_PORT, help="the viewer's gRPC port (default 9876)"
    )
    p.add_argument(
        "--web-port", type=int, default=DEFAULT_WEB_PORT, help="the web viewer's port (default 9090)"
    )
    add_log_level(p)
    add_bus_arguments(p)
    return p


@dataclass
class _Viewing:
    """The scene drawn, the file to save to, and the recording stream ``prepare`` opens."""

    scene: Scene
    save: Path | None
    rec: rr.RecordingStream | None = None


def configure(args: argparse.Namespace, keys: Keys) -> _Viewing:
    """The scene and the sinks' options from the command line."""
    scene: Scene = load_scene(args.scene)
    save = Path(args.save) if args.save else None
    if save is not None and not save.parent.is_dir():
        raise ConfigError("save", args.save, "must be a file in an existing folder")
    for name in ("grpc_port", "web_port"):
        if not 1 <= getattr(args, name) <= 65535:
            raise ConfigError(name.replace("_", "-"), getattr(args, name), "must be a port in [1, 65535]")
    return _Viewing(scene, save)


def prepare(setup: Setup[_Viewing], stack: ExitStack) -> None:
    """Open the viewer's sinks before the bus (none opens: EXIT_NO_VIEWER); they close after it."""
    args, viewing = setup.args, setup.config
    run_in_background()  # off the 1 kHz path: the sim and the estimator get the core first
    plan = sink_plan(viewing.save, args.serve, has_display())
    if not has_display() and not args.serve:
        logger.info(
            "no display: %s", "the file alone" if viewing.save is not None else "serving the view instead"
        )
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{args.cell}-{time.time_ns()}")
    try:
        for line in open_sinks(rec, plan, args.grpc_port, args.web_port):
            logger.info("%s", line)
    except ClipFixError as exc:
        logger.error("%s", exc)
        raise Exit(EXIT_NO_VIEWER) from exc
    viewing.rec = rec
    stack.callback(close_sinks, rec)
    logger.info(
        "scene %s, cell %s, bus %s; detectors %s",
        viewing.scene.name,
        args.cell,
        setup.bus_config,
        ", ".join(DETECTORS),
    )


def serve(run: Running[_Viewing]) -> int:
    """Draw a frame at FRAME_HZ until shutdown."""
    rec = run.config.rec
    if rec is None:
        raise RuntimeError("serve() before prepare() opened the recording stream")
    period = 1.0 / FRAME_HZ
    node = ViewNode(run.bus, run.keys, ViewModel(run.config.scene), rec)
    run.alive()
    last_status = time.monotonic()
    try:
        while not run.shutdown.wait(period):
            node.frame()
            if time.monotonic() - last_status >= STATUS_PERIOD_S:
                logger.info("status: %s", node.status())
                last_status = time.monotonic()
        node.frame()  # what came in since the last frame
    finally:
        node.close()
        logger.info("stopped: %s", node.status())
        if node.events_dropped:
            logger.warning("%d events, contexts or truth windows were dropped", node.events_dropped)
    return 0


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-view", ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
