"""OS thread tuning: keep zenoh's sender threads from preempting a 1 kHz loop."""

from __future__ import annotations

import logging
import os

logger = logging.getLogger(__name__)

# zenoh names the worker threads of its transmit runtime "tx-0", "tx-1", ...
ZENOH_SENDER_PREFIX = "tx-"


class SenderThreads:
    """This process's zenoh sender threads, kept from preempting its 1 kHz loop.

    A ``put`` wakes zenoh's sender thread (``tx-N``), and under Linux's
    scheduler the woken thread preempts the loop at once: several switches a
    tick for each subscriber of the 1 kHz state, each a cost on a virtual
    machine. Under ``SCHED_BATCH`` (no privileges needed) the sender is not
    woken into the loop's tick: it writes when the loop sleeps or yields, and
    still gets its fair share of the CPU if the loop does not.

    zenoh starts its threads with the first link, so :meth:`update` looks
    again (cheaply: only when its threads changed). Where Linux
    scheduling policies are not available it does nothing.
    """

    def __init__(self, prefix: str = ZENOH_SENDER_PREFIX) -> None:
        self.prefix = prefix
        self.deferred: set[int] = set()  # thread ids set to SCHED_BATCH
        self._seen: frozenset[str] = frozenset()
        self._tasks = f"/proc/{os.getpid()}/task"
        self._batch: int | None = getattr(os, "SCHED_BATCH", None)

    def update(self) -> int:
        """Put new sender threads under ``SCHED_BATCH``; returns how many were changed."""
        if self._batch is None:
            return 0
        try:
            tids = frozenset(os.listdir(self._tasks))
        except OSError:
            return 0
        if tids == self._seen:
            return 0
        self._seen = tids
        changed = 0
        for tid in map(int, tids):
            if tid in self.deferred or not self._is_sender(tid):
                continue
            try:
                os.sched_setscheduler(tid, self._batch, os.sched_param(0))
            except OSError as exc:  # gone meanwhile, or refused: keep running as before
                logger.debug("could not defer thread %d: %s", tid, exc)
                continue
            self.deferred.add(tid)
            changed += 1
        return changed

    def _is_sender(self, tid: int) -> bool:
        try:
            with open(f"{self._tasks}/{tid}/comm") as f:
                return f.read().startswith(self.prefix)
        except OSError:
            return False
