"""clipfix-bench choices' loop measurements: their registry, their stand-ins, and one quick run."""

from __future__ import annotations

import math
import time

import pytest

from services.sim.timing import Pacer, TickTimes
from services.tools.bench import choices_loop
from services.tools.bench.measurements import run_measurements


def test_registry_names_and_defaults() -> None:
    names = [m.name for m in choices_loop.MEASUREMENTS]
    assert names == ["pacing", "rt-priority", "sender-threads"]
    assert all(m.question and m.default_set_by for m in choices_loop.MEASUREMENTS)
    with pytest.raises(ValueError, match="unknown"):
        run_measurements("choices", choices_loop.MEASUREMENTS, ["spinning"], quick=True)


def test_senders_left_alone_touch_no_thread() -> None:
    alone = choices_loop.SendersLeftAlone()
    assert alone.update() == 0
    assert alone.deferred == set()


def test_bad_process_arguments_exit_2() -> None:
    assert choices_loop.main(["sim", "--spin"]) == 2
    assert choices_loop.main(["reader"]) == 2


def test_start_lateness_is_recorded_against_the_due_time() -> None:
    times = TickTimes()
    for late_s in (0.001, 0.002, 0.003):
        times.record(0.001, 0.0005, late_s)
    st = times.stats(sim_time_s=0.003, wall_time_s=0.003)
    assert st.start_late_p50_ms == pytest.approx(2.0)
    # A tick far behind its schedule re-anchors it, but its due time stays the one it missed.
    start = time.perf_counter() - 1.0
    pacer = Pacer(0.001, start, spin=False)
    assert pacer.wait(lambda: None) is False
    assert pacer.due_s == pytest.approx(start + 0.001)
    assert pacer.next_t > pacer.due_s


def test_sender_threads_quick_run_gives_every_figure() -> None:
    (m,) = [m for m in choices_loop.MEASUREMENTS if m.name == "sender-threads"]
    result = m.run(True)
    assert result["default"] == "sched_batch"
    assert set(result["variants"]) == {"sched_batch", "left_alone"}
    for figures in result["variants"].values():
        # A 1 s run of simulated time at 1 kHz is 1000 ticks, whatever the machine's speed.
        assert figures["ticks"] == [1000]
        for name in ("tick_work_p50_us", "period_p99_ms", "arm_states_read", "indicators_read"):
            (value,) = figures[name]
            assert math.isfinite(value) and value > 0, (name, value)
        assert figures["loop_involuntary_switches"][0] >= 0
        assert figures["start_lateness_p50_ms"][0] >= 0
