"""Layout, isolation and validation of common.wire.keys."""

from __future__ import annotations

from collections.abc import Callable

import pytest
import zenoh

from common.errors import ConfigError
from common.wire.keys import ROOT, Keys


def every_key(keys: Keys) -> list[str]:
    """Every key (and wildcard) a Keys can make, with sample arguments."""
    return [
        keys.arm_state("left"),
        keys.arm_command("left"),
        keys.gripper_command("right"),
        keys.arm_renew("left"),
        keys.arm_state_all(),
        keys.sim_truth(),
        keys.sim_status(),
        keys.estimator_indicators(),
        keys.estimator_event("cci"),
        keys.estimator_reflex("cci"),
        keys.estimator_events(),
        keys.estimator_status(),
        keys.supervisor_context(),
        keys.supervisor_status(),
        keys.supervisor_query("status"),
        keys.vision_shape(),
        keys.clock_ack("supervisor"),
        keys.alive("sim", "sim0"),
        keys.alive_role("estimator"),
        keys.alive_all(),
        keys.everything(),
    ]


def test_keys_follow_the_documented_layout() -> None:
    keys = Keys("cell1")

    assert keys.arm_state("left") == "clipfix/cell1/arm/left/state"
    assert keys.arm_command("left") == "clipfix/cell1/arm/left/command"
    assert keys.gripper_command("left") == "clipfix/cell1/arm/left/gripper"
    assert keys.arm_state_all() == "clipfix/cell1/arm/*/state"
    assert keys.sim_truth() == "clipfix/cell1/sim/truth"
    assert keys.sim_status() == "clipfix/cell1/sim/status"
    assert keys.estimator_indicators() == "clipfix/cell1/estimator/indicators"
    assert keys.estimator_event("cci") == "clipfix/cell1/estimator/events/cci"
    assert keys.estimator_events() == "clipfix/cell1/estimator/events/**"
    assert keys.estimator_status() == "clipfix/cell1/estimator/status"
    assert keys.supervisor_context() == "clipfix/cell1/supervisor/context"
    assert keys.supervisor_status() == "clipfix/cell1/supervisor/status"
    assert keys.supervisor_query("abort") == "clipfix/cell1/supervisor/query/abort"
    assert keys.vision_shape() == "clipfix/cell1/vision/shape"
    assert keys.clock_ack("vision") == "clipfix/cell1/clock/vision"
    assert keys.alive("estimator", "est-0") == "clipfix/cell1/alive/estimator/est-0"
    assert keys.alive_role("estimator") == "clipfix/cell1/alive/estimator/*"
    assert keys.alive_all() == "clipfix/cell1/alive/**"
    assert keys.everything() == "clipfix/cell1/**"
    assert keys.prefix == f"{ROOT}/cell1"


def test_every_key_is_a_valid_zenoh_key_expression_in_canonical_form() -> None:
    for key in every_key(Keys("cell1")):
        assert str(zenoh.KeyExpr(key)) == key


def test_no_two_distinct_keys_collide() -> None:
    concrete = [k for k in every_key(Keys("c")) if "*" not in k]

    assert len(set(concrete)) == len(concrete)


def test_the_wildcards_cover_exactly_what_they_are_for() -> None:
    keys = Keys("c")
    all_arms = zenoh.KeyExpr(keys.arm_state_all())
    alive = zenoh.KeyExpr(keys.alive_all())

    assert all_arms.includes(keys.arm_state("left"))
    assert all_arms.includes(keys.arm_state("right"))
    assert not all_arms.intersects(keys.arm_command("left"))
    assert alive.includes(keys.alive("sim", "sim0"))
    assert zenoh.KeyExpr(keys.alive_role("sim")).includes(keys.alive("sim", "sim0"))
    assert not zenoh.KeyExpr(keys.alive_role("sim")).intersects(keys.alive("estimator", "sim"))
    assert not alive.intersects(keys.sim_status())
    all_events = zenoh.KeyExpr(keys.estimator_events())
    assert all_events.includes(keys.estimator_event("cci"))
    assert all_events.includes(keys.estimator_event("cusum"))
    assert all_events.includes(f"{keys.prefix}/estimator/events")  # recorded before the split
    assert not all_events.intersects(keys.estimator_status())
    assert not zenoh.KeyExpr(keys.estimator_event("cci")).intersects(keys.estimator_event("fc"))
    # The reflexes' copy of an event is not an event a reader of all events takes twice.
    assert not all_events.intersects(keys.estimator_reflex("cci"))
    assert not zenoh.KeyExpr(keys.estimator_reflex("cci")).intersects(keys.estimator_reflex("fc"))
    for key in every_key(keys):
        assert zenoh.KeyExpr(keys.everything()).includes(key)


def test_keys_of_one_cell_never_intersect_keys_of_another_even_with_wildcards() -> None:
    for a in every_key(Keys("a")):
        for b in every_key(Keys("b")):
            assert not zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)), (a, b)


def test_a_cell_whose_name_prefixes_another_is_still_isolated() -> None:
    for a in every_key(Keys("cell")):
        for b in every_key(Keys("cell2")):
            assert not zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)), (a, b)


BAD_SEGMENTS = ["", "a/b", "*", "**", "a b", "arm$", "left/..", "ü", "$*"]


@pytest.mark.parametrize("bad", BAD_SEGMENTS)
def test_a_cell_that_is_not_one_plain_segment_is_rejected(bad: str) -> None:
    with pytest.raises(ConfigError, match=r"cell=.* is invalid: must match") as info:
        Keys(bad)
    assert info.value.name == "cell" and info.value.value == bad


@pytest.mark.parametrize("bad", BAD_SEGMENTS)
@pytest.mark.parametrize(
    ("method", "name"),
    [
        (lambda k, s: k.arm_state(s), "arm"),
        (lambda k, s: k.arm_command(s), "arm"),
        (lambda k, s: k.gripper_command(s), "arm"),
        (lambda k, s: k.arm_renew(s), "arm"),
        (lambda k, s: k.supervisor_query(s), "query name"),
        (lambda k, s: k.estimator_event(s), "detector"),
        (lambda k, s: k.estimator_reflex(s), "detector"),
        (lambda k, s: k.alive(s, "x"), "role"),
        (lambda k, s: k.alive("x", s), "name"),
        (lambda k, s: k.alive_role(s), "role"),
    ],
)
def test_a_name_segment_that_is_not_one_plain_segment_is_rejected(
    bad: str, method: Callable[[Keys, str], str], name: str
) -> None:
    with pytest.raises(ConfigError) as info:
        method(Keys("c"), bad)
    assert info.value.name == name


def test_a_cell_that_is_not_a_string_is_rejected() -> None:
    with pytest.raises(ConfigError, match="cell=3 is invalid"):
        Keys(3)  # type: ignore[arg-type]


def test_alive_parts_inverts_alive_and_refuses_other_keys() -> None:
    keys = Keys("c")

    assert keys.alive_parts(keys.alive("estimator", "est0")) == ("estimator", "est0")
    with pytest.raises(ConfigError):
        keys.alive_parts(Keys("other").alive("estimator", "est0"))
    with pytest.raises(ConfigError):
        keys.alive_parts(keys.sim_status())
