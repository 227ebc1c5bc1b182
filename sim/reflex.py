"""Reflexes: set-points armed in advance that the robot side switches to by itself.

A commander that must react to a contact event within a control tick cannot
afford its own round trip (estimator -> commander -> robot: two bus hops and a
Python process in between). So it sends the reaction ahead, as an
``MPCommand`` with a trigger, and the 1 kHz loop holds it armed until the
estimator's event names it. The rules, per arm:

- an armed command is checked against the arm's limits when it arrives (a
  refusal is reported at once, not when it would fire) and replaces any command
  armed before it;
- a command without a trigger is applied at once and disarms the arm: the MP
  the reflex guarded has ended, so its reaction must not fire later. A
  commander therefore sends an MP first and its reflex after it (one key, one
  order);
- a ``ContactEvent`` fires every armed command whose detector, attempt and
  contact-state sequence are the event's; each fires once.

The sim fires the events of a tick first (nothing stands between an event
and its switch; a loop that spins between ticks fires them as they come in),
then applies the tick's commands; a commander's own switch
that races the event (a time limit ending the MP) still wins: it replaces the
fired set-point before any torque follows it, and the reflex is not reported.
With real arms the same table sits in the process that runs the FCI control
callback; it needs nothing of the physics.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Generic, TypeVar

from common.wire.messages import ContactEvent, MPCommand

T = TypeVar("T")


def fires(cmd: MPCommand, event: ContactEvent) -> bool:
    """Whether ``event`` is the one ``cmd``'s trigger waits for."""
    return (
        bool(cmd.trigger_detector)
        and event.detector == cmd.trigger_detector
        and event.attempt == cmd.trigger_attempt
        # Lists, not np.array_equal: cheaper for these short sequences
        # (``clipfix-bench choices --only reflex-match``), and the same answer for 1-D sequences of 0 and 1.
        and event.zeta.tolist() == cmd.trigger_zeta.tolist()
    )


class Reflexes(Generic[T]):
    """The armed commands of every arm (see the module docstring).

    Each is held with ``ready``, what the loop switches to when it fires: the
    sim keeps the command already checked and resolved (``sim.robot.Prepared``),
    so firing costs the tick no checks.
    """

    def __init__(self) -> None:
        self._armed: dict[str, tuple[MPCommand, T]] = {}

    def arm(self, cmd: MPCommand, ready: T) -> None:
        """Hold ``cmd`` (which has a trigger) for its arm, replacing what was armed."""
        if not cmd.trigger_detector:
            raise ValueError(f"mp_id={cmd.mp_id} has no trigger: apply it, do not arm it")
        self._armed[cmd.arm] = (cmd, ready)

    def disarm(self, arm: str) -> T | None:
        """Drop what ``arm`` holds armed (a command without a trigger arrived)."""
        held = self._armed.pop(arm, None)
        return None if held is None else held[1]

    def armed(self, arm: str) -> T | None:
        held = self._armed.get(arm)
        return None if held is None else held[1]

    def fire(self, events: Iterable[ContactEvent]) -> list[T]:
        """What the armed commands these events fire hold, in arm order; they are disarmed."""
        out: list[T] = []
        for event in events:
            for arm, (cmd, ready) in list(self._armed.items()):
                if fires(cmd, event):
                    del self._armed[arm]
                    out.append(ready)
        return out
