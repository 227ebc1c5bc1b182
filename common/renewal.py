"""Set-point renewals: a commander tells the robot side it still stands by its set-points.

The sim expires a pushing set-point whose commander it has not heard from for
its validity (``sim.safety``). A commander that plans on sim time renews from
its own loop (:meth:`Renewer.due`); one that runs on wall time, such as a
script or a test, starts :meth:`Renewer.start`, a thread that renews on its
own until it is stopped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

from common.bus import Bus, Publisher
from common.errors import ClipFixError
from common.wire.keys import Keys
from common.wire.messages import SetpointRenewal

# How often a commander renews [s]: a sixth of the sim's default validity
# (0.3 s), so neither lost renewals nor a commander that a loaded machine
# starves for a while let a set-point expire.
RENEW_EVERY_S = 0.05


class Renewer:
    """Renewals of ``commander``'s set-points on ``arms``.

    Args:
        bus: an open bus.
        keys: the cell's keys.
        commander: the commander's id, as in its ``MPCommand``s.
        arms: the arms it commands.
    """

    def __init__(self, bus: Bus, keys: Keys, commander: str, arms: Iterable[str]) -> None:
        self.commander = commander
        # Latest-value messages: a lost one is replaced by the next, so they may drop.
        self._pubs: dict[str, Publisher] = {a: bus.publisher(keys.arm_renew(a)) for a in arms}
        self._seq = 0
        self._last_s = -float("inf")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def renew(self, sim_s: float = 0.0) -> None:
        """Renew now; ``sim_s`` is the newest sim time the commander has seen [s]."""
        for arm, pub in self._pubs.items():
            self._seq += 1
            pub.put(
                SetpointRenewal(
                    stamp_ns=int(sim_s * 1e9),
                    seq=self._seq,
                    arm=arm,
                    commander=self.commander,
                    wall_ns=time.monotonic_ns(),
                )
            )

    def due(self, sim_s: float) -> None:
        """Renew if ``RENEW_EVERY_S`` of sim time passed since the last renewal (or time went back)."""
        if 0.0 <= sim_s - self._last_s < RENEW_EVERY_S:
            return
        self._last_s = sim_s
        self.renew(sim_s)

    def start(self, every_s: float = RENEW_EVERY_S) -> Renewer:
        """Renew every ``every_s`` of wall time in a thread of its own, until :meth:`stop`."""

        def loop() -> None:
            while not self._stop.wait(every_s):
                try:
                    self.renew()
                except ClipFixError:  # the bus closed under it: its owner is done
                    return

        self.renew()
        self._thread = threading.Thread(target=loop, name=f"renew-{self.commander}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
