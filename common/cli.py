"""What every ClipFix process's command line shares: the log level and format,
and the exit status for bad input.

    p = argparse.ArgumentParser(prog="clipfix-x")
    add_log_level(p)
    args = p.parse_args()
    start_logging(args.log_level)
    try:
        config = ...                       # may raise ClipFixError
    except ClipFixError as exc:
        return refuse("clipfix-x", exc)    # one line on stderr, exit 2
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import logging
import math
import os
import platform
import sys
from collections.abc import Callable

from common.errors import ConfigError

EXIT_BAD_INPUT = 2  # a wrong option value or a missing file: nothing was started
# A result (or recording) could not be written: disk full, no permission, an I/O
# error (common.files.WriteFailed). The same code in every CLI that writes one.
EXIT_WRITE_FAILED = 4
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
# How much a process off the 1 kHz path (the supervisor, the vision stub)
# lowers its own priority: when it wakes with the sim and the estimator on a
# two-core machine, the 1 kHz loops get the core first. 10 weighs it about a
# tenth of a nice-0 process; it still has the core whenever they sleep.
BACKGROUND_NICE = 10
# Linux's scheduling group of this process's session (autogroups): "/autogroup-N nice K",
# or nothing for a process in the root group (one whose session was never made by setsid).
AUTOGROUP_FILE = "/proc/self/autogroup"
NICE_MAX = 19


def parser_from_doc(prog: str, doc: str | None, *, epilog_from: int | None = None) -> argparse.ArgumentParser:
    """A command's parser whose ``--help`` is its module docstring.

    The first paragraph is the description; with ``epilog_from``, the paragraphs
    from that index on (``-1``: the last alone) follow the options, as written.
    """
    paragraphs = (doc or prog).split("\n\n")
    if epilog_from is None:
        return argparse.ArgumentParser(prog=prog, description=paragraphs[0])
    return argparse.ArgumentParser(
        prog=prog,
        description=paragraphs[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n\n".join(paragraphs[epilog_from:]),
    )


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse ``type`` for an integer of at least ``low``: anything else is argparse's exit 2."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


def positive_float(text: str) -> float:
    """An argparse ``type`` for a finite number above 0: anything else is argparse's exit 2."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def add_log_level(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` (default INFO; any case; another value is refused by argparse, exit 2)."""
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default="INFO")


def start_logging(level: str) -> None:
    """Log to stderr in the format every process uses (the launcher prefixes each line)."""
    logging.basicConfig(level=level, format=LOG_FORMAT)


def refuse(prog: str, exc: Exception) -> int:
    """Say on stderr why ``prog`` will not start; returns the exit status for it."""
    print(f"{prog}: {exc}", file=sys.stderr)
    return EXIT_BAD_INPUT


# The collector of a 1 kHz process: what start-up made is frozen, and the young
# generation is collected every 50 000 allocations instead of every 700, so a
# collection pass seldom lands inside a tick (docs/performance.md).
GC_THRESHOLDS = (50_000, 50, 100)


def freeze_gc() -> None:
    """Collect, freeze what survives, and collect rarely from now on (see ``GC_THRESHOLDS``)."""
    gc.collect()
    gc.freeze()
    gc.set_threshold(*GC_THRESHOLDS)


def run_in_background(increment: int = BACKGROUND_NICE) -> None:
    """Lower this process's CPU priority by ``increment``; a refusal is logged, not fatal.

    ``nice`` alone is not enough where Linux groups processes by session
    (autogroups, on by default in most distributions' kernels, and on this
    project's machines): the scheduler first shares a core among the groups,
    and nice orders only the threads within one. ``services.launch.processes.spawn``
    starts each ClipFix process in a session of its own, so a niced supervisor
    would still weigh as much as the estimator. A process that leads its own
    session therefore lowers its group too: that group holds only it and its
    children. A process started from a shell leaves the shell's group alone.
    What it gains: docs/performance.md.
    """
    log = logging.getLogger("clipfix")
    try:
        os.nice(increment)
    except (OSError, AttributeError) as exc:  # AttributeError: no os.nice on this OS
        log.warning("could not lower the priority by %d: %s", increment, exc)
    if not _leads_own_session():
        return
    try:
        nice = autogroup_nice()
        if nice is None:  # the root group: not this session's to change
            return
        with open(AUTOGROUP_FILE, "w") as f:
            f.write(str(min(NICE_MAX, nice + increment)))
    except FileNotFoundError:  # a kernel without autogroups: nice did it all
        return
    except (OSError, ValueError) as exc:
        log.warning("could not lower the priority of this session's group by %d: %s", increment, exc)


def autogroup_nice(path: str = AUTOGROUP_FILE) -> int | None:
    """The nice of this process's scheduling group (Linux autogroups); None in the root group.

    Linux prints nothing for a process outside any autogroup: one whose session
    was never made by ``setsid`` (a child of PID 1 run without it, as some CI
    runners start their jobs).

    Raises:
        FileNotFoundError: a kernel without autogroups.
        OSError, ValueError: the file could not be read as "/autogroup-N nice K".
    """
    with open(path) as f:
        text = f.read()
    if not text.strip():
        return None
    parts = text.split()
    if len(parts) == 3 and parts[0].startswith("/autogroup-") and parts[1] == "nice":
        try:
            return int(parts[2])
        except ValueError:
            pass
    raise ValueError(f"{path}: expected '/autogroup-N nice K', read {text!r}")


def _leads_own_session() -> bool:
    try:
        return os.getsid(0) == os.getpid()
    except (OSError, AttributeError):  # AttributeError: no sessions on this OS
        return False


# --------------------------------------------------------------------------- scheduler slice

# The slice a 1 kHz process asks Linux's scheduler for [us]. Linux's EEVDF
# scheduler lets a woken thread interrupt a running one before the latter's
# slice is over when the woken one asked for a shorter slice (Linux 6.12 on;
# older kernels refuse or ignore the request, and the process runs on). With
# the default slice, a zenoh thread woken with a sample could wait a whole
# slice behind a busy supervisor or reader. 100 us is the shortest the kernel
# grants.
SHORT_SLICE_US = 100
SLICE_US_RANGE = (100, 100_000)  # what Linux accepts (it clamps to this)
# sched_setattr / sched_getattr, by machine: Python has no binding for them.
_SCHED_ATTR_SYSCALLS = {"x86_64": (314, 315), "aarch64": (274, 275)}


class _SchedAttr(ctypes.Structure):
    """Linux's ``struct sched_attr`` (include/uapi/linux/sched/types.h)."""

    _fields_ = [
        ("size", ctypes.c_uint32),
        ("sched_policy", ctypes.c_uint32),
        ("sched_flags", ctypes.c_uint64),
        ("sched_nice", ctypes.c_int32),
        ("sched_priority", ctypes.c_uint32),
        ("sched_runtime", ctypes.c_uint64),  # for a SCHED_OTHER thread: its slice
        ("sched_deadline", ctypes.c_uint64),
        ("sched_period", ctypes.c_uint64),
        ("sched_util_min", ctypes.c_uint32),
        ("sched_util_max", ctypes.c_uint32),
    ]


def _sched_attr_calls() -> tuple[ctypes.CDLL, int, int] | None:
    calls = _SCHED_ATTR_SYSCALLS.get(platform.machine()) if sys.platform == "linux" else None
    if calls is None:
        return None
    try:
        return ctypes.CDLL(None, use_errno=True), *calls
    except OSError:
        return None


def _read_sched_attr(libc: ctypes.CDLL, getattr_nr: int, tid: int) -> _SchedAttr | None:
    attr = _SchedAttr()
    if libc.syscall(getattr_nr, tid, ctypes.byref(attr), ctypes.sizeof(attr), 0) != 0:
        return None
    return attr


def sched_slice_ns(tid: int = 0) -> int | None:
    """The slice the scheduler gives thread ``tid`` (0: the calling one) [ns]; None where unknown."""
    calls = _sched_attr_calls()
    if calls is None:
        return None
    libc, _, getattr_nr = calls
    attr = _read_sched_attr(libc, getattr_nr, tid)
    return None if attr is None else int(attr.sched_runtime)


def request_short_slice(us: int = SHORT_SLICE_US) -> bool:
    """Ask for a ``us`` scheduler slice for the calling thread and every thread it starts later.

    Call it before the bus opens, so zenoh's threads (which take the samples
    in and send the events out) inherit it. It needs no privileges: it asks to
    run shorter, not more. What it gains: docs/performance.md.
    Returns whether the kernel took it; a refusal (an old kernel, another OS)
    is logged, and the process runs on with the default slice.

    Raises:
        ConfigError: ``us`` is outside ``SLICE_US_RANGE``.
    """
    lo, hi = SLICE_US_RANGE
    if not (type(us) is int and lo <= us <= hi):
        raise ConfigError("slice_us", us, f"must be an int within [{lo}, {hi}] us")
    log = logging.getLogger("clipfix")
    calls = _sched_attr_calls()
    if calls is None:
        log.info(
            "no sched_setattr on %s %s: the scheduler's default slice stays", sys.platform, platform.machine()
        )
        return False
    libc, setattr_nr, getattr_nr = calls
    attr = _read_sched_attr(libc, getattr_nr, 0)
    if attr is None:
        log.warning("could not read this thread's scheduling: %s", os.strerror(ctypes.get_errno()))
        return False
    before = int(attr.sched_runtime)
    attr.size = ctypes.sizeof(attr)
    attr.sched_flags = 0
    attr.sched_runtime = us * 1000
    if libc.syscall(setattr_nr, 0, ctypes.byref(attr), 0) != 0:
        log.warning("could not ask for a %d us slice: %s", us, os.strerror(ctypes.get_errno()))
        return False
    log.info("scheduler slice %d us (was %d us)", us, before // 1000)
    return True


# --------------------------------------------------------------------------- CPU wake-up latency

# Linux's PM QoS interface for the CPUs' wake-up latency: while a process holds
# it open with a value written, no idle CPU enters a state slower to leave
# than that (Documentation/power/pm_qos_interface.rst). Real-time Linux setups
# for robot arms ask for 0; so do the two 1 kHz processes, best effort.
CPU_LATENCY_FILE = "/dev/cpu_dma_latency"
CPU_LATENCY_US = 0
CPU_LATENCY_US_MAX = 2_000_000_000  # what fits the s32 the kernel takes


def add_cpu_latency(parser: argparse.ArgumentParser) -> None:
    """``--cpu-latency-us`` (see :class:`CpuLatencyRequest`)."""
    parser.add_argument(
        "--cpu-latency-us",
        type=int,
        default=CPU_LATENCY_US,
        help="ask Linux to keep every idle CPU able to wake within this many us while this "
        f"process runs ({CPU_LATENCY_FILE}; default {CPU_LATENCY_US}: idle CPUs poll instead of "
        "halting; refused without root, then it runs on), -1 not to ask",
    )


class CpuLatencyRequest:
    """Hold a PM QoS CPU wake-up latency request for the ``with`` block (``us`` < 0: none).

    A sample sent to a process whose CPU is idle waits for that CPU to wake;
    on a virtual machine a halted virtual CPU wakes through the host, tens to
    hundreds of microseconds. With 0, idle CPUs poll instead, and no sample
    waits for a wake-up (docs/performance.md). The cost: an idle CPU keeps
    spinning (on a VM, its host core stays busy). The kernel drops the request
    when the file closes, also when the process dies. Refused (not root, no
    such file, another OS): logged, and the process runs on, as libfranka's
    ``RealtimeConfig::kIgnore`` would.

    Raises:
        ConfigError: ``us`` is not an int within [-1, ``CPU_LATENCY_US_MAX``].
    """

    def __init__(self, us: int = CPU_LATENCY_US, path: str = CPU_LATENCY_FILE) -> None:
        if not (type(us) is int and -1 <= us <= CPU_LATENCY_US_MAX):
            raise ConfigError("cpu_latency_us", us, f"must be an int within [-1, {CPU_LATENCY_US_MAX}]")
        self.us = us
        self.path = path
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __enter__(self) -> CpuLatencyRequest:
        if self.us < 0:
            return self
        log = logging.getLogger("clipfix")
        try:
            fd = os.open(self.path, os.O_WRONLY)
        except OSError as exc:
            log.info("no CPU wake-up latency request (%s): idle CPUs may sleep deeper", exc)
            return self
        try:
            os.write(fd, self.us.to_bytes(4, sys.byteorder, signed=True))
        except OSError as exc:
            os.close(fd)
            log.warning("could not request a %d us CPU wake-up latency: %s", self.us, exc)
            return self
        self._fd = fd
        log.info("CPU wake-up latency held at %d us (%s)", self.us, self.path)
        return self

    def __exit__(self, *_exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
