"""The sim's safety rules (sim.safety): each holds when broken, and only then."""

from __future__ import annotations

import math

import pytest

from common.errors import ConfigError
from sim.safety import SafetyLimits, SafetyMonitor, Violation

ARMS = ("left", "right")
DT = 0.001


def monitor(**limits: float) -> SafetyMonitor:
    return SafetyMonitor(ARMS, SafetyLimits(**limits), DT)


def quiet(m: SafetyMonitor, now_s: float, **kw: object) -> Violation | None:
    """One tick of the left arm, with everything within the limits unless ``kw`` says otherwise."""
    args: dict[str, object] = dict(
        external_n=5.0, spring_n=5.0, pushing=False, commander="sup", reflex_armed=False
    )
    args.update(kw)
    return m.tick("left", now_s, **args)  # type: ignore[arg-type]


def test_the_force_limit_holds_only_once_exceeded_for_the_sustain_time() -> None:
    m = monitor(external_force_n=30.0, sustain_s=0.005)
    for i in range(4):  # four ticks above: not yet
        assert quiet(m, i * DT, external_n=31.0) is None
    v = quiet(m, 4 * DT, external_n=31.0)
    assert v is not None and v.code == "force_limit" and v.arm == "left"


def test_a_force_that_dips_below_the_limit_starts_the_count_again() -> None:
    m = monitor(external_force_n=30.0, sustain_s=0.005)
    for i in range(4):
        assert quiet(m, i * DT, external_n=31.0) is None
    assert quiet(m, 4 * DT, external_n=29.0) is None
    for i in range(4):
        assert quiet(m, (5 + i) * DT, external_n=31.0) is None


def test_the_spring_limit_holds_like_the_force_limit() -> None:
    m = monitor(spring_force_n=60.0, sustain_s=0.002)
    assert quiet(m, 0.0, spring_n=61.0) is None
    v = quiet(m, DT, spring_n=61.0)
    assert v is not None and v.code == "spring_limit"


def test_a_target_jump_beyond_the_limit_is_refused_and_one_within_it_is_not() -> None:
    m = monitor(target_jump_m=0.10)
    assert m.switched("left", 0.09, 0.0) is None
    v = m.switched("left", 0.11, 0.0)
    assert v is not None and v.code == "target_jump"
    assert m.max_jump_m == pytest.approx(0.11)


def test_a_pushing_set_point_expires_without_its_commander_and_a_renewal_keeps_it() -> None:
    m = monitor(setpoint_validity_s=0.2)
    m.heard("sup", 0.0)  # its command
    m.switched("left", 0.0, 0.0)
    assert quiet(m, 0.15, pushing=True) is None
    m.heard("sup", 0.15)
    assert quiet(m, 0.30, pushing=True) is None  # 0.15 s after the renewal
    v = quiet(m, 0.40, pushing=True)  # 0.25 s after it
    assert v is not None and v.code == "setpoint_expired"


def test_a_set_point_without_force_never_expires() -> None:
    m = monitor(setpoint_validity_s=0.2)
    m.switched("left", 0.0, 0.0)
    assert quiet(m, 10.0, pushing=False) is None


def test_another_commanders_renewal_does_not_keep_a_set_point() -> None:
    m = monitor(setpoint_validity_s=0.2)
    m.heard("sup", 0.0)
    m.switched("left", 0.0, 0.0)
    m.heard("rogue", 0.25)
    v = quiet(m, 0.3, pushing=True)
    assert v is not None and v.code == "setpoint_expired"


def test_a_lockstep_ack_confirms_the_commander_up_to_its_tick() -> None:
    m = monitor(setpoint_validity_s=0.2)
    m.switched("left", 0.0, 0.0)
    m.confirmed("sup", 1.0)
    assert quiet(m, 1.15, pushing=True) is None
    assert quiet(m, 1.25, pushing=True) is not None


def test_the_estimator_watchdog_holds_an_armed_arm_when_the_indicators_stop() -> None:
    m = monitor(estimator_silence_s=0.02)
    m.switched("left", 0.0, 0.0)
    m.indicators(0.100)
    assert quiet(m, 0.115, reflex_armed=True) is None
    v = quiet(m, 0.125, reflex_armed=True)
    assert v is not None and v.code == "estimator_lost"


def test_a_reflex_fired_for_a_silent_commander_does_not_extend_its_deadline() -> None:
    m = monitor(setpoint_validity_s=0.2)
    m.heard("sup", 0.0)
    m.switched("left", 0.0, 0.15)  # the sim fired the set-point it had armed
    v = quiet(m, 0.25, pushing=True)
    assert v is not None and v.code == "setpoint_expired"


def test_the_estimator_watchdog_ignores_silence_without_an_armed_reflex() -> None:
    m = monitor(estimator_silence_s=0.02)
    m.switched("left", 0.0, 0.0)
    assert quiet(m, 5.0, reflex_armed=False) is None


def test_the_silence_counts_from_the_switch_when_the_indicators_stopped_long_before() -> None:
    m = monitor(estimator_silence_s=0.02)
    m.indicators(0.0)
    m.switched("left", 0.0, 1.0)
    assert quiet(m, 1.015, reflex_armed=True) is None
    assert quiet(m, 1.025, reflex_armed=True) is not None


def test_inf_turns_a_limit_off() -> None:
    m = monitor(external_force_n=math.inf, setpoint_validity_s=math.inf, estimator_silence_s=math.inf)
    m.switched("left", 0.0, 0.0)
    for i in range(20):
        assert quiet(m, 100.0 + i * DT, external_n=1e6, pushing=True, reflex_armed=True) is None


@pytest.mark.parametrize("field", ["external_force_n", "spring_force_n", "sustain_s", "target_jump_m",
                                   "setpoint_validity_s", "estimator_silence_s"])  # fmt: skip
@pytest.mark.parametrize("value", [0.0, -1.0, math.nan])
def test_limits_that_are_not_positive_are_refused(field: str, value: float) -> None:
    with pytest.raises(ConfigError, match=field):
        SafetyLimits(**{field: value})


def test_an_infinite_sustain_time_is_refused() -> None:
    with pytest.raises(ConfigError, match="sustain_s"):
        SafetyLimits(sustain_s=math.inf)


def test_the_command_line_names_the_flag_of_a_bad_limit_and_converts_the_units() -> None:
    import argparse

    from sim.safety import add_safety_arguments, safety_limits

    p = argparse.ArgumentParser()
    add_safety_arguments(p)
    limits = safety_limits(p.parse_args(["--target-jump-mm", "50", "--setpoint-validity-ms", "500"]))
    assert limits.target_jump_m == pytest.approx(0.05)
    assert limits.setpoint_validity_s == pytest.approx(0.5)
    assert math.isinf(safety_limits(p.parse_args(["--force-limit-n", "inf"])).external_force_n)
    with pytest.raises(ConfigError, match="--spring-limit-n"):
        safety_limits(p.parse_args(["--spring-limit-n", "-3"]))
