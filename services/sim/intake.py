"""What the sim takes in from the bus: the arms' commands, gripper commands, renewals and contact events.

``CommandIntake`` owns the sim's inboxes and the commands taken off them but
not yet processed. The loop (``services.sim.loop``) checks and applies what
it hands out; here nothing is decoded beyond the bus's own type check.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from common.bus import Bus, Inbox
from common.wire.keys import Keys
from common.wire.messages import ContactEvent, GripperCommand, Message, MPCommand, SetpointRenewal

INBOX_DEPTH = 256

M = TypeVar("M", bound=Message)


class CommandIntake:
    """The sim's inboxes, one of each kind per arm, and the estimator's events by detector.

    Typed inboxes: a payload of another kind is counted as a bad sample and
    skipped by the bus, like any payload that fails to decode. Bounded rings:
    a flood drops the oldest (counted, :meth:`drops`), and never blocks the
    network thread, as a full FIFO would (and every key behind it).

    Args:
        bus: an open bus.
        keys: the cell's key expressions.
        arms: the arms' names.
        note_command: told each command's and gripper command's ``commander``
            as it is taken off an inbox (the lock-step clock counts them), or None.
    """

    def __init__(
        self,
        bus: Bus,
        keys: Keys,
        arms: tuple[str, ...],
        note_command: Callable[[str], None] | None = None,
    ) -> None:
        self.bus = bus
        self.keys = keys
        self.arms = arms
        self.note_command = note_command
        self._cmd_in = {a: self._inbox(keys.arm_command(a), MPCommand) for a in arms}
        self._grip_in = {a: self._inbox(keys.gripper_command(a), GripperCommand) for a in arms}
        # The estimator's events fire the armed set-points (reflexes): only those of
        # the detectors a reflex waits on, each detector's on its own key.
        self.events_in: dict[str, Inbox[ContactEvent]] = {}
        # Commands taken off the inboxes (in lock-step also while a tick waits, to count
        # them against the followers' acks), for the next tick to process, by arm.
        self._cmd_buf: dict[str, list[MPCommand]] = {a: [] for a in arms}
        self._grip_buf: dict[str, list[GripperCommand]] = {a: [] for a in arms}
        self._renew_in = {a: self._inbox(keys.arm_renew(a), SetpointRenewal) for a in arms}

    def _inbox(self, key: str, kind: type[M]) -> Inbox[M]:
        """A bounded inbox of ``kind`` on ``key`` that drops its oldest when full."""
        return self.bus.queue(key, maxlen=INBOX_DEPTH, keep_latest=True, expect=kind)

    def listen_for(self, detector: str) -> None:
        """Take ``detector``'s events from now on (a reflex is armed on it); once per detector."""
        if detector not in self.events_in:
            key = self.keys.estimator_reflex(detector)
            self.events_in[detector] = self._inbox(key, ContactEvent)

    def events(self) -> list[ContactEvent]:
        """The events that came in since the last call, detector by detector."""
        events: list[ContactEvent] = []
        for inbox in self.events_in.values():
            events.extend(inbox.drain())
        return events

    def drain(self) -> None:
        """Take the commands that came in off the inboxes; in lock-step, count them by commander."""
        for arm in self.arms:
            grips = self._grip_in[arm].drain()
            cmds = self._cmd_in[arm].drain()
            self._grip_buf[arm] += grips
            self._cmd_buf[arm] += cmds
            if self.note_command is not None:
                for commander in [g.commander for g in grips] + [c.commander for c in cmds]:
                    self.note_command(commander)

    def renewals(self, arm: str) -> list[SetpointRenewal]:
        """``arm``'s set-point renewals that came in since the last call."""
        return self._renew_in[arm].drain()

    def take(self, arm: str) -> tuple[list[GripperCommand], list[MPCommand]]:
        """``arm``'s gripper commands and MP commands drained so far, oldest first; the buffers empty."""
        grips, self._grip_buf[arm] = self._grip_buf[arm], []
        cmds, self._cmd_buf[arm] = self._cmd_buf[arm], []
        return grips, cmds

    def drops(self) -> int:
        """Commands, gripper commands and events the full inboxes dropped, oldest first."""
        return sum(
            inbox.dropped
            for inboxes in (self._cmd_in, self._grip_in, self._renew_in, self.events_in)
            for inbox in inboxes.values()
        )
