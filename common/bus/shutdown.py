"""Shutdown on SIGINT/SIGTERM, or when the process that started this one dies."""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import threading
from types import FrameType
from typing import Any, Self

logger = logging.getLogger(__name__)

# Set by ``services.launch.processes.spawn`` to the spawner's pid: the child asks the
# kernel for SIGTERM when that parent dies, however it dies (SIGKILL included).
PARENT_PID_ENV = "CLIPFIX_PARENT_PID"
PR_SET_PDEATHSIG = 1


class Shutdown:
    """Turns SIGINT/SIGTERM into a flag a process loop polls.

    ``while not shutdown.requested: ...`` then leave ``with bus:`` cleanly. A second
    signal of the same kind falls through to the previous handler (a second
    Ctrl-C raises KeyboardInterrupt). Handlers are installed only from the main
    thread (Python allows no other); elsewhere only :meth:`request` sets the flag.

    A process started by ``services.launch.processes.spawn`` also stops when its
    spawner dies without stopping it (a launcher killed with SIGKILL): Linux
    sends it SIGTERM then (``PR_SET_PDEATHSIG``); if the spawner is gone
    already, shutdown is requested at once.
    """

    def __init__(self, signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)):
        self._event = threading.Event()
        self._previous: dict[signal.Signals, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in signals:
                self._previous[signum] = signal.signal(signum, self._on_signal)
            if signal.SIGTERM in signals:
                self._follow_parent()

    def _follow_parent(self) -> None:
        parent = os.environ.pop(PARENT_PID_ENV, "")  # popped: not for this process's own children
        if not parent.isdigit():
            return
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
                return
        except (OSError, AttributeError):  # not Linux: the spawner's own cleanup still applies
            return
        if os.getppid() != int(parent):  # it died before the request took hold
            logger.info("the process that started this one (pid %s) is gone: shutting down", parent)
            self._event.set()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._event.is_set():
            self.restore()
            signal.raise_signal(signum)
            return
        logger.info("received %s: shutting down", signal.Signals(signum).name)
        self._event.set()

    @property
    def requested(self) -> bool:
        """True once a signal arrived or :meth:`request` was called."""
        return self._event.is_set()

    def request(self) -> None:
        """Ask for shutdown without a signal (e.g. from a supervisor command)."""
        self._event.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` [s] for a shutdown request; True if requested."""
        return self._event.wait(timeout)

    def restore(self) -> None:
        """Put the previous signal handlers back; idempotent."""
        previous, self._previous = self._previous, {}
        for signum, handler in previous.items():
            if handler is not None:  # None: installed outside Python, cannot be restored
                signal.signal(signum, handler)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.restore()
