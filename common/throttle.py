"""Logs of repeated errors, throttled by kind: the first at once, then at most one per period.

A 1 kHz loop that meets the same fault on every tick would otherwise write a
thousand lines (or tracebacks) a second and bury everything else. Each *kind*
(e.g. a key, a status code) is throttled on its own, so one noisy fault does
not hide a different one; a line after a quiet spell says how many were
left out::

    log = ThrottledLog(logger)
    log.warning("decode:" + key, "%s: %s", key, exc)
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from common.errors import ConfigError

PERIOD_S = 10.0


class ThrottledLog:
    """Per-kind throttle in front of a ``logging.Logger``; safe to share between threads.

    Args:
        logger: where the lines go.
        period_s: least time between two lines of one kind [s].
        clock: the time source [s]; ``time.monotonic`` unless a test passes its own.
        max_kinds: kinds remembered; past it the oldest is forgotten (memory stays bounded
            when kinds come from outside input, e.g. key names).

    Raises:
        ConfigError: ``period_s`` is negative or ``max_kinds`` below 1.
    """

    def __init__(
        self,
        logger: logging.Logger,
        period_s: float = PERIOD_S,
        *,
        clock: Callable[[], float] = time.monotonic,
        max_kinds: int = 1024,
    ) -> None:
        if not period_s >= 0.0:
            raise ConfigError("period_s", period_s, "must be >= 0 s")
        if max_kinds < 1:
            raise ConfigError("max_kinds", max_kinds, "must be >= 1")
        self.logger = logger
        self.period_s = period_s
        self._clock = clock
        self._max_kinds = max_kinds
        self._lock = threading.Lock()
        self._kinds: dict[str, tuple[float, int]] = {}  # kind -> (time of the last line, left out since)

    def log(self, level: int, kind: str, msg: str, *args: Any, exc_info: bool = False) -> bool:
        """Log ``msg % args`` at ``level`` unless ``kind`` was logged within the period.

        Returns:
            Whether the line was written (else it was counted, and the next one says so).
        """
        now = self._clock()
        with self._lock:
            last = self._kinds.get(kind)
            if last is not None and now - last[0] < self.period_s:
                self._kinds[kind] = (last[0], last[1] + 1)
                return False
            left_out = last[1] if last is not None else 0
            self._kinds.pop(kind, None)  # re-insert: the dict's order is the kinds' age
            self._kinds[kind] = (now, 0)
            if len(self._kinds) > self._max_kinds:
                del self._kinds[next(iter(self._kinds))]
        if left_out:
            msg += f" [{left_out} more like it in the last {self.period_s:g} s]"
        self.logger.log(level, msg, *args, exc_info=exc_info)
        return True

    def warning(self, kind: str, msg: str, *args: Any) -> bool:
        return self.log(logging.WARNING, kind, msg, *args)

    def error(self, kind: str, msg: str, *args: Any) -> bool:
        return self.log(logging.ERROR, kind, msg, *args)

    def exception(self, kind: str, msg: str, *args: Any) -> bool:
        """``error`` with the traceback of the exception being handled."""
        return self.log(logging.ERROR, kind, msg, *args, exc_info=True)
