"""The supervisor's bus side: what it hears from the cell, and the truth it keeps for the log."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from common.bus import Inbox
from common.frames import insertion_axis
from common.primitives import ARMS, FixtureFrame, object_coords
from common.wire.messages import SKILL_DETECTOR, ArmState, CableShape, ClipTruth, ContactEvent, SimStatus
from common.wire.vocabulary import StatusCode, TruthLabel
from services.supervisor.clock import LockstepIntake
from services.supervisor.config import DEFAULT_CONFIG, SupervisorConfig

DETECTOR = SKILL_DETECTOR  # the estimator's detector the skill reads
# The sim's status codes for an arm it held by itself (``sim.safety``, a lost
# commander): the route stops there, reported as a fault, not a failed attempt.
SAFETY_CODES = frozenset(
    (StatusCode.FORCE_LIMIT, StatusCode.SPRING_LIMIT, StatusCode.TARGET_JUMP, StatusCode.SETPOINT_EXPIRED,
     StatusCode.ESTIMATOR_LOST, StatusCode.COMMANDER_LOST, StatusCode.COMMANDER_NOT_ALIVE)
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
class ClipSeen:
    """What the physics did at the watched clip, over the truth samples since ``Link.watch``."""

    in_pocket: bool = False  # at the latest sample
    ever_in_pocket: bool = False
    touched: bool = False  # the cable pressed on the clip harder than ``config.force_touch_n``
    base: bool = False  # ... while touching its base


@dataclass
class Link:
    """What the supervisor hears from the bus.

    The rare messages (events, shapes, sim status) arrive in bus callbacks. The
    1 kHz ones are pulled: each arm's latest state and the truth samples wait
    in the bus's own buffers until an accessor reads them. A planner has no use
    for every tick, and decoding each of them in a Python callback costs a
    share of a core that the 1 kHz processes need (``clipfix-bench choices
    --only subscriber-decode``).

    On the lock-step clock (``clock``) nothing comes in but in :meth:`advance`,
    which takes a whole step of the cell at once: between two steps the
    accessors see a frozen world.
    """

    config: SupervisorConfig = DEFAULT_CONFIG
    lock: threading.Lock = field(default_factory=threading.Lock)
    state_inboxes: dict[str, Inbox[ArmState]] = field(default_factory=dict)  # per arm, latest only
    truth_inbox: Inbox[ClipTruth] | None = None
    states: dict[str, ArmState] = field(default_factory=dict)
    zeta_by_attempt: dict[int, tuple[int, ...]] = field(default_factory=dict)
    # Vision frames, newest last (``shape`` is the newest).
    shapes: deque[CableShape] = field(init=False)
    truth: ClipTruth | None = None
    watch_clip: str = ""
    seen: ClipSeen | None = None  # the truth at watch_clip since watch(); None: no sample yet
    grasp_failed: bool = False
    peaks: dict[str, float] = field(default_factory=dict)  # truth: largest cable force per clip
    in_pocket_now: dict[str, bool] = field(default_factory=dict)  # truth: every clip, latest sample
    pocketed: bool = False  # truth: the watched clip held the cable at some sample since take_peaks
    clock: LockstepIntake | None = None  # the lock-step clock's intake; None: real time
    fault: tuple[str, str, str] | None = None  # the first safety hold: (code, arm, text)
    epoch: int = 0  # the sim instance the states come from (ArmState.epoch; 0: not known yet)
    restarts: int = 0  # times the states' epoch changed: the sim restarted
    # The real-time wait between two polls [s of wall time]; a unit test steps a fake cell here instead.
    sleep: Callable[[float], None] = time.sleep

    def __post_init__(self) -> None:
        self.shapes = deque(maxlen=self.config.shapes_kept)

    def advance(self, stop: Callable[[], bool], until_s: float | None = None) -> None:
        """Let world time pass: a poll's sleep, or in lock-step the next step of the cell.

        Lock-step: acks the tick in hand (with the commands counted) and takes
        the next step's messages, a poll on or, given ``until_s``, at that sim
        time [s] (the caller has nothing to look at before); back without them
        after a while if the cell is silent or ``stop()``, for the caller to
        look at its deadline.
        """
        if self.clock is None:
            self.sleep(self.config.poll_s)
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
            s = self.seen = self.seen or ClipSeen()
            s.in_pocket = bool(m.in_pocket[i])  # the latest, not "ever"
            self.pocketed = self.pocketed or bool(m.in_pocket[i])
            s.ever_in_pocket = s.ever_in_pocket or bool(m.in_pocket[i])
            touched = bool(m.force_n[i] > self.config.force_touch_n)
            s.touched = s.touched or touched
            s.base = s.base or (bool(m.touching_base[i]) and touched)

    def on_status(self, m: SimStatus) -> None:
        if m.code == StatusCode.GRASP_FAILED:
            with self.lock:
                self.grasp_failed = True
        elif m.code in SAFETY_CODES:
            with self.lock:
                if self.fault is None:
                    self.fault = (m.code, m.arm, m.message)

    def watch(self, clip: str) -> None:
        with self.lock:
            self.watch_clip = clip
            self.seen = None
            self.pocketed = False

    def truth_label(self) -> TruthLabel:
        """What the physics says happened at the watched clip since ``watch``."""
        self.pull()
        with self.lock:
            s = None if self.seen is None else replace(self.seen)
        if s is None:
            return TruthLabel.NO_TRUTH
        if s.in_pocket:
            return TruthLabel.IN_POCKET
        if s.ever_in_pocket:
            return TruthLabel.LEFT_POCKET
        if s.base:
            return TruthLabel.BLOCKED_AT_BASE
        if s.touched:
            return TruthLabel.BLOCKED_AT_OPENING
        return TruthLabel.NEVER_TOUCHED

    def in_force(self, mp_id: int) -> bool:
        """Whether both arms report set-point ``mp_id`` (or a later one) in force."""
        self.pull()
        with self.lock:
            return len(self.states) == len(ARMS) and all(s.mp_id >= mp_id for s in self.states.values())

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
