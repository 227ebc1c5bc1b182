"""Child processes of a launcher or test: own process group, prefixed logs, clean stop."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

from common.bus import PARENT_PID_ENV
from services.launch.cpus import keep_cpu_for_the_sim, sim_cpu_args

__all__ = [
    "EXPLICIT_PORTS",
    "STOP_TIMEOUT_S",
    "Child",
    "free_port",
    "keep_cpu_for_the_sim",  # CPU placement lives in services.launch.cpus; its callers import it here too
    "python_module",
    "sim_cpu_args",
    "spawn",
    "stop_all",
]

STOP_TIMEOUT_S = 5.0


# Ports picked for explicit listeners lie below Linux's ephemeral range (32768-60999):
# a port the kernel handed out and took back is soon handed to the next
# ephemeral bind, and every zenoh peer session listens on one (its default
# ``tcp/127.0.0.1:0``), so a listener could lose its port to such a session
# in the moment between the pick and its own bind.
EXPLICIT_PORTS = (20000, 32000)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago, outside the ephemeral range."""
    rng = random.SystemRandom()
    for _ in range(64):
        port = rng.randrange(*EXPLICIT_PORTS)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:  # all taken: let the kernel pick
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def python_module(module: str, *args: str) -> list[str]:
    """argv running ``python -m module args...`` with this interpreter."""
    return [sys.executable, "-m", module, *args]


@dataclass
class Child:
    """A running child process whose output is forwarded line by line."""

    name: str
    popen: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    _pump: threading.Thread | None = None

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.popen.poll()

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the child's whole process group (it leads its own)."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.popen.pid, sig)

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """SIGTERM, wait, then SIGKILL; returns the exit code."""
        if self.alive():
            self.signal_group(signal.SIGTERM)
            try:
                self.popen.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.signal_group(signal.SIGKILL)
                self.popen.wait(timeout_s)
        if self._pump is not None:
            self._pump.join(timeout_s)
        return int(self.popen.returncode)


def spawn(
    name: str,
    argv: Sequence[str],
    *,
    echo: TextIO | None = sys.stderr,
    keep_lines: int = 2000,
    forward: Callable[[str], None] | None = None,
) -> Child:
    """Start ``argv`` in its own session; forward its output as ``[name] line``.

    Call it from the main thread: a ClipFix child stops when the thread that
    started it ends (``common.bus.Shutdown`` asks Linux for SIGTERM then).

    Args:
        name: the prefix of every forwarded line.
        argv: the command.
        echo: where forwarded lines go (None: keep them only in ``Child.lines``).
        keep_lines: how many recent lines ``Child.lines`` keeps.
        forward: if given, called with each ``[name] line`` (on the pump thread)
            instead of writing it to ``echo``: a console that shares the stream
            with a progress line serializes its writes here.
    """
    # The child stops by itself if this process dies without stopping it (common.bus.Shutdown).
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{PARENT_PID_ENV: str(os.getpid())})
    popen = subprocess.Popen(
        list(argv),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        start_new_session=True,
        env=env,
    )
    child = Child(name, popen)

    def pump() -> None:
        assert popen.stdout is not None
        for line in popen.stdout:
            line = line.rstrip("\n")
            child.lines.append(line)
            if len(child.lines) > keep_lines:
                del child.lines[: len(child.lines) - keep_lines]
            if forward is not None:
                forward(f"[{name}] {line}")
            elif echo is not None:
                print(f"[{name}] {line}", file=echo, flush=True)

    child._pump = threading.Thread(target=pump, name=f"pump-{name}", daemon=True)
    child._pump.start()
    return child


def stop_all(children: Sequence[Child], timeout_s: float = STOP_TIMEOUT_S) -> dict[str, int]:
    """Stop every child (SIGTERM to all first, so they wind down together)."""
    for c in children:
        if c.alive():
            c.signal_group(signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for c in children:
        try:
            c.popen.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            c.signal_group(signal.SIGKILL)
            c.popen.wait(timeout_s)
    return {c.name: c.stop(timeout_s) for c in children}
