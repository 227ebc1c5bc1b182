"""The supervisor's commander side: publishers, status, MP set-points and the one wait on the cell."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from common.bus import Bus
from common.clock import CLOCK_TOKEN_ROLE
from common.primitives import ARMS, FixtureFrame, SkillParams, set_points
from common.renewal import Renewer
from common.setpoints import armed
from common.wire.keys import Keys
from common.wire.messages import (
    VISION_CLOCK_ROLE,
    ArmState,
    CableShape,
    ClipTruth,
    ContactEvent,
    MPContext,
    SimStatus,
    SupervisorStatus,
)
from common.wire.vocabulary import MP, Role
from services.core.supervisor import Ranges, ResampleRule
from services.core.tracking import TrackingConfig
from services.supervisor.clock import LockstepIntake
from services.supervisor.config import DEFAULT_CONFIG, DEFAULT_RANGES, SupervisorConfig
from services.supervisor.link import DETECTOR, Aborted, Link, SafetyStop, SimRestarted
from services.supervisor.status import Status
from sim.scene import Scene

logger = logging.getLogger("clipfix.supervisor")

# The commander id on this process's set-points. Messages carry plain strings: a
# word of common.wire.vocabulary goes into one as its value.
COMMANDER: str = Role.SUPERVISOR.value


class Commander:
    """The supervisor as the cell's commander: its bus side, status, set-points and the one wait.

    The skill (``services.supervisor.skill``), shape tracking
    (``services.supervisor.tracking``) and the route (``services.supervisor.route``)
    build on it.

    Args:
        bus: an open bus to the cell.
        keys: the cell's keys.
        scene: the scene as designed (the fixtures' δz is unknown here).
        estimation: use the contact estimator (False: the paper's prior skill).
        seed: seeds the parameter sampling.
        max_iterations: iterations per fixture before it fails.
        ranges: the first iteration's sampling ranges.
        rule: how failures move the ranges.
        lockstep: follow the sim's lock-step clock (``services.supervisor.clock``).
        config: timing, limits and tolerances.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        scene: Scene,
        *,
        estimation: bool = True,
        seed: int = 0,
        max_iterations: int = 8,
        ranges: Ranges = DEFAULT_RANGES,
        rule: ResampleRule | None = None,
        lockstep: bool = False,
        config: SupervisorConfig = DEFAULT_CONFIG,
    ) -> None:
        self.config = config
        self.bus = bus
        self.keys = keys
        self.scene = scene
        self.estimation = estimation
        self.master = scene.cable.master
        self.follower = scene.cable.follower
        self.frames = {f.name: FixtureFrame(f.name, *scene.design_frame(f.name)) for f in scene.fixtures}
        self.tracking = TrackingConfig(span_m=scene.cable.span_m, approach_m=scene.cable.approach_m)
        self.base = SkillParams(half_span_m=scene.cable.span_m / 2, approach_m=scene.cable.approach_m)
        self.rng = np.random.default_rng(seed)
        self.max_iterations = max_iterations
        self.ranges = ranges
        self.rule = rule or ResampleRule()
        self.link = Link(config=config)
        self.abort_requested = threading.Event()
        self.frame = self.frames[scene.cable.start_fixture]
        self.mp_id = 0
        self._status_lock = threading.Lock()
        self._status_seq = 0
        self._st = Status(fixtures_total=len(scene.fixtures))
        if not lockstep:  # in lock-step the clock's intake takes these (below)
            self.link.state_inboxes = {
                a: bus.queue(keys.arm_state(a), maxlen=1, keep_latest=True, expect=ArmState) for a in ARMS
            }
            # Never blocking: when the loop is busy planning, the oldest truth goes first.
            self.link.truth_inbox = bus.queue(
                keys.sim_truth(), maxlen=config.truth_inbox_depth, keep_latest=True, expect=ClipTruth
            )
            # The skill's detector only: the baselines' events, which come in the same
            # milliseconds, would be decoded here for nothing, on the estimator's CPU.
            bus.subscribe(keys.estimator_event(DETECTOR), self.link.on_event, expect=ContactEvent)
            bus.subscribe(keys.vision_shape(), self.link.on_shape, expect=CableShape)
            bus.subscribe(keys.sim_status(), self.link.on_status, expect=SimStatus)
        self._ctx = bus.publisher(keys.supervisor_context(), express=True, drop=False)
        self._cmd = {a: bus.publisher(keys.arm_command(a), express=True, drop=False) for a in ARMS}
        self._grip = {a: bus.publisher(keys.gripper_command(a), express=True, drop=False) for a in ARMS}
        self._status = bus.publisher(keys.supervisor_status(), drop=False)
        # Renewals keep the pushing set-points alive in the sim (``sim.safety``).
        self._renewer = Renewer(bus, keys, COMMANDER, ARMS)
        self._restarts_seen = 0
        bus.serve(keys.supervisor_query("status"), lambda _: self.status_message())
        bus.serve(keys.supervisor_query("abort"), self._on_abort)
        bus.declare_alive(keys.alive(Role.COMMANDER, COMMANDER))
        if lockstep:
            # Vision is waited for if it follows the clock now (its token is up before it
            # declares itself alive); a stub started later is taken as it comes.
            vision = bool(bus.alive_now(keys.alive(CLOCK_TOKEN_ROLE, VISION_CLOCK_ROLE)))
            if not vision:
                logger.info("lock-step: no vision stub on the clock; its frames are taken as they come")
            # Last: its clock token lets the sim's first tick start.
            step_ticks = max(1, round(config.poll_s / scene.control_period_s))
            self.link.clock = LockstepIntake(
                bus, keys, ARMS, role=COMMANDER, detector=DETECTOR, estimation=estimation, vision=vision,
                period_s=scene.control_period_s, step_ticks=step_ticks,
            )  # fmt: skip

    # -------------------------------------------------------------- status
    def status_message(self) -> SupervisorStatus:
        with self._status_lock:
            st = self._st
            self._status_seq += 1
            seq = self._status_seq
        return st.message_at(
            stamp_ns=int(self.link.sim_time() * 1e9),
            seq=seq,
            mode="estimation" if self.estimation else "baseline",
            wall_ns=time.monotonic_ns(),
        )

    def _set(self, **changes: Any) -> None:
        """Change the status (fields of :class:`Status`) and publish it."""
        with self._status_lock:
            self._st = replace(self._st, **changes)
        self._status.put(self.status_message())

    def _on_abort(self, _: bytes | None) -> SupervisorStatus:
        logger.warning("abort requested")
        self.abort_requested.set()
        with self._status_lock:
            self._st = replace(self._st, message="abort requested")
        return self.status_message()

    # ------------------------------------------------------------ plumbing
    def _next_context(self, mp: MP, attempt: int) -> int:
        """Take the next mp_id and publish its MPContext."""
        self.mp_id += 1
        frame = self.frame
        self._ctx.put(
            MPContext(
                stamp_ns=int(self.link.sim_time() * 1e9),
                seq=self.mp_id,
                commander=COMMANDER,
                mp_id=self.mp_id,
                mp_name=mp.value,
                attempt=attempt,
                fixture=frame.name,
                frame_pos_m=np.array(frame.pos_m),
                frame_quat_wxyz=np.array(frame.quat_wxyz),
                wall_ns=time.monotonic_ns(),
            )
        )
        return self.mp_id

    def _send(self, mp: MP, p: SkillParams, attempt: int, **kw: object) -> None:
        """Publish the MP's context, then both arms' set-points, applied at once."""
        self._put_mp(mp, p, attempt, None, **kw)
        self._set(mp=mp, zeta=self.link.zeta(attempt) if self.estimation else ())
        logger.info("attempt %d: %s (h=%+.1f mm, F=%.1f N)", attempt, mp, p.height_m * 1e3, p.F_push_n)

    def _arm(self, mp: MP, p: SkillParams, attempt: int, zeta: tuple[int, ...], **kw: object) -> int:
        """Arm MP ``mp`` in the sim to fire on the estimator's ``zeta`` for ``attempt``.

        Sent after the MP it guards (a set-point without a trigger disarms the
        arm). Its context goes out now: the estimator keys contexts by mp_id,
        so it reads the ticks right from the switch on. Returns the mp_id.
        """
        mp_id = self._put_mp(mp, p, attempt, zeta, **kw)
        logger.info("attempt %d: %s armed on zeta %s", attempt, mp, list(zeta))
        return mp_id

    def _put_mp(
        self, mp: MP, p: SkillParams, attempt: int, trigger: tuple[int, ...] | None, **kw: object
    ) -> int:
        """The MP's context, then both arms' set-points, armed on ``trigger`` if given; its mp_id."""
        mp_id = self._next_context(mp, attempt)
        for c in set_points(mp.value, self.frame, p, commander=COMMANDER, mp_id=mp_id, **kw):  # type: ignore[arg-type]
            self._cmd[c.arm].put(c if trigger is None else armed(c, DETECTOR, attempt, trigger))
            self.link.count()
        return mp_id

    def _switched(self, mp: MP, mp_id: int, attempt: int) -> bool:
        """Whether the reflex ``mp_id`` fired; if so, say so in the status."""
        if not self.link.in_force(mp_id):
            return False
        self._set(mp=mp, zeta=self.link.zeta(attempt))
        logger.info("attempt %d: %s (the sim's reflex)", attempt, mp)
        return True

    def _until(self, done: Callable[[], bool], sim_s: float, *, look: bool = True) -> bool:
        """Wait until ``done()`` or ``sim_s`` of sim time passed; whether ``done()``.

        The one wait on the cell: world time passes only here (``Link.advance``).
        ``look=False``: nothing to look at on the way (:meth:`_wait`), so in
        lock-step the cell runs to the end in one step.
        """
        end = self.link.sim_time() + sim_s
        deadline = time.monotonic() + sim_s * 20 + 30
        while self.link.sim_time() < end:
            if self.abort_requested.is_set():
                raise Aborted
            if (fault := self.link.fault) is not None:
                raise SafetyStop(*fault)
            if self.link.restarts != self._restarts_seen:
                self._restarts_seen = self.link.restarts
                raise SimRestarted
            self._renewer.due(self.link.sim_time())
            if done():
                return True
            if time.monotonic() > deadline:
                raise TimeoutError("the cell stopped publishing state")
            self.link.advance(self.abort_requested.is_set, None if look else end)
        return bool(done())

    def _wait(self, sim_s: float) -> None:
        self._until(lambda: False, sim_s, look=False)

    def _mean_hands(self) -> np.ndarray:
        """The hands' mean position (3,) in the active fixture's object frame [m]."""
        return np.mean(list(self.link.hands(self.frame).values()), axis=0)

    def _mean_y(self) -> float:
        return float(self._mean_hands()[1])

    def _mean_z(self) -> float:
        return float(self._mean_hands()[2])
