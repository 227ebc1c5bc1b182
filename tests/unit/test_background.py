"""Scheduling helpers of ``common.cli``: ``run_in_background`` (a process that leads its own
session lowers its session's scheduling group, Linux autogroups; one started from a shell does
not), ``autogroup_nice`` (the root group, where CI runners may start the tests, has none) and
``request_short_slice`` (the slice holds for the threads started after it)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from common.cli import AUTOGROUP_FILE, autogroup_nice, request_short_slice, sched_slice_ns
from common.errors import ConfigError

# Prints the autogroup's nice before and after ("None" in the root group), and the process's own nice after.
PROBE = """
import os
from common.cli import autogroup_nice, run_in_background
before = autogroup_nice()
run_in_background(3)
print(before, autogroup_nice(), os.nice(0))
"""

needs_autogroups = pytest.mark.skipif(not os.path.exists(AUTOGROUP_FILE), reason="no Linux autogroups")


def probe(*, new_session: bool) -> tuple[int | None, int | None, int]:
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
        start_new_session=new_session,
    ).stdout.split()
    before, after, own = (None if word == "None" else int(word) for word in out)
    assert own is not None
    return before, after, own


@needs_autogroups
def test_a_session_leader_lowers_its_group() -> None:
    before, after, own = probe(new_session=True)
    assert before is not None  # setsid made it a group of its own
    assert after == min(19, before + 3)
    assert own >= 3


@needs_autogroups
def test_a_process_in_the_callers_session_leaves_its_group_alone() -> None:
    before, after, own = probe(new_session=False)
    assert after == before  # the caller's session is not reniced (None: the caller is in the root group)
    assert own >= 3


@pytest.mark.parametrize(
    ("text", "nice"),
    [
        ("/autogroup-6903 nice 0\n", 0),
        ("/autogroup-7 nice 13\n", 13),
        ("/autogroup-7 nice -5\n", -5),
        ("", None),
    ],
)
def test_the_group_nice_is_read_and_the_root_group_has_none(
    tmp_path: Path, text: str, nice: int | None
) -> None:
    path = tmp_path / "autogroup"
    path.write_text(text)
    assert autogroup_nice(str(path)) == nice


@pytest.mark.parametrize(
    "text", ["nice 3\n", "/autogroup-7 nice\n", "/autogroup-7 nice three\n", "/sched-7 nice 3\n"]
)
def test_an_unreadable_group_line_is_refused_with_what_was_read(tmp_path: Path, text: str) -> None:
    path = tmp_path / "autogroup"
    path.write_text(text)
    with pytest.raises(ValueError, match="autogroup"):
        autogroup_nice(str(path))


# Asks for a short slice, then prints the calling thread's slice and a new thread's.
SLICE_PROBE = """
import threading
from common.cli import request_short_slice, sched_slice_ns
ok = request_short_slice(250)
later = []
t = threading.Thread(target=lambda: later.append(sched_slice_ns()))
t.start()
t.join()
print(int(ok), sched_slice_ns(), later[0])
"""


@pytest.mark.skipif(sched_slice_ns() is None, reason="no sched_getattr here")
def test_a_short_slice_holds_for_the_thread_and_the_threads_it_starts() -> None:
    out = subprocess.run(
        [sys.executable, "-c", SLICE_PROBE], capture_output=True, text=True, check=True, timeout=30
    ).stdout.split()
    ok, own, later = map(int, out)
    if not ok:
        pytest.skip("this kernel refuses a custom slice")
    assert own == later == 250_000


@pytest.mark.parametrize("us", [0, 99, 100_001, 150.0])
def test_a_slice_out_of_range_is_refused_by_name(us: object) -> None:
    with pytest.raises(ConfigError, match="slice_us"):
        request_short_slice(us)  # type: ignore[arg-type]
