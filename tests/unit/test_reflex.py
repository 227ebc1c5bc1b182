"""The robot side's armed set-points: what fires them, what disarms them."""

from __future__ import annotations

import numpy as np
import pytest

from common.errors import MessageError
from common.setpoints import armed, mp_command
from common.wire.messages import ContactEvent, MPCommand, decode, encode
from sim.reflex import Reflexes, fires


def command(arm: str = "left", mp_id: int = 7, mp_name: str = "pause") -> MPCommand:
    return mp_command(
        arm=arm, commander="sup", mp_id=mp_id, mp_name=mp_name, frame_pos_m=(0.5, 0.0, 0.1),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0), target_pos_m=(0.0, 0.0, 0.0),
    )  # fmt: skip


def event(attempt: int, zeta: list[int], detector: str = "cci") -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=0, mp_id=1, attempt=attempt, fixture="P1", detector=detector, state=zeta[-1],
        zeta=np.array(zeta, float), zeta_t_s=np.zeros(len(zeta)), wall_ns=0,
    )  # fmt: skip


def test_a_trigger_survives_the_wire() -> None:
    cmd = armed(command(), "cci", 3, (0, 1, 0))
    back = decode(encode(cmd), MPCommand)
    assert back == cmd
    assert back.trigger_detector == "cci" and back.trigger_attempt == 3
    assert back.trigger_zeta.tolist() == [0.0, 1.0, 0.0]


@pytest.mark.parametrize(
    ("detector", "zeta", "field"),
    [("", [0.0, 1.0], "trigger_zeta"), ("cci", [], "trigger_zeta"), ("cci", [0.0, 2.0], "trigger_zeta"),
     ("magic", [0.0, 1.0], "trigger_detector")],
)  # fmt: skip
def test_a_malformed_trigger_is_refused_with_the_field_named(
    detector: str, zeta: list[float], field: str
) -> None:
    with pytest.raises(MessageError) as err:
        armed(command(), detector, 1, zeta)  # type: ignore[arg-type]
    assert err.value.field == field


def test_only_the_named_detector_attempt_and_sequence_fire() -> None:
    cmd = armed(command(), "cci", 3, (0, 1))
    assert fires(cmd, event(3, [0, 1]))
    assert not fires(cmd, event(2, [0, 1]))  # another attempt
    assert not fires(cmd, event(3, [0, 1], detector="fc"))  # a baseline detector
    assert not fires(cmd, event(3, [0, 1, 0]))  # a later state of the same attempt
    assert not fires(cmd, event(3, [0]))  # an earlier one
    assert not fires(cmd, event(3, [1, 1]))  # as long, another entry
    assert fires(cmd, event(3, [-0.0, 1]))  # type: ignore[list-item]  # values compared, not bytes
    assert not fires(command(), event(3, [0, 1]))  # no trigger: never armed


def hold(r: Reflexes[MPCommand], cmd: MPCommand) -> None:
    """Arm ``cmd`` with itself as what fires (the sim holds it prepared)."""
    r.arm(cmd, cmd)


def test_an_event_fires_both_arms_once_and_disarms_them() -> None:
    r: Reflexes[MPCommand] = Reflexes()
    hold(r, armed(command("left"), "cci", 1, (0, 1)))
    hold(r, armed(command("right"), "cci", 1, (0, 1)))
    assert r.fire([event(1, [0, 1, 0])]) == []
    fired = r.fire([event(1, [0, 1])])
    assert [c.arm for c in fired] == ["left", "right"]
    assert r.fire([event(1, [0, 1])]) == []  # once
    assert r.armed("left") is None and r.armed("right") is None


def test_a_later_armed_command_replaces_the_earlier_one_and_disarm_drops_it() -> None:
    r: Reflexes[MPCommand] = Reflexes()
    hold(r, armed(command(mp_id=7), "cci", 1, (0, 1)))
    hold(r, armed(command(mp_id=8), "cci", 1, (0, 1, 0)))
    assert r.fire([event(1, [0, 1])]) == []
    r.disarm("left")
    assert r.fire([event(1, [0, 1, 0])]) == []


def test_a_command_without_a_trigger_cannot_be_armed() -> None:
    with pytest.raises(ValueError, match="no trigger"):
        Reflexes[None]().arm(command(), None)
