"""The launcher's console: child logs, its own lines and the supervisor's progress line on one stderr."""

from __future__ import annotations

import logging
import shutil
import threading
from typing import TextIO

from common.wire.messages import SupervisorStatus

_CLEAR_LINE = "\r\x1b[K"


def progress_text(st: SupervisorStatus) -> str:
    """One line saying where the supervisor is on its route."""
    where = f"{st.fixture} ({st.fixture_index + 1}/{st.fixtures_total})" if st.fixture else "route"
    parts = [f"{where} {st.state}"]
    if st.iteration > 0:
        parts.append(f"iteration {st.iteration}")
    if st.mp:
        parts.append(st.mp)
    if len(st.zeta):
        parts.append(f"ζ {[int(z) for z in st.zeta]}")
    if st.iteration > 0:
        parts.append(f"h {st.height_m * 1e3:+.1f} mm")
        parts.append(f"F_push {st.F_push_n:.1f} N")
    if st.message:
        parts.append(st.message)
    return " · ".join(parts)


class Console:
    """The stderr stream shared by child logs, the launcher's own lines and a progress line.

    On a terminal the progress line is redrawn in place; it is cleared before
    any other line is written and drawn again below it, so child logs are never
    garbled. Writes come from pump, bus and main threads: one lock.
    """

    def __init__(self, stream: TextIO, *, tty: bool | None = None) -> None:
        self._stream = stream
        self.tty = stream.isatty() if tty is None else tty
        self._lock = threading.Lock()
        self._progress = ""  # drawn on the terminal now

    def line(self, text: str) -> None:
        """Write one whole line (a child's or the launcher's)."""
        with self._lock:
            if self._progress:
                self._stream.write(_CLEAR_LINE)
            self._stream.write(text + "\n")
            if self._progress:
                self._stream.write(self._progress)
            self._stream.flush()

    def redraw(self, text: str) -> None:
        """Replace the progress line (on a terminal; elsewhere a no-op)."""
        if not self.tty:
            return
        with self._lock:
            width = max(20, shutil.get_terminal_size().columns - 1)
            self._progress = text[:width]
            self._stream.write(_CLEAR_LINE + self._progress)
            self._stream.flush()

    def clear_progress(self) -> None:
        """Remove the progress line (before the report)."""
        with self._lock:
            if self._progress:
                self._stream.write(_CLEAR_LINE)
                self._stream.flush()
                self._progress = ""


class _ConsoleHandler(logging.Handler):
    def __init__(self, console: Console) -> None:
        super().__init__()
        self._console = console

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self._console.line(self.format(record))
        except Exception:
            self.handleError(record)


def configure_logging(level: str, console: Console) -> None:
    """Send every log record to ``console`` as ``[launch] message``, at ``level`` and above."""
    handler = _ConsoleHandler(console)
    handler.setFormatter(logging.Formatter("[launch] %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    root.setLevel(level)
