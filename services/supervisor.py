"""The shape-control supervisor: Algorithm 1 over a scene's route, and its CLI.

For each fixture of the route: shape tracking brings the hands there
(``services.core.tracking``: the master carries the cable's end, the follower
regrasps the cable from the vision shape), then clip fixing runs in
iterations. Each iteration samples the hand height x_h^z and F_push, runs the
MPs (stretch, contact until the estimator's CEI, pause until still, insertion
until its CCI reports the detachment, fixed), reads the contact-state sequence
zeta, and after a failure retreats, moves the sampling ranges by the anomaly
(``services.core.supervisor``) and tries again, up to an iteration limit.

The switches on the estimator's events (contact -> pause, insertion -> fixed)
are reflexes: the supervisor sends each with its MP, armed with the event that
fires it, and the sim switches by itself at the next tick after the estimator
reports that event (``sim.reflex``); the supervisor only learns of it from the
mp_id the arms report. So the reaction does not wait for the supervisor.
``--no-estimation`` runs the paper's prior skill instead: contact ends when the
hands stop (velocity), the push rises on a fixed schedule, nominal parameters
(δz assumed 0), one iteration, no diagnosis.

Both modes label each fixture's outcome from the sim's ground truth as well
(``truth``): for evaluation only, never to steer.

Every wait on the cell is one primitive (``Supervisor._until``), and world
time passes only there (``Link.advance``): in real time it sleeps a poll;
on the lock-step clock (``--lockstep``, ``services.supervisor_clock``) it
acks the tick in hand and takes the next, so a run depends on its seed alone.

    clipfix-supervisor run --connect tcp/127.0.0.1:7447            # the scene's route
    clipfix-supervisor run --lockstep --connect ...                 # on the sim's lock-step clock
    clipfix-supervisor run --fixture P2 --connect ...               # one fixture
    clipfix-supervisor status --connect ...                         # where it is
    clipfix-supervisor abort --connect ...                          # stop, forces off

Exit codes of ``run``: 0 every fixture fixed; 1 a fixture failed, the run was
aborted or the cell was not up; 2 bad arguments; 4 the ``--result-file`` could
not be written (disk full, no permission: the result is still printed on
stdout). The result file is written whole (a temporary file, renamed), so a
reader never sees part of one.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from common.bus import Bus, BusConfig, Inbox, Shutdown, ZenohBus, add_bus_arguments
from common.cli import EXIT_WRITE_FAILED, add_log_level, refuse, run_in_background, start_logging
from common.clock import CLOCK_TOKEN_ROLE
from common.errors import ClipFixError
from common.files import WriteFailed, write_text
from common.frames import insertion_axis, quat_to_mat
from common.keys import Keys
from common.messages import (
    SKILL_DETECTOR,
    VISION_CLOCK_ROLE,
    ArmState,
    CableShape,
    ClipTruth,
    ContactEvent,
    GripperCommand,
    MPContext,
    SimStatus,
    SupervisorStatus,
)
from common.primitives import ARMS, RETREAT_SPEED_M_S, FixtureFrame, SkillParams, object_coords, set_points
from common.renewal import Renewer
from common.setpoints import armed, mp_command
from services.core.supervisor import (
    DEFAULT_LIMITS,
    LIMIT_EVENTS,
    MP,
    Attempt,
    Event,
    Outcome,
    Ranges,
    ResampleRule,
    Seen,
    cable_y_at_clip,
    next_mp,
    passed_clip,
    sample,
    update,
    where_seen,
)
from services.core.tracking import (
    Frame,
    PlanError,
    TrackingConfig,
    check_path,
    follower_carry,
    follower_lift,
    follower_path,
    interpolate,
    master_path,
    point_along,
)
from services.supervisor_clock import LockstepIntake
from sim.scene import Scene, load_scene

logger = logging.getLogger("clipfix.supervisor")

COMMANDER = "supervisor"
DETECTOR = SKILL_DETECTOR  # the estimator's detector the skill reads
START_TIMEOUT_S = 60.0
APPROACH_SETTLE_S = 0.4
STRETCH_S = 0.3
CONTACT_TIME_LIMIT_S = DEFAULT_LIMITS[MP.CONTACT].time_s
CONTACT_TRAVEL_LIMIT_M = DEFAULT_LIMITS[MP.CONTACT].displacement_m
PAUSE_MIN_S = 0.3
PAUSE_MAX_S = DEFAULT_LIMITS[MP.PAUSE].time_s
PAUSE_TRAVEL_LIMIT_M = DEFAULT_LIMITS[MP.PAUSE].displacement_m
INSERTION_TRAVEL_LIMIT_M = DEFAULT_LIMITS[MP.INSERTION].displacement_m
STILL_M_S = 0.002
SETTLED_FOR_S = 0.1  # baseline: the contact MP ends once the hands were still this long
INSERTION_EXTRA_S = 0.5
FIXED_S = 0.3
RETREAT_TIMEOUT_S = 10.0
# Hands behind the clip rise this much before backing out [m]: the clips stand
# 8-9 mm above their throat, which may sit 10 mm above its design height.
LIFT_M = 0.025
LIFT_TIMEOUT_S = 3.0  # 25 mm at the retreat's 50 mm/s takes 0.5 s
ARRIVED_M = 0.004
HALF_SPAN_MIN_M, HALF_SPAN_MAX_M = 0.04, 0.09  # what the stretched segment may measure
# The loop's wait between checks of its conditions [s of wall time; in lock-step, of sim time].
POLL_S = 0.002
FORCE_RECORD_SAMPLES = 100  # polls (POLL_S each) at the end of the insertion: its last ~0.2 s
TRUTH_INBOX_DEPTH = 1000  # truth windows held between the loop's reads (10 s at the sim's 100 Hz)
TRACK_SPEED_M_S = 0.05  # shape tracking: hand speed along its path
TRACK_PERIOD_S = 0.02  # shape tracking: one set-point every 20 ms of sim time
TRACK_ARRIVE_S = 2.0  # wait at most this long for a hand to reach its last set-point
CABLE_SETTLE_S = 0.5  # after the master's travel, before reading the shape
GRIP_S = 0.1  # gripper closing/opening time
SHAPE_MAX_AGE_S = 0.5
# The detachment's check by vision: frames observed from VISION_SETTLE_S after the
# switch to "fixed" (the cable has come to rest), at least VISION_MIN_FRAMES of
# them (30 Hz), waited for at most VISION_WAIT_S past the fixed MP.
VISION_SETTLE_S = 0.1
VISION_MIN_FRAMES = 4
VISION_WAIT_S = 0.5
SHAPES_KEPT = 64  # vision frames the link holds (2 s at 30 Hz)
FORCE_TOUCH_N = 1.0  # truth: the cable touched a clip harder than this
# Each arm's preload along y before the push: averaged over this many polls
# (POLL_S apart: ~40 ms, the arms' 0.15 N noise down to ~0.03 N), bounded.
PRELOAD_POLLS = 20
PRELOAD_MAX_S = 0.1  # of sim time, should the polls come slower
PRELOAD_MAX_N = 4.0
MAX_RESTARTS = 3  # sim restarts one fixture may see before the route stops
# The sim's status codes for an arm it held by itself (``sim.safety``, a lost
# commander): the route stops there, reported as a fault, not a failed attempt.
SAFETY_CODES = frozenset(
    ("force_limit", "spring_limit", "target_jump", "setpoint_expired", "estimator_lost",
     "commander_lost", "commander_not_alive")
)  # fmt: skip
DEFAULT_RANGES = Ranges(h_lo_m=-0.002, h_hi_m=0.002, F_lo_n=15.0, F_hi_n=20.0)
NOMINAL = SkillParams()  # the baseline's fixed parameters: height 0, F_push 20 N


@dataclass
class _AttemptRun:
    """What one attempt's MPs learn on the way, for the next MP and the result."""

    n: int
    height_m: float
    F_push_n: float
    p: SkillParams
    preload: dict[str, float] = field(default_factory=dict)
    travel: float = 0.0  # hands' travel along y during the insertion
    ratio: float = 0.0  # |f_z / f_c| at the end of the insertion
    passed: bool = False  # over the clip: the hands past its rear wall, and vision, if asked, agrees
    t_fixed: float | None = None  # sim time of the reflex to "fixed" (a detachment)
    vision_y_m: float | None = None
    seen: Seen | None = None
    in_undetected: bool = False  # an MP ran to its limit, vision saw the cable in the pocket
    zeta: tuple[int, ...] = ()  # the estimator's, read once the forces were off

    def result(self) -> Attempt:
        return Attempt(
            self.height_m, self.F_push_n, self.zeta, insertion_travel_m=self.travel,
            vertical_ratio=self.ratio, passed_clip=self.passed, vision_y_m=self.vision_y_m, seen=self.seen,
            in_undetected=self.in_undetected,
        )  # fmt: skip


class SafetyStop(Exception):
    """The sim held an arm by its own safety rules (``SAFETY_CODES``): the route stops."""

    def __init__(self, code: str, arm: str, text: str) -> None:
        super().__init__(f"the sim held {arm or 'an arm'}: {code}: {text}")
        self.code = code


class SimRestarted(Exception):
    """The states come from another sim instance: the fixture in work starts over."""


class Aborted(Exception):
    """An abort request arrived."""


@dataclass
class Link:
    """What the supervisor hears from the bus.

    The rare messages (events, shapes, sim status) arrive in bus callbacks. The
    1 kHz ones are pulled: each arm's latest state and the truth samples wait
    in the bus's own buffers until an accessor reads them. A planner has no use
    for every tick, and decoding 3000 messages a second in Python callbacks
    cost this process 40 % of a core that the 1 kHz processes need.

    On the lock-step clock (``clock``) nothing comes in but in :meth:`advance`,
    which takes a whole step of the cell at once: between two steps the
    accessors see a frozen world.
    """

    lock: threading.Lock = field(default_factory=threading.Lock)
    state_inboxes: dict[str, Inbox[ArmState]] = field(default_factory=dict)  # per arm, latest only
    truth_inbox: Inbox[ClipTruth] | None = None
    states: dict[str, ArmState] = field(default_factory=dict)
    zeta_by_attempt: dict[int, tuple[int, ...]] = field(default_factory=dict)
    # Vision frames, newest last (``shape`` is the newest).
    shapes: deque[CableShape] = field(default_factory=lambda: deque(maxlen=SHAPES_KEPT))
    truth: ClipTruth | None = None
    watch_clip: str = ""
    seen: dict[str, bool] = field(default_factory=dict)  # truth flags of watch_clip since reset
    grasp_failed: bool = False
    peaks: dict[str, float] = field(default_factory=dict)  # truth: largest cable force per clip
    in_pocket_now: dict[str, bool] = field(default_factory=dict)  # truth: every clip, latest sample
    pocketed: bool = False  # truth: the watched clip held the cable at some sample since take_peaks
    clock: LockstepIntake | None = None  # the lock-step clock's intake; None: real time
    fault: tuple[str, str, str] | None = None  # the first safety hold: (code, arm, text)
    epoch: int = 0  # the sim instance the states come from (ArmState.epoch; 0: not known yet)
    restarts: int = 0  # times the states' epoch changed: the sim restarted

    def advance(self, stop: Callable[[], bool], until_s: float | None = None) -> None:
        """Let world time pass: a poll's sleep, or in lock-step the next step of the cell.

        Lock-step: acks the tick in hand (with the commands counted) and takes
        the next step's messages, a poll on or, given ``until_s``, at that sim
        time [s] (the caller has nothing to look at before); back without them
        after a while if the cell is silent or ``stop()``, for the caller to
        look at its deadline.
        """
        if self.clock is None:
            time.sleep(POLL_S)
        else:
            self.clock.advance(self, stop, until_s)

    def count(self, n: int = 1) -> None:
        """Lock-step: count ``n`` commands just sent that the sim must take before its next tick."""
        if self.clock is not None:
            self.clock.count(n)

    def pull(self) -> None:
        """Take in the states and truth samples that arrived since the last call (not in lock-step)."""
        if self.clock is not None:
            return  # the world moves in advance() alone
        for inbox in self.state_inboxes.values():
            if (m := inbox.try_recv()) is not None:
                self.on_state(m)
        if self.truth_inbox is not None:
            for t in self.truth_inbox.drain():
                self.on_truth(t)

    def take_peaks(self) -> tuple[dict[str, float], bool]:
        """Since the last call (truth, for the log): each clip's largest cable force, and
        whether the watched clip's pocket held the cable at any sample."""
        self.pull()
        with self.lock:
            out, self.peaks = self.peaks, {}
            pocketed, self.pocketed = self.pocketed, False
        return out, pocketed

    def on_state(self, m: ArmState) -> None:
        with self.lock:
            if m.epoch and self.epoch and m.epoch != self.epoch:
                # Another sim instance: what the last one said no longer holds.
                self.restarts += 1
                self.states.clear()
            self.epoch = m.epoch or self.epoch
            self.states[m.arm] = m

    def on_event(self, m: ContactEvent) -> None:
        if m.detector != DETECTOR:
            return
        with self.lock:
            self.zeta_by_attempt[m.attempt] = tuple(int(z) for z in m.zeta)

    @property
    def shape(self) -> CableShape | None:
        """The newest vision frame."""
        with self.lock:
            return self.shapes[-1] if self.shapes else None

    def on_shape(self, m: CableShape) -> None:
        with self.lock:
            self.shapes.append(m)

    def shapes_since(self, t_s: float) -> list[CableShape]:
        """The vision frames observed at sim time ``t_s`` or later, oldest first."""
        with self.lock:
            return [m for m in self.shapes if m.stamp_ns * 1e-9 >= t_s]

    def on_truth(self, m: ClipTruth) -> None:
        with self.lock:
            for name, f, pocket in zip(m.clips, m.force_n, m.in_pocket, strict=True):
                self.peaks[name] = max(self.peaks.get(name, 0.0), float(f))
                self.in_pocket_now[name] = bool(pocket)
            if self.watch_clip not in m.clips:
                return
            i = m.clips.index(self.watch_clip)
            s = self.seen
            s["in_pocket"] = bool(m.in_pocket[i])  # the latest, not "ever"
            self.pocketed = self.pocketed or bool(m.in_pocket[i])
            s["ever_in_pocket"] = s.get("ever_in_pocket", False) or bool(m.in_pocket[i])
            touched = bool(m.force_n[i] > FORCE_TOUCH_N)
            s["touched"] = s.get("touched", False) or touched
            s["base"] = s.get("base", False) or (bool(m.touching_base[i]) and touched)

    def on_status(self, m: SimStatus) -> None:
        if m.code == "grasp_failed":
            with self.lock:
                self.grasp_failed = True
        elif m.code in SAFETY_CODES:
            with self.lock:
                if self.fault is None:
                    self.fault = (m.code, m.arm, m.message)

    def watch(self, clip: str) -> None:
        with self.lock:
            self.watch_clip = clip
            self.seen = {}
            self.pocketed = False

    def truth_label(self) -> str:
        """What the physics says happened at the watched clip since ``watch``."""
        self.pull()
        with self.lock:
            s = dict(self.seen)
        if not s:
            return "no truth"
        if s.get("in_pocket"):
            return "in pocket"
        if s.get("ever_in_pocket"):
            return "left the pocket"
        if s.get("base"):
            return "blocked at the base"
        if s.get("touched"):
            return "blocked at the opening"
        return "never touched"

    def in_force(self, mp_id: int) -> bool:
        """Whether both arms report set-point ``mp_id`` (or a later one) in force."""
        self.pull()
        with self.lock:
            return len(self.states) == 2 and all(s.mp_id >= mp_id for s in self.states.values())

    def sim_time(self) -> float:
        self.pull()
        with self.lock:
            return min((s.stamp_ns for s in self.states.values()), default=0) * 1e-9

    def zeta(self, attempt: int) -> tuple[int, ...]:
        with self.lock:
            return self.zeta_by_attempt.get(attempt, (0,))

    def hand(self, arm: str) -> np.ndarray:
        self.pull()
        with self.lock:
            return np.array(self.states[arm].O_T_EE[12:15])

    def hands(self, frame: FixtureFrame) -> dict[str, tuple[float, float, float]]:
        self.pull()
        with self.lock:
            return {
                a: tuple(float(v) for v in object_coords(frame, s.O_T_EE[12:15]))  # type: ignore[misc]
                for a, s in self.states.items()
            }

    def vertical_and_insertion(self, frame: FixtureFrame) -> tuple[float, float]:
        """Both arms' O_F_ext_hat_K summed: (f_z world, f_c along the insertion axis)."""
        self.pull()
        ay = insertion_axis(frame.quat_wxyz)
        with self.lock:
            fz = sum(float(s.O_F_ext_hat_K[2]) for s in self.states.values())
            fc = sum(float(np.dot(ay, s.O_F_ext_hat_K[:3])) for s in self.states.values())
        return fz, fc

    def pushes(self, frame: FixtureFrame) -> dict[str, float]:
        """Per arm, O_F_ext_hat_K along the insertion axis: the force it exerts there [N]."""
        self.pull()
        ay = insertion_axis(frame.quat_wxyz)
        with self.lock:
            return {a: float(np.dot(ay, s.O_F_ext_hat_K[:3])) for a, s in self.states.items()}

    def speed(self) -> float:
        self.pull()
        with self.lock:
            return max((float(np.linalg.norm(s.O_dP_EE[:3])) for s in self.states.values()), default=0.0)


@dataclass
class FixtureResult:
    fixture: str
    clip: str
    attempts: list[Attempt]
    outcome: str
    truth: str = ""  # the physics at this clip when its fixing ended
    # The physics at this clip when the route ended: a later fixture may pull the cable out.
    truth_at_end: str = ""
    faults: int = 0  # restarts of this fixture after the sim restarted (not failed attempts)

    def to_json(self) -> dict[str, object]:
        return {
            "fixture": self.fixture,
            "clip": self.clip,
            "iterations": len(self.attempts),
            "outcome": self.outcome,
            "faults": self.faults,
            "truth": self.truth,
            "truth_at_end": self.truth_at_end,
            "attempts": [
                {
                    "height_mm": round(a.height_m * 1e3, 2),
                    "F_push_n": round(a.F_push_n, 2),
                    "zeta": list(a.zeta),
                    "diagnosis": a.outcome.value if a.zeta else "not estimated",
                    "insertion_travel_mm": round(a.insertion_travel_m * 1e3, 2),
                    "vertical_ratio": round(a.vertical_ratio, 4),
                    "passed_clip": a.passed_clip,
                    "vision_y_mm": None if a.vision_y_m is None else round(a.vision_y_m * 1e3, 2),
                    "seen": None if a.seen is None else a.seen.value,
                    "in_undetected": a.in_undetected,
                }
                for a in self.attempts
            ],
        }


class Supervisor:
    """Algorithm 1 against a running cell: the route, clip fixing, shape tracking.

    Args:
        bus: an open bus to the cell.
        keys: the cell's keys.
        scene: the scene as designed (the fixtures' δz is unknown here).
        estimation: use the contact estimator (False: the paper's prior skill).
        seed: seeds the parameter sampling.
        max_iterations: iterations per fixture before it fails.
        ranges: the first iteration's sampling ranges.
        rule: how failures move the ranges.
        lockstep: follow the sim's lock-step clock (``services.supervisor_clock``).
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
    ) -> None:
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
        self.link = Link()
        self.abort_requested = threading.Event()
        self.frame = self.frames[scene.cable.start_fixture]
        self.mp_id = 0
        self._status_lock = threading.Lock()
        self._status_seq = 0
        self._st: dict[str, object] = dict(
            state="starting", fixture="", fixture_index=0, fixtures_total=len(scene.fixtures),
            mp="", iteration=0, zeta=(0,), height_m=0.0, F_push_n=0.0, message="",
        )  # fmt: skip
        if not lockstep:  # in lock-step the clock's intake takes these (below)
            self.link.state_inboxes = {
                a: bus.queue(keys.arm_state(a), maxlen=1, keep_latest=True, expect=ArmState) for a in ARMS
            }
            # Never blocking: when the loop is busy planning, the oldest truth goes first.
            self.link.truth_inbox = bus.queue(
                keys.sim_truth(), maxlen=TRUTH_INBOX_DEPTH, keep_latest=True, expect=ClipTruth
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
        bus.declare_alive(keys.alive("commander", COMMANDER))
        if lockstep:
            # Vision is waited for if it follows the clock now (its token is up before it
            # declares itself alive); a stub started later is taken as it comes.
            vision = bool(bus.alive_now(keys.alive(CLOCK_TOKEN_ROLE, VISION_CLOCK_ROLE)))
            if not vision:
                logger.info("lock-step: no vision stub on the clock; its frames are taken as they come")
            # Last: its clock token lets the sim's first tick start.
            self.link.clock = LockstepIntake(
                bus, keys, ARMS, role=COMMANDER, detector=DETECTOR, estimation=estimation, vision=vision,
                period_s=scene.control_period_s, step_ticks=max(1, round(POLL_S / scene.control_period_s)),
            )  # fmt: skip

    # -------------------------------------------------------------- status
    def status_message(self) -> SupervisorStatus:
        with self._status_lock:
            st = dict(self._st)
            self._status_seq += 1
            seq = self._status_seq
        return SupervisorStatus(
            stamp_ns=int(self.link.sim_time() * 1e9),
            seq=seq,
            state=str(st["state"]),
            mode="estimation" if self.estimation else "baseline",
            fixture=str(st["fixture"]),
            fixture_index=int(st["fixture_index"]),  # type: ignore[call-overload]
            fixtures_total=int(st["fixtures_total"]),  # type: ignore[call-overload]
            mp=str(st["mp"]),
            iteration=int(st["iteration"]),  # type: ignore[call-overload]
            zeta=np.array(st["zeta"], dtype=float),
            height_m=float(st["height_m"]),  # type: ignore[arg-type]
            F_push_n=float(st["F_push_n"]),  # type: ignore[arg-type]
            message=str(st["message"]),
            wall_ns=time.monotonic_ns(),
        )

    def _set(self, **kw: object) -> None:
        with self._status_lock:
            self._st.update(kw)
        self._status.put(self.status_message())

    def _on_abort(self, _: bytes | None) -> SupervisorStatus:
        logger.warning("abort requested")
        self.abort_requested.set()
        with self._status_lock:
            self._st["message"] = "abort requested"
        return self.status_message()

    # ------------------------------------------------------------ plumbing
    def _next_context(self, mp: str, attempt: int) -> int:
        """Take the next mp_id and publish its MPContext."""
        self.mp_id += 1
        frame = self.frame
        self._ctx.put(
            MPContext(
                stamp_ns=int(self.link.sim_time() * 1e9),
                seq=self.mp_id,
                commander=COMMANDER,
                mp_id=self.mp_id,
                mp_name=mp,
                attempt=attempt,
                fixture=frame.name,
                frame_pos_m=np.array(frame.pos_m),
                frame_quat_wxyz=np.array(frame.quat_wxyz),
                wall_ns=time.monotonic_ns(),
            )
        )
        return self.mp_id

    def _send(self, mp: str, p: SkillParams, attempt: int, **kw: object) -> None:
        """Publish the MP's context, then both arms' set-points, applied at once."""
        self._put_mp(mp, p, attempt, None, **kw)
        self._set(mp=mp, zeta=self.link.zeta(attempt) if self.estimation else ())
        logger.info("attempt %d: %s (h=%+.1f mm, F=%.1f N)", attempt, mp, p.height_m * 1e3, p.F_push_n)

    def _arm(self, mp: str, p: SkillParams, attempt: int, zeta: tuple[int, ...], **kw: object) -> int:
        """Arm MP ``mp`` in the sim to fire on the estimator's ``zeta`` for ``attempt``.

        Sent after the MP it guards (a set-point without a trigger disarms the
        arm). Its context goes out now: the estimator keys contexts by mp_id,
        so it reads the ticks right from the switch on. Returns the mp_id.
        """
        mp_id = self._put_mp(mp, p, attempt, zeta, **kw)
        logger.info("attempt %d: %s armed on zeta %s", attempt, mp, list(zeta))
        return mp_id

    def _put_mp(
        self, mp: str, p: SkillParams, attempt: int, trigger: tuple[int, ...] | None, **kw: object
    ) -> int:
        """The MP's context, then both arms' set-points, armed on ``trigger`` if given; its mp_id."""
        mp_id = self._next_context(mp, attempt)
        for c in set_points(mp, self.frame, p, commander=COMMANDER, mp_id=mp_id, **kw):  # type: ignore[arg-type]
            self._cmd[c.arm].put(c if trigger is None else armed(c, DETECTOR, attempt, trigger))
            self.link.count()
        return mp_id

    def _switched(self, mp: str, mp_id: int, attempt: int) -> bool:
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

    # -------------------------------------------------------- clip fixing
    def _params(self, height_m: float, F_push_n: float) -> SkillParams:
        return SkillParams(
            height_m=height_m,
            F_push_n=F_push_n,
            half_span_m=self.base.half_span_m,
            approach_m=self.base.approach_m,
        )

    def _taut(self, p: SkillParams) -> SkillParams:
        """After the stretch: hold the span the hands stretched the segment to.

        The follower's grasp lands within a vertex of ``span_m`` along the cable,
        so the later MPs keep the stretched distance instead of pushing the
        hands back to the nominal one (which would leave the segment slack).
        """
        h = self.link.hands(self.frame)
        half = (h["right"][0] - h["left"][0]) / 2
        return replace(p, half_span_m=float(np.clip(half, HALF_SPAN_MIN_M, HALF_SPAN_MAX_M)))

    def _preload(self) -> dict[str, float]:
        """Per arm, the force it exerts along y while the stretch holds it (the route's pull)."""
        acc: dict[str, list[float]] = {}

        def sampled() -> bool:
            for a, f in self.link.pushes(self.frame).items():
                acc.setdefault(a, []).append(f)
            return bool(acc) and min(len(v) for v in acc.values()) >= PRELOAD_POLLS

        self._until(sampled, PRELOAD_MAX_S)
        out = {a: float(np.clip(np.mean(v), -PRELOAD_MAX_N, PRELOAD_MAX_N)) for a, v in acc.items()}
        logger.info("preload along y: %s", ", ".join(f"{a} {v:+.1f} N" for a, v in sorted(out.items())))
        return out

    def _fixed(self, p: SkillParams, n: int) -> None:
        self._send("fixed", p, n, hold_y_m=self._hands_y())

    def _hands_y(self) -> dict[str, float]:
        return {a: v[1] for a, v in self.link.hands(self.frame).items()}

    def attempt(self, n: int, height_m: float, F_push_n: float, iteration: int = 1) -> Attempt:
        """One clip-fixing iteration with the estimator (the paper's improved skill).

        Walks the skill's graph (``services.core.supervisor.TRANSITIONS``): each
        MP runs until the event that ends it, and the table names the next MP,
        up to DONE. ``n`` is the attempt id the estimator keys zeta by (unique
        over the route); ``iteration`` counts the attempts at this fixture.
        """
        self._set(iteration=iteration, height_m=height_m, F_push_n=F_push_n, zeta=(0,), mp="")
        run = _AttemptRun(n, height_m, F_push_n, self._params(height_m, F_push_n))
        handlers: dict[MP, Callable[[_AttemptRun], Event]] = {
            MP.APPROACH: self._mp_approach,
            MP.STRETCH: self._mp_stretch,
            MP.CONTACT: self._mp_contact,
            MP.PAUSE: self._mp_pause,
            MP.INSERTION: self._mp_insertion,
            MP.FIXED: self._mp_fixed,
            MP.RETREAT: self._mp_retreat,
        }
        mp = MP.APPROACH
        while mp is not MP.DONE:
            event = handlers[mp](run)
            nxt = next_mp(mp, event)
            if nxt is None:
                raise RuntimeError(f"the skill's graph has no edge from {mp} on {event}")
            if event in LIMIT_EVENTS:
                logger.info("attempt %d: %s ended on its %s", n, mp, event.value.replace("_", " "))
            logger.debug("attempt %d: %s -> %s on %s", n, mp, nxt, event)
            mp = nxt
        return run.result()

    def _mp_approach(self, run: _AttemptRun) -> Event:
        self._send("approach", run.p, run.n)
        self._wait(APPROACH_SETTLE_S)
        return Event.ARRIVED

    def _mp_stretch(self, run: _AttemptRun) -> Event:
        self._send("stretch", run.p, run.n)
        self._wait(STRETCH_S)
        run.p = self._taut(run.p)
        if self.estimation:  # the prior skill pushes each arm with half of it
            run.preload = self._preload()
        return Event.STRETCHED

    def _mp_contact(self, run: _AttemptRun) -> Event:
        """Constant push until the estimator's establishment switches the sim to the pause."""
        y0 = self._mean_y()
        self._send("contact", run.p, run.n, preload_y_n=run.preload)
        pause = self._arm("pause", run.p, run.n, (0, 1), preload_y_n=run.preload)
        self._until(
            lambda: self.link.in_force(pause) or self._mean_y() - y0 > CONTACT_TRAVEL_LIMIT_M,
            CONTACT_TIME_LIMIT_S,
        )
        if self._switched("pause", pause, run.n):
            return Event.ESTABLISHED
        self._fixed(run.p, run.n)  # forces off before the retreat
        return Event.DISPLACEMENT_LIMIT if self._mean_y() - y0 > CONTACT_TRAVEL_LIMIT_M else Event.TIME_LIMIT

    def _mp_pause(self, run: _AttemptRun) -> Event:
        """The push held until the hands are still (at least PAUSE_MIN_S)."""
        t0, y0 = self.link.sim_time(), self._mean_y()
        self._until(
            lambda: (
                (self.link.sim_time() - t0 >= PAUSE_MIN_S and self.link.speed() < STILL_M_S)
                or self._mean_y() - y0 > PAUSE_TRAVEL_LIMIT_M
            ),
            PAUSE_MAX_S,
        )
        if self._mean_y() - y0 > PAUSE_TRAVEL_LIMIT_M:
            self._fixed(run.p, run.n)
            return Event.SEEN_IN if self._seen_in(run, MP.PAUSE) else Event.DISPLACEMENT_LIMIT
        if self.link.speed() >= STILL_M_S:
            self._fixed(run.p, run.n)
            return Event.TIME_LIMIT
        return Event.STILL

    def _mp_insertion(self, run: _AttemptRun) -> Event:
        """The rising push until the estimator's detachment switches the sim to "fixed"."""
        p, n = run.p, run.n
        y_ins = self._mean_y()
        self._send("insertion", p, n, preload_y_n=run.preload)
        # With no stiffness along y, the fixed MP's y target holds nothing.
        fixed = self._arm("fixed", p, n, (0, 1, 0), hold_y_m=self._hands_y())
        record: deque[tuple[float, float]] = deque(maxlen=FORCE_RECORD_SAMPLES)

        def detached_or_limit() -> bool:
            record.append(self.link.vertical_and_insertion(self.frame))
            return self.link.in_force(fixed) or self._mean_y() - y_ins > INSERTION_TRAVEL_LIMIT_M

        self._until(detached_or_limit, p.T_push_s + INSERTION_EXTRA_S)
        run.travel = self._mean_y() - y_ins
        fz = float(np.mean([r[0] for r in record])) if record else 0.0
        fc = float(np.mean([r[1] for r in record])) if record else 0.0
        run.ratio = fz / fc if abs(fc) > 1e-6 else 0.0
        spec = self.scene.fixture(self.frame.name).spec
        hold_y = self._mean_y()
        run.passed = self._passed_clip(hold_y)
        if self._switched("fixed", fixed, n):
            run.t_fixed = self.link.sim_time()
            beyond = hold_y - (spec.rear_wall_y_m + self.scene.cable.cable.radius_m)
            logger.info(
                "detachment with the hands %.1f mm %s the rear wall%s", abs(beyond) * 1e3,
                "past" if beyond > 0 else "short of", ": the cable went over the clip" if run.passed else "",
            )  # fmt: skip
            return Event.DETACHED
        self._fixed(p, n)
        if (run.passed or run.travel > INSERTION_TRAVEL_LIMIT_M) and self._seen_in(run, MP.INSERTION):
            return Event.SEEN_IN
        if run.travel > INSERTION_TRAVEL_LIMIT_M:
            logger.info("insertion: %.0f mm, no detachment", run.travel * 1e3)
            return Event.DISPLACEMENT_LIMIT
        return Event.TIME_LIMIT

    def _seen_in(self, run: _AttemptRun, mp: MP) -> bool:
        """``mp`` ran to a limit with the hands gone on (forces off): is the cable in the pocket?

        Hands that went on 2 cm after an establishment (the pause), or past the
        rear wall with no detachment (the insertion), either took the cable
        into the pocket unseen by the estimator (near the top of a clip's
        opening the contact push alone opens it: C3 3-5 mm high, during the
        pause, where no detachment is watched for), dragged it over the clip's
        top, or bent the taut segment round the clip's front (blocked at the
        base: the hands went 6 mm past C3's rear wall under a 20 N push).
        Where the hands are cannot tell these apart; where the cable crosses
        the clip can (``services.core.supervisor``, module notes). True: seen
        in the pocket, the attempt goes on to fixed. Otherwise seen behind,
        with the hands past the wall, is over the clip; in front, a blockage;
        without vision the hands decide as before.
        """
        t = self.link.sim_time()
        run.vision_y_m, run.seen = self._check_by_vision(t)
        if run.seen == Seen.POCKET:
            logger.info("%s: the clip took the cable with no detachment detected (vision: in the pocket)", mp)
            run.in_undetected = True
            run.t_fixed = t
            return True
        if run.seen is not None:
            run.passed = run.seen == Seen.BEHIND and self._passed_clip()
        logger.info(
            "%s: the hands went on, the cable %s", mp,
            "over the clip" if run.passed else "not seen" if run.seen is None
            else f"{run.seen.value}: blocked (bent round the clip)",
        )  # fmt: skip
        return False

    def _passed_clip(self, hands_y_m: float | None = None) -> bool:
        """Are the hands (now, or at ``hands_y_m``) past the active clip's rear wall?"""
        spec = self.scene.fixture(self.frame.name).spec
        y = self._mean_y() if hands_y_m is None else hands_y_m
        return passed_clip(y, spec.rear_wall_y_m, self.scene.cable.cable.radius_m)

    def _mp_fixed(self, run: _AttemptRun) -> Event:
        """Forces off after the detachment (or an MP that ran on with the cable seen in);
        settled if the checks agree the cable is in."""
        assert run.t_fixed is not None
        self._wait(FIXED_S)
        run.zeta = self.link.zeta(run.n)
        self._set(zeta=run.zeta)
        if not run.passed:
            run.vision_y_m, run.seen = self._check_by_vision(run.t_fixed)
        return Event.SETTLED if run.result().outcome == Outcome.SUCCESS else Event.OVERRULED

    def _mp_retreat(self, run: _AttemptRun) -> Event:
        if run.t_fixed is None:  # from a limit: forces off, the estimator's last events come in
            self._wait(FIXED_S)
            run.zeta = self.link.zeta(run.n)
            self._set(zeta=run.zeta)
        self._retreat(run.p, run.n)
        return Event.ARRIVED

    def _check_by_vision(self, since_s: float) -> tuple[float | None, Seen | None]:
        """After a detachment, or an MP that ran on: where vision sees the cable cross the
        clip (y), and what that is.

        Takes the frames observed from ``VISION_SETTLE_S`` after ``since_s``,
        waiting for ``VISION_MIN_FRAMES`` of them; (None, None) when vision is
        silent (no fresh shape: a cell run without the vision stub).
        """
        if self._recent_shape() is None:
            logger.info("vision: no recent shape, zeta and the hands decide alone")
            return None, None
        t0 = since_s + VISION_SETTLE_S
        self._until(lambda: len(self.link.shapes_since(t0)) >= VISION_MIN_FRAMES, VISION_WAIT_S)
        ys = [
            y
            for m in self.link.shapes_since(t0)
            if (y := cable_y_at_clip(object_coords(self.frame, m.points))) is not None
        ]
        if len(ys) < VISION_MIN_FRAMES:
            logger.info(
                "vision: %d frame(s) cross the clip, too few: zeta and the hands decide alone", len(ys)
            )
            return None, None
        y = float(np.median(ys))
        spec = self.scene.fixture(self.frame.name).spec
        seen = where_seen(y, spec.rear_wall_y_m, self.scene.cable.cable.radius_m)
        logger.info(
            "vision: the cable crosses the clip at y = %+.1f mm (median of %d frames): %s%s",
            y * 1e3, len(ys), seen.value, "" if seen == Seen.POCKET else ", not in the pocket",
        )  # fmt: skip
        return y, seen

    def baseline_attempt(self, n: int) -> Attempt:
        """The prior skill: velocity-ended contact, scheduled push, nominal parameters."""
        self._set(iteration=1, height_m=NOMINAL.height_m, F_push_n=NOMINAL.F_push_n, zeta=(), mp="")
        run = _AttemptRun(
            n, NOMINAL.height_m, NOMINAL.F_push_n, self._params(NOMINAL.height_m, NOMINAL.F_push_n)
        )
        self._mp_approach(run)
        self._mp_stretch(run)
        p = run.p
        y0 = self._mean_y()
        self._send("contact", p, n)
        still_since: list[float | None] = [None]

        def stopped() -> bool:
            if self._mean_y() - y0 > CONTACT_TRAVEL_LIMIT_M:
                return True
            now = self.link.sim_time()
            if self.link.speed() < STILL_M_S and self._mean_y() - y0 > ARRIVED_M:
                since = now if still_since[0] is None else still_since[0]
                still_since[0] = since
                return now - since >= SETTLED_FOR_S
            still_since[0] = None
            return False

        self._until(stopped, CONTACT_TIME_LIMIT_S)
        self._send("pause", p, n)
        self._wait(PAUSE_MIN_S)
        self._send("insertion", p, n)
        # Scheduled, but within the MP's displacement limit, as with estimation: a push
        # that met nothing (the hands above the clip) would run on towards the arms' reach.
        y_ins = self._mean_y()
        self._until(lambda: self._mean_y() - y_ins > INSERTION_TRAVEL_LIMIT_M, p.T_push_s + INSERTION_EXTRA_S)
        self._fixed(p, n)
        self._wait(FIXED_S)
        return Attempt(p.height_m, p.F_push_n, ())  # no estimator: no zeta

    def _retreat(self, p: SkillParams, n: int) -> None:
        """Back out in front of the clip; from behind it, over the clip first.

        With the hands past the clip's rear wall (a contact MP that missed and
        ran to its displacement limit, or an insertion that pushed the cable
        over the clip) the held segment lies behind the clip, below its top.
        Backing out at that height drags it into the clip's back and hooks it
        there (seen at C1 with the board 10 mm low: 45 N on the clip, and at
        U1 and C3 after misses: 52-55 N, every later attempt a miss). So the
        hands rise by ``LIFT_M``, back out, and come down to where they were.
        (The lift once pulled the cable out of the clip fixed before, up
        through the open top its pocket then had behind the hinges; the clips
        have a roof there now.)
        """
        behind = self._passed_clip()
        z0 = self._mean_z()
        if behind:
            logger.info(
                "attempt %d: the hands are past the clip: up %.0f mm to back out over it", n, LIFT_M * 1e3
            )
            self._send("lift", p, n, from_m=self.link.hands(self.frame))
            self._until(lambda: self._mean_z() - z0 >= LIFT_M, LIFT_TIMEOUT_S)
        self._send("retreat", p, n, from_m=self.link.hands(self.frame))
        goal = -p.approach_m
        self._until(lambda: abs(self._mean_y() - goal) < ARRIVED_M, RETREAT_TIMEOUT_S)
        if behind:
            self._send("lift", p, n, from_m=self.link.hands(self.frame), speed_m_s=-RETREAT_SPEED_M_S)
            self._until(lambda: self._mean_z() - z0 <= ARRIVED_M, LIFT_TIMEOUT_S)

    def fix(self, name: str, first_attempt: int) -> FixtureResult:
        """Clip fixing with self-adjustment at fixture ``name`` (the hands are in front of it)."""
        self.frame = self.frames[name]
        clip = self.scene.fixture(name).clip
        self.link.watch(name)
        self._set(state="fixing", fixture=name)
        attempts: list[Attempt] = []
        if not self.estimation:
            attempts.append(self.baseline_attempt(first_attempt))
            truth = self.link.truth_label()
            outcome = {"in pocket": "success", "never touched": "missed contact"}.get(truth, "entry blockage")
            return FixtureResult(name, clip, attempts, outcome, truth)
        r = self.ranges
        for i in range(self.max_iterations):
            h, f = sample(r, self.rng)
            a = self.attempt(first_attempt + i, h, f, iteration=i + 1)
            attempts.append(a)
            peaks, pocketed = self.link.take_peaks()
            logger.info("%s attempt %d: zeta %s -> %s (truth: the cable %s the pocket; peak clip forces: %s)",
                        name, i + 1, list(a.zeta), a.outcome.value, "entered" if pocketed else "never in",
                        ", ".join(f"{k} {v:.1f} N" for k, v in sorted(peaks.items())))  # fmt: skip
            if a.outcome == Outcome.SUCCESS:
                return FixtureResult(name, clip, attempts, "success", self.link.truth_label())
            r = update(r, a, self.rule)
        return FixtureResult(
            name, clip, attempts, f"failed after {self.max_iterations} iterations", self.link.truth_label()
        )

    # ------------------------------------------------------ shape tracking
    def _tracking_frame(self, name: str) -> Frame:
        f = self.frames[name]
        return Frame(name, np.array(f.pos_m), quat_to_mat(f.quat_wxyz))

    def _stream(self, arm: str, waypoints: list[np.ndarray]) -> None:
        """Move one hand through ``waypoints`` (world), one set-point per TRACK_PERIOD_S."""
        start = self.link.hand(arm)
        step = TRACK_SPEED_M_S * TRACK_PERIOD_S
        self._set(mp="track")
        for target in interpolate(start, waypoints, step):
            self._put_track(arm, target)
            self._wait(TRACK_PERIOD_S)
        last = waypoints[-1]
        self._until(lambda: float(np.linalg.norm(self.link.hand(arm) - last)) < ARRIVED_M, TRACK_ARRIVE_S)

    def _put_track(self, arm: str, target: np.ndarray) -> None:
        """One tracking set-point: ``arm``'s hand to ``target`` (world), stiff, no force."""
        frame = self.frame
        self._cmd[arm].put(
            mp_command(
                arm=arm, commander=COMMANDER, mp_id=self._next_context("track", 0), mp_name="track",
                frame_pos_m=frame.pos_m, frame_quat_wxyz=frame.quat_wxyz,
                target_pos_m=tuple(object_coords(frame, target)),
            )
        )  # fmt: skip
        self.link.count()

    def _gripper(self, arm: str, close: bool) -> None:
        self._grip[arm].put(
            GripperCommand(
                stamp_ns=int(self.link.sim_time() * 1e9), seq=self.mp_id, arm=arm,
                commander=COMMANDER, grasp=close,
            )
        )  # fmt: skip
        self.link.count()
        self._wait(GRIP_S)

    def _recent_shape(self) -> CableShape | None:
        """The newest vision frame if it is younger than ``SHAPE_MAX_AGE_S`` of sim time."""
        s = self.link.shape
        return s if s is not None and self.link.sim_time() - s.stamp_ns * 1e-9 < SHAPE_MAX_AGE_S else None

    def _fresh_shape(self) -> CableShape:
        if not self._until(lambda: self._recent_shape() is not None, 5.0):
            raise PlanError("no recent cable shape from vision")
        s = self.link.shape
        assert s is not None
        return s

    def track(self, frm: str, to: str) -> None:
        """Shape tracking from fixture ``frm`` (done) to ``to``: regrasp in front of ``to``."""
        self._set(state="tracking", fixture=to, iteration=0, zeta=(0,), mp="track")
        cfg = self.tracking
        a, b = self._tracking_frame(frm), self._tracking_frame(to)
        fixtures = [self._tracking_frame(n) for n in self.frames]
        self.frame = self.frames[to]
        follower_here = self.link.hand(self.follower)
        lift = follower_lift(follower_here, cfg)
        self._gripper(self.follower, False)
        self._stream(self.follower, lift)
        master_here = self.link.hand(self.master)
        path = master_path(master_here, a, b, cfg)
        check_path(master_here, path, lift[-1], fixtures, cfg, allowed=(frm, to))
        self._stream(self.master, path)
        self._wait(CABLE_SETTLE_S)
        shape = self._fresh_shape()
        grasp = point_along(shape.points, cfg.span_m)
        follower_here = self.link.hand(self.follower)
        down = follower_path(follower_here, grasp, cfg)
        master_now = self.link.hand(self.master)
        check_path(follower_here, down, master_now, fixtures, cfg, allowed=(frm, to))
        self._stream(self.follower, down)
        with self.link.lock:
            self.link.grasp_failed = False
        self._gripper(self.follower, True)
        if self.link.grasp_failed:
            raise PlanError(f"the follower found no cable at {np.round(grasp, 3).tolist()}")
        carry = follower_carry(grasp, b, cfg)
        check_path(grasp, carry, master_now, fixtures, cfg, allowed=(frm, to))
        self._stream(self.follower, carry)

    # ---------------------------------------------------------------- route
    def run(self, route: list[str]) -> list[FixtureResult]:
        """Algorithm 1 over ``route`` (starting where the cable starts)."""
        results: list[FixtureResult] = []
        attempt_id = 1
        if self.link.clock is not None:  # lock-step: nothing goes out before the first tick is in
            try:
                self._until(lambda: len(self.link.states) == len(ARMS), START_TIMEOUT_S)
            except Aborted:
                self._set(state="aborted", message="aborted on request")
                return results
        self._set(fixtures_total=len(route))
        prev: str | None = None
        for i, name in enumerate(route):
            self._set(fixture_index=i, fixture=name, mp="", iteration=0, zeta=(0,), message="")
            try:
                if prev is not None:
                    self.track(prev, name)
                res = self._fix_through_restarts(name, attempt_id)
                attempt_id += res.faults
            except SimRestarted:  # while tracking: the new sim starts at the fixture, as below
                res = self._fix_through_restarts(name, attempt_id, faults=1)
                attempt_id += res.faults
            except PlanError as exc:
                logger.error("%s: %s", name, exc)
                res = FixtureResult(name, self.scene.fixture(name).clip, [], f"no path: {exc}", "")
            except Aborted:
                self._fixed(self.base, attempt_id)
                results.append(FixtureResult(name, self.scene.fixture(name).clip, [], "aborted", ""))
                self._set(state="aborted", message="aborted on request")
                return results
            except SafetyStop as exc:
                logger.error("%s: %s; the route stops", name, exc)
                clip = self.scene.fixture(name).clip
                results.append(FixtureResult(name, clip, [], f"fault: {exc.code}", ""))
                self._set(state="failed", message=f"{name}: {exc}")
                return results
            results.append(res)
            attempt_id += max(1, len(res.attempts))
            self._set(message=f"{name}: {res.outcome}")
            logger.info("%s (%s): %s (%d iteration(s)); truth: %s",
                        name, res.clip, res.outcome, len(res.attempts), res.truth)  # fmt: skip
            if res.outcome.startswith("no path"):
                break
            prev = name
        ok = all(r.outcome == "success" for r in results) and len(results) == len(route)
        self._set(state="done" if ok else "failed")
        self._truth_at_end(results)
        return results

    def _fix_through_restarts(self, name: str, first_attempt: int, faults: int = 0) -> FixtureResult:
        """:meth:`fix`, started over (a fault, not a failed attempt) each time the sim restarts.

        A sim restarted mid-route is expected to start with the cable in front of the
        fixture in work (``clipfix-sim --start-fixture``), as a real cell's cable stays
        where it was when its robot side restarts.
        """
        while True:
            if faults:
                logger.warning("%s: the sim restarted; fixing %s again (%d fault(s))", name, name, faults)
                self._until(lambda: len(self.link.states) == len(ARMS), START_TIMEOUT_S)
            try:
                res = self.fix(name, first_attempt + faults)
            except SimRestarted:
                faults += 1
                if faults > MAX_RESTARTS:
                    return FixtureResult(
                        name, self.scene.fixture(name).clip, [], "fault: sim restarted", "", faults=faults
                    )
                continue
            res.faults = faults
            return res

    def _truth_at_end(self, results: list[FixtureResult]) -> None:
        """Label each fixture with the physics at the route's end (evaluation only, never to steer)."""
        self.link.pull()
        with self.link.lock:
            now = dict(self.link.in_pocket_now)
        for r in results:
            if r.fixture in now:
                r.truth_at_end = "in pocket" if now[r.fixture] else "out of the pocket"
        lost = [
            r.fixture for r in results if r.truth == "in pocket" and r.truth_at_end == "out of the pocket"
        ]
        if lost:
            logger.warning("truth: at the route's end the cable is out of %s, fixed earlier", ", ".join(lost))


# --------------------------------------------------------------------- report
def result_json(results: list[FixtureResult], *, mode: str, scene: str, seed: int, route: list[str]) -> dict:
    return {
        "mode": mode,
        "scene": scene,
        "seed": seed,
        "route": route,
        "success": len(results) == len(route) and all(r.outcome == "success" for r in results),
        "fixtures": [r.to_json() for r in results],
    }


def format_table(result: dict) -> str:
    """The per-fixture result table of a ``result_json`` dict."""
    rows = [
        f"mode: {result.get('mode', '?')}   scene: {result.get('scene', '?')}   "
        f"seed: {result.get('seed', '?')}",
        f"{'fixture':7s} {'clip':4s} {'iter':>4s}  {'outcome':16s} {'truth':22s} {'at the end':17s} "
        "zeta of each iteration (h, F_push)",
    ]
    for f in result.get("fixtures", []):
        per = "; ".join(
            f"{a['zeta'] or '-'} ({a['height_mm']:+.1f} mm, {a['F_push_n']:.1f} N"
            + (f", vision: {a['seen']}" if a.get("seen") not in (None, Seen.POCKET.value) else "")
            + (", in, no detachment detected)" if a.get("in_undetected") else ")")
            for a in f.get("attempts", [])
        )
        rows.append(
            f"{f['fixture']:7s} {f['clip']:4s} {f['iterations']:4d}  {f['outcome']:16s} "
            f"{f.get('truth', ''):22s} {f.get('truth_at_end', ''):17s} {per}"
        )
    n_ok = sum(1 for f in result.get("fixtures", []) if f["outcome"] == "success")
    n = len(result.get("route", result.get("fixtures", [])))
    rows.append(f"{n_ok}/{n} fixtures succeeded")
    ends = {f["fixture"]: f.get("truth_at_end", "") for f in result.get("fixtures", [])}
    if any(ends.values()):
        out = [name for name, t in ends.items() if t and t != "in pocket"]
        kept = sum(1 for t in ends.values() if t == "in pocket")
        rows.append(
            f"truth at the route's end: the cable in {kept}/{n} clips"
            + (f" (out of {', '.join(out)})" if out else "")
        )
    return "\n".join(rows)


# ------------------------------------------------------------------------ CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="clipfix-supervisor",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n")[-1],
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the scene's route (or one fixture) against a running cell")
    r.add_argument("--fixture", default=None, help="only this fixture (the cable must start there)")
    r.add_argument("--scene", default=None, help="scene TOML (default: the built-in Table III board)")
    r.add_argument("--no-estimation", action="store_true", help="the paper's prior skill, no estimator")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-iterations", type=int, default=8)
    r.add_argument("--json", action="store_true", help="print the result as JSON")
    r.add_argument(
        "--lockstep",
        action="store_true",
        help="follow the sim's lock-step clock (clipfix-sim --clock lockstep --follow supervisor): "
        "the cell moves only while this process waits, so a run depends on its seed alone",
    )
    r.add_argument(
        "--result-file",
        default=None,
        help=f"also write the result JSON here, whole (exit {EXIT_WRITE_FAILED} if it cannot be written)",
    )
    for name, helptext in (
        ("status", "print the running supervisor's status"),
        ("abort", "stop it, forces off"),
    ):
        q = sub.add_parser(name, help=helptext)
        q.add_argument("--json", action="store_true")
        q.add_argument("--timeout-s", type=float, default=2.0)
        sub.choices[name] = q
    for q in sub.choices.values():
        q.add_argument("--cell", default="cell0")
        add_log_level(q)
        add_bus_arguments(q)
    return p


def _status_text(m: SupervisorStatus) -> str:
    return (
        f"{m.state} ({m.mode}): fixture {m.fixture or '-'} [{m.fixture_index + 1}/{m.fixtures_total}] "
        f"mp {m.mp or '-'} iteration {m.iteration} zeta {[int(z) for z in m.zeta]} "
        f"h={m.height_m * 1e3:+.1f} mm F_push={m.F_push_n:.1f} N {m.message}"
    ).rstrip()


def _query(args: argparse.Namespace, keys: Keys, config: BusConfig) -> int:
    with ZenohBus(config) as bus:
        # A fresh session learns of the supervisor's queryables a moment after it
        # connects: wait for its liveliness token, then ask until it answers.
        deadline = time.monotonic() + args.timeout_s
        bus.wait_alive(keys.alive("commander", COMMANDER), args.timeout_s)
        replies: list[SupervisorStatus] = []
        while not replies and time.monotonic() < deadline:
            remaining = max(0.05, min(0.5, deadline - time.monotonic()))
            replies = bus.query(keys.supervisor_query(args.cmd), timeout_s=remaining, expect=SupervisorStatus)
    if not replies:
        print(f"clipfix-supervisor: no supervisor answered on cell {keys.cell}", file=sys.stderr)
        return 1
    m = replies[0]
    if args.json:
        print(json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in vars_of(m).items()}))
    else:
        print(("abort requested; " if args.cmd == "abort" else "") + _status_text(m))
    return 0


def vars_of(m: SupervisorStatus) -> dict[str, object]:
    return {name: getattr(m, name) for name, _ in m._FIELDS}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    try:
        keys = Keys(args.cell)
        config = BusConfig.from_args(args)
        if args.cmd != "run":
            return _query(args, keys, config)
        if not args.lockstep:  # in lock-step every step of the cell waits for this loop
            run_in_background()  # off the 1 kHz path: the sim's reflexes react, not this loop
        scene = load_scene(args.scene)
        if args.fixture is not None:
            scene.fixture(args.fixture)
        route = [args.fixture] if args.fixture else [f.name for f in scene.fixtures]
        start = route[0]
    except ClipFixError as exc:
        return refuse("clipfix-supervisor", exc)
    estimation = not args.no_estimation
    needed = [keys.alive("sim", "sim")] + ([keys.alive("estimator", "estimator")] if estimation else [])
    if len(route) > 1:
        needed.append(keys.alive("vision", "vision"))
    with Shutdown() as shutdown, ZenohBus(config) as bus:
        if not bus.wait_alive(needed, START_TIMEOUT_S, until=lambda: shutdown.requested):
            if shutdown.requested:
                print("clipfix-supervisor: stopped while waiting for the cell", file=sys.stderr)
            else:
                print(f"clipfix-supervisor: not all of {needed} are alive on this cell", file=sys.stderr)
            return 1
        sup = Supervisor(
            bus,
            keys,
            scene,
            estimation=estimation,
            seed=args.seed,
            max_iterations=args.max_iterations,
            lockstep=args.lockstep,
        )
        if scene.cable.start_fixture != start:
            # One fixture of a cell started elsewhere: clip fixing only, where the sim put the cable.
            logger.info(
                "fixture %s: the cable must start there (clipfix-sim --start-fixture %s)", start, start
            )
        sup.frame = sup.frames[start]

        def abort_on_signal() -> None:  # SIGINT/SIGTERM: abort like a request, forces off
            while not shutdown.requested:
                time.sleep(0.05)
            sup.abort_requested.set()

        threading.Thread(target=abort_on_signal, name="signal-abort", daemon=True).start()
        results = sup.run(route)
    out = result_json(
        results,
        mode="estimation" if estimation else "baseline",
        scene=scene.name,
        seed=args.seed,
        route=route,
    )
    text = json.dumps(out, indent=2)
    saved = save_result(args.result_file, text) if args.result_file else 0
    print(text if args.json else format_table(out))
    if saved:
        return saved
    return 0 if out["success"] else 1


def save_result(path: str, text: str) -> int:
    """Write the result JSON ``text`` to ``path`` whole; 0, or EXIT_WRITE_FAILED with why on stderr.

    A temporary file beside ``path`` is renamed over it (``common.files``): a
    reader such as clipfix-launch finds a whole result or none.
    """
    try:
        write_text(Path(path), text + "\n")
    except WriteFailed as exc:
        print(f"clipfix-supervisor: the route ran but its --result-file failed: {exc}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    return 0


if __name__ == "__main__":
    sys.exit(main())
