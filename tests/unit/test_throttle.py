"""common.throttle.ThrottledLog: repeated error logs, one line per period and kind."""

from __future__ import annotations

import logging

import pytest

from common.errors import ConfigError
from common.throttle import ThrottledLog

PERIOD_S = 10.0


class FakeClock:
    """A clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def make(caplog: pytest.LogCaptureFixture) -> tuple[ThrottledLog, FakeClock]:
    caplog.set_level(logging.WARNING, logger="test.throttle")
    clock = FakeClock()
    return ThrottledLog(logging.getLogger("test.throttle"), PERIOD_S, clock=clock), clock


def test_the_first_line_of_a_kind_is_written_and_its_repeats_within_the_period_are_not(
    caplog: pytest.LogCaptureFixture,
) -> None:
    log, clock = make(caplog)
    written = [log.warning("decode", "bad sample %d", i) for i in range(1000)]
    assert written == [True] + [False] * 999
    assert [r.getMessage() for r in caplog.records] == ["bad sample 0"]


def test_after_the_period_the_next_line_says_how_many_were_left_out(caplog: pytest.LogCaptureFixture) -> None:
    log, clock = make(caplog)
    for i in range(5):
        log.warning("decode", "bad sample %d", i)
    clock.now += PERIOD_S
    assert log.warning("decode", "bad sample %d", 5)
    assert caplog.records[-1].getMessage() == "bad sample 5 [4 more like it in the last 10 s]"


def test_kinds_are_throttled_apart(caplog: pytest.LogCaptureFixture) -> None:
    log, _ = make(caplog)
    log.warning("a", "a fails")
    log.warning("a", "a fails")
    log.error("b", "b fails")
    assert [r.getMessage() for r in caplog.records] == ["a fails", "b fails"]


def test_exception_writes_the_traceback_of_the_first_only(caplog: pytest.LogCaptureFixture) -> None:
    log, _ = make(caplog)
    for _ in range(3):
        try:
            raise RuntimeError("boom")
        except RuntimeError:
            log.exception("cb", "callback failed")
    assert len(caplog.records) == 1 and caplog.records[0].exc_info is not None


def test_the_kinds_remembered_are_bounded(caplog: pytest.LogCaptureFixture) -> None:
    clock = FakeClock()
    log = ThrottledLog(logging.getLogger("test.throttle"), PERIOD_S, clock=clock, max_kinds=2)
    for kind in ("a", "b", "c"):
        log.warning(kind, kind)
    assert log.warning("a", "a again")  # forgotten, so written
    assert not log.warning("c", "c again")


@pytest.mark.parametrize(("period_s", "max_kinds"), [(-1.0, 10), (float("nan"), 10), (1.0, 0)])
def test_a_bad_period_or_size_is_refused(period_s: float, max_kinds: int) -> None:
    with pytest.raises(ConfigError):
        ThrottledLog(logging.getLogger("test.throttle"), period_s, max_kinds=max_kinds)
