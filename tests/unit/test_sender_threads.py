"""``SenderThreads``: zenoh's sender threads go under SCHED_BATCH, nothing else does."""

from __future__ import annotations

import ctypes
import os
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import pytest

from common.bus import ZENOH_SENDER_PREFIX, BusConfig, SenderThreads, ZenohBus
from services.launch.processes import free_port

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="Linux scheduling policies and /proc"
)

PR_SET_NAME = 15
LINK_TIMEOUT_S = 10.0


@contextmanager
def named_thread(name: str) -> Iterator[int]:
    """A thread whose OS name is ``name`` (as zenoh's are), alive in the block; yields its id."""
    ready, stop = threading.Event(), threading.Event()
    tid: list[int] = []

    def body() -> None:
        ctypes.CDLL(None).prctl(PR_SET_NAME, name.encode(), 0, 0, 0)
        tid.append(threading.get_native_id())
        ready.set()
        stop.wait()

    t = threading.Thread(target=body, daemon=True)
    t.start()
    ready.wait(5)
    try:
        yield tid[0]
    finally:
        stop.set()
        t.join(5)


def test_only_threads_with_the_prefix_are_deferred() -> None:
    with named_thread("tx-test") as sender, named_thread("rx-test") as receiver:
        senders = SenderThreads("tx-test")
        assert senders.update() == 1
        assert os.sched_getscheduler(sender) == os.SCHED_BATCH
        assert os.sched_getscheduler(receiver) == os.SCHED_OTHER
        assert os.sched_getscheduler(threading.get_native_id()) == os.SCHED_OTHER  # the caller's loop
        assert senders.deferred == {sender}
        assert senders.update() == 0  # nothing new: not set again


def test_a_thread_started_later_is_found_by_the_next_update() -> None:
    senders = SenderThreads("tx-late")
    assert senders.update() == 0
    with named_thread("tx-late") as late:
        assert senders.update() == 1
        assert os.sched_getscheduler(late) == os.SCHED_BATCH


def test_without_linux_policies_nothing_happens(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delattr(os, "SCHED_BATCH")
    with named_thread("tx-none") as sender:
        assert SenderThreads("tx-none").update() == 0
        assert os.sched_getscheduler(sender) == os.SCHED_OTHER


def test_zenoh_names_its_sender_threads_as_expected() -> None:
    """The prefix is zenoh's own naming: a rename in a zenoh release fails here, not silently."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        ZenohBus(BusConfig(listen=(endpoint,))) as pub_bus,
        ZenohBus(BusConfig(connect=(endpoint,))) as sub_bus,
    ):
        inbox = sub_bus.queue_raw("clipfix/test/senders", maxlen=16, keep_latest=True)
        sub_bus.declare_alive("clipfix/test/alive/senders")  # declared after the subscription
        assert pub_bus.wait_alive("clipfix/test/alive/senders", LINK_TIMEOUT_S), "the sessions did not link"
        pub_bus.put_raw("clipfix/test/senders", b"x")
        assert inbox.recv(LINK_TIMEOUT_S) is not None, "the sample did not arrive"
        senders = SenderThreads()
        assert senders.update() >= 1, f"no thread named {ZENOH_SENDER_PREFIX}* in a linked zenoh session"
        assert all(os.sched_getscheduler(tid) == os.SCHED_BATCH for tid in senders.deferred)
