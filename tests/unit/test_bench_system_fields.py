"""The system bench's light reading of 1 kHz arm states: what it takes, what it refuses."""

from __future__ import annotations

import msgpack
import numpy as np

from common.wire.messages import ArmState, SimStatus, encode
from services.tools.bench.system import state_fields


def arm_state(mp_id: int = 7, wall_ns: int = 123_456) -> ArmState:
    z = np.zeros
    return ArmState(
        stamp_ns=42_000_000,
        seq=42,
        arm="right",
        q_rad=z(7),
        dq_rad_s=z(7),
        tau_J_Nm=z(7),
        O_T_EE=np.eye(4).reshape(-1, order="F"),
        O_dP_EE=z(6),
        O_F_ext_hat_K=z(6),
        O_F_ff_K=z(6),
        control_command_success_rate=1.0,
        mp_id=mp_id,
        grasping=True,
        wall_ns=wall_ns,
    )


def test_an_arm_state_gives_its_arm_mp_id_and_both_times() -> None:
    assert state_fields(encode(arm_state())) == ("right", 7, 42_000_000, 123_456)


def test_a_payload_that_is_not_msgpack_gives_none() -> None:
    assert state_fields(b"\xc1 not msgpack") is None


def test_another_kind_gives_none() -> None:
    status = SimStatus(
        stamp_ns=1, seq=1, level="info", code="x", arm="", field="", message="", mp_id=0, wall_ns=1
    )
    assert state_fields(encode(status)) is None


def test_a_field_of_the_wrong_type_gives_none() -> None:
    wire = msgpack.unpackb(encode(arm_state()))
    wire["mp_id"] = "7"
    assert state_fields(msgpack.packb(wire)) is None


def test_another_schema_version_gives_none() -> None:
    wire = msgpack.unpackb(encode(arm_state()))
    wire["v"] = 2
    assert state_fields(msgpack.packb(wire)) is None
