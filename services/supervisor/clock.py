"""The supervisor's side of the lock-step clock: what it takes in between two of its ticks.

On the lock-step clock (``clipfix-supervisor run --lockstep``; the sim with
``--clock lockstep --follow supervisor``) world time passes only while the
supervisor waits. :meth:`LockstepIntake.advance` acks the tick it holds, with
the commands it sent (the sim applies them at the next tick), then blocks
until it holds the next tick, ``step_ticks`` later:

- both arms' states of that tick (inline, as they arrive);
- the estimator's indicators of it, and so every contact event up to it: the
  estimator sends a tick's events before its indicators, on one link, in
  order, and the events wait in a queue (a callback would run on a thread
  of its own, maybe later);
- every truth window, sim status and true shape up to it: the sim sends them
  before the tick's states, on its link;
- for every true shape up to it, the vision stub's ack, and the frames that
  ack counts.

Everything the supervisor computes between two waits then sees a frozen
world: its decisions depend on the seed alone. The acks skip the ticks in
between (an ack covers the ticks before the next step, which the follower
has no use for), so the supervisor looks at the cell as often as it polls in
real time, and the sim waits for it only there; a wait with nothing to look
at on the way is one step to its end. A party that goes silent costs a counted stall after
its patience (the estimator's as the sim's, the vision's as the sim's for a
follower), counted from when the step's tick came in, as the sim counts from
when it published it (a long step takes long before it); one whose token
vanishes is no longer waited for.

The inboxes never block the sim: they keep the newest messages, far more
than a step brings, and are emptied at every step.

What claims a tick far off the stream is ignored and counted (``ignored``):
an arm state of another epoch or a seq past the stream's bounds
(``common.streams.StreamGate``; a real restart is followed once consistent
samples confirm it), indicators, a vision ack or a true shape of a tick far
past the newest state. One forged seq would
otherwise end the wait at once, or make it wait for a tick that never comes.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Protocol

from common.bus import Bus, Declared
from common.clock import CLOCK_TOKEN_ROLE, ClockFollower
from common.streams import JUMP_TICKS, StreamGate, Verdict
from common.wire.keys import Keys
from common.wire.messages import (
    VISION_CLOCK_ROLE,
    ArmState,
    CableShape,
    ClipTruth,
    ClockAck,
    ContactEvent,
    Indicators,
    SimStatus,
)
from common.wire.vocabulary import Role

logger = logging.getLogger("clipfix.supervisor")

ESTIMATOR_PATIENCE_S = 1.0  # as the sim's: how long a step waits for the estimator's indicators [s]
VISION_PATIENCE_S = 10.0  # as the sim's for a follower: for the vision's ack and frames [s]
# Longest block before :meth:`LockstepIntake.advance` hands back, taking nothing, so
# the caller can look at an abort request and its own deadline [s].
WAKE_S = 0.5
# An ack that came before the frames it counts: they are on their way, look again this soon [s].
FRAMES_POLL_S = 0.0002
INBOX_DEPTH = 1024  # per inbox: a step brings at most a few of each
STALL_LOG_EVERY = 100


class Feed(Protocol):
    """Where the intake hands what a step brought in (the supervisor's ``Link``)."""

    def on_state(self, m: ArmState) -> None: ...
    def on_truth(self, m: ClipTruth) -> None: ...
    def on_status(self, m: SimStatus) -> None: ...
    def on_event(self, m: ContactEvent) -> None: ...
    def on_shape(self, m: CableShape) -> None: ...


class LockstepIntake:
    """A lock-step follower's intake of the cell, one step at a time (see the module docstring).

    Builds its :class:`ClockFollower` last, once every subscription is in place:
    its token lets the sim's first tick start.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        arms: the arms whose states make a tick.
        role: the follower's role (the ``commander`` field of its commands).
        detector: the estimator's detector whose events the supervisor reads.
        estimation: wait for the estimator's indicators (False: no estimator).
        vision: wait for the vision stub's acks and frames (it follows the clock).
        period_s: the sim's control period: one tick [s].
        step_ticks: ticks between two steps, >= 1.
        now: the wall clock the patience is counted on [s] (a test's own; the hand-back
            after ``WAKE_S`` is on the monotonic clock).
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        arms: tuple[str, ...],
        *,
        role: str,
        detector: str,
        estimation: bool,
        vision: bool,
        period_s: float,
        step_ticks: int,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if type(step_ticks) is not int or step_ticks < 1:
            raise ValueError(f"step_ticks must be an int >= 1, got {step_ticks!r}")
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.arms = arms
        self.period_s = period_s
        self._now = now
        self.step_ticks = step_ticks
        self.estimation = estimation
        self.vision = vision
        self.tick = 0  # the newest tick in hand
        self.stalls = 0  # steps that went on without the estimator or vision
        self._stamp_ns = 0  # sim time of ``tick``
        self._cv = threading.Condition()
        self._states: dict[str, ArmState] = {}
        self._indicators = -1  # the newest tick the estimator published indicators of
        self._vision_seq = -1  # the newest true shape the vision stub acked
        self._vision_sent = 0  # the frames that ack counts
        self._gone: set[Role] = set()  # the estimator, vision: their tokens vanished
        self._asked = False  # the current step is acked
        self._arrived: float | None = None  # when the current step's tick came in (``now``) [s]
        self._without_estimator = False  # the current step stalled on it and goes on without
        self._shape_due = -1  # the newest true shape the sim published up to the tick awaited
        self._frames: list[CableShape] = []  # taken while waiting, handed on with the step
        self._frames_received = 0
        self._gate: StreamGate[ArmState] = StreamGate()
        self.ignored = 0  # states, indicators, acks and shapes of ticks far off the stream
        self._decls: list[Declared] = []
        sub = self._decls.append
        for arm in arms:
            sub(bus.subscribe(keys.arm_state(arm), self._on_state, expect=ArmState, inline=True))
        self._truth_in = bus.queue(keys.sim_truth(), maxlen=INBOX_DEPTH, keep_latest=True, expect=ClipTruth)
        self._status_in = bus.queue(keys.sim_status(), maxlen=INBOX_DEPTH, keep_latest=True, expect=SimStatus)
        self._events_in = (
            bus.queue(
                keys.estimator_event(detector), maxlen=INBOX_DEPTH, keep_latest=True, expect=ContactEvent
            )
            if estimation
            else None
        )
        self._frames_in = bus.queue(
            keys.vision_shape(), maxlen=INBOX_DEPTH, keep_latest=True, expect=CableShape
        )
        self._shapes_in = (
            bus.queue(keys.sim_shape(), maxlen=INBOX_DEPTH, keep_latest=True, expect=CableShape)
            if vision
            else None
        )
        if estimation:
            sub(
                bus.subscribe(
                    keys.estimator_indicators(), self._on_indicators, expect=Indicators, inline=True
                )
            )
            sub(bus.watch_alive(keys.alive(Role.ESTIMATOR, Role.ESTIMATOR), self._gone_watch(Role.ESTIMATOR)))
        if vision:
            sub(
                bus.subscribe(
                    keys.clock_ack(VISION_CLOCK_ROLE), self._on_vision_ack, expect=ClockAck, inline=True
                )
            )
            sub(
                bus.watch_alive(
                    keys.alive(CLOCK_TOKEN_ROLE, VISION_CLOCK_ROLE), self._gone_watch(Role.VISION)
                )
            )
        self.clock = ClockFollower(bus, keys, role)

    # ------------------------------------------------------------ bus threads
    def _on_state(self, m: ArmState) -> None:
        with self._cv:
            verdict, taken = self._gate.admit(m.epoch, m.seq, m)
            if verdict is Verdict.HELD:
                self.ignored += 1
                return
            for _, state in taken:
                old = self._states.get(state.arm)
                if verdict is not Verdict.TAKEN or old is None or state.seq >= old.seq:
                    self._states[state.arm] = state
            self._cv.notify_all()

    def _far_ahead(self, seq: int) -> bool:
        """Under the lock: ``seq`` lies past any tick the stream could have reached."""
        if seq <= self._gate.newest + JUMP_TICKS:
            return False
        self.ignored += 1
        return True

    def _on_indicators(self, m: Indicators) -> None:
        with self._cv:
            if self._far_ahead(m.seq):
                return
            self._indicators = max(self._indicators, m.seq)
            self._cv.notify_all()

    def _on_vision_ack(self, m: ClockAck) -> None:
        with self._cv:
            if self._far_ahead(m.seq):
                return
            if m.seq >= self._vision_seq:
                self._vision_seq, self._vision_sent = m.seq, max(self._vision_sent, m.sent)
            self._cv.notify_all()

    def _gone_watch(self, who: Role) -> Callable[[str, bool], None]:
        def on_token(key: str, alive: bool) -> None:
            if alive:
                return
            with self._cv:
                self._gone.add(who)
                self._cv.notify_all()
            logger.warning("lock-step: the %s is gone (%s); steps no longer wait for it", who, key)

        return on_token

    # ---------------------------------------------------------- the planner's
    def count(self, n: int = 1) -> None:
        """Count ``n`` commands just sent to the sim (it takes them before its next tick)."""
        self.clock.count(n)

    def advance(self, feed: Feed, stop: Callable[[], bool], until_s: float | None = None) -> bool:
        """Ack the tick in hand and take the next step's into ``feed``.

        The step ends ``step_ticks`` on, or with ``until_s``, at the first tick
        at or after that sim time [s] if later: nothing to look at before.
        Returns False without taking anything when ``stop()`` or after
        ``WAKE_S`` without the step complete (the cell silent): call again, it
        goes on waiting for the same step.
        """
        target = self.tick + self.step_ticks
        if until_s is not None:  # the tolerance: a sim time that is a whole tick, off by rounding
            target = max(target, math.ceil(until_s / self.period_s - 1e-6))
        if not self._asked:
            # Done with every tick before the target: the sim waits for this follower there only.
            self.clock.ack(target - 1, self._stamp_ns)
            self._asked = True
            self._arrived = None
            self._shape_due = -1
            self._without_estimator = False
        woke = time.monotonic()
        with self._cv:
            while not self._tick_in(target):
                if stop() or time.monotonic() - woke >= WAKE_S:
                    return False
                self._cv.wait(WAKE_S / 10)
            states = dict(self._states)
        if self._shapes_in is not None:
            for shape in self._shapes_in.drain():
                with self._cv:
                    if self._far_ahead(shape.seq):  # a shape's seq counts shape periods: below the tick's
                        continue
                self._shape_due = max(self._shape_due, shape.seq)
        while not self._frames_in_hand():
            if stop() or time.monotonic() - woke >= WAKE_S:
                return False
        self._take(feed, states)
        return True

    def _tick_in(self, target: int) -> bool:
        """Under the lock: both states of ``target`` and its indicators (or a stall) are in."""
        if len(self._states) < len(self.arms) or min(s.seq for s in self._states.values()) < target:
            return False
        if self._arrived is None:
            self._arrived = self._now()
        if not self.estimation or self._without_estimator or Role.ESTIMATOR in self._gone:
            return True
        if self._indicators >= target:
            return True
        if self._now() - self._arrived < ESTIMATOR_PATIENCE_S:
            return False
        self._stall(f"no indicators of tick {target} from the estimator after {ESTIMATOR_PATIENCE_S:g} s")
        self._without_estimator = True
        return True

    def _frames_in_hand(self) -> bool:
        """Take the frames that came in; whether vision acked every shape due and they are all in.

        Waits a moment (notified by the vision's ack, or polling for frames
        whose ack is in) before it says no.
        """
        frames = self._frames_in.drain()
        self._frames += frames
        self._frames_received += len(frames)
        if not self.vision or self._shape_due < 0:
            return True
        with self._cv:
            acked = self._vision_seq >= self._shape_due
            if Role.VISION in self._gone or (acked and self._frames_received >= self._vision_sent):
                return True
            assert self._arrived is not None  # the tick is in before its frames are waited for
            if self._now() - self._arrived >= VISION_PATIENCE_S:
                self._stall(
                    f"no ack of shape {self._shape_due} with its frames from vision after "
                    f"{VISION_PATIENCE_S:g} s (shape {self._vision_seq} acked, "
                    f"{self._vision_sent} frames counted, {self._frames_received} in)"
                )
                return True
            self._cv.wait(FRAMES_POLL_S if acked else WAKE_S / 10)
            return False

    def _take(self, feed: Feed, states: dict[str, ArmState]) -> None:
        """Hand the step's messages to ``feed``: the states, then what came before them."""
        for arm in self.arms:
            feed.on_state(states[arm])
        for t in self._truth_in.drain():
            feed.on_truth(t)
        for st in self._status_in.drain():
            feed.on_status(st)
        if self._events_in is not None:
            for e in self._events_in.drain():
                feed.on_event(e)
        frames, self._frames = self._frames, []
        for f in frames:
            feed.on_shape(f)
        self.tick = min(s.seq for s in states.values())
        self._stamp_ns = min(s.stamp_ns for s in states.values())
        self._asked = False

    def _stall(self, why: str) -> None:
        self.stalls += 1
        if self.stalls == 1 or self.stalls % STALL_LOG_EVERY == 0:
            logger.warning("lock-step: %s; going on without it (%d stalls so far)", why, self.stalls)

    def close(self) -> None:
        """Withdraw the clock token (the sim stops waiting) and every subscription."""
        self.clock.close()
        for d in self._decls:
            d.undeclare()
        for inbox in (self._truth_in, self._status_in, self._events_in, self._frames_in, self._shapes_in):
            if inbox is not None:
                inbox.undeclare()
