"""Round trips and rejections of common.wire.messages."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any, cast

import msgpack  # only to forge bad payloads; the project encodes via common.wire.messages
import numpy as np
import pytest

from common.errors import MessageError
from common.wire.messages import (
    EFFORT_LIMIT,
    SCHEMA_VERSION,
    ArmState,
    ClipTruth,
    ClockAck,
    FloatArray,
    GripperCommand,
    Message,
    MPCommand,
    MPContext,
    SimStatus,
    array,
    decode,
    encode,
    message,
    message_kinds,
)

SEED = 20240611


def make_arm_state(rng: np.random.Generator) -> ArmState:
    return ArmState(
        stamp_ns=1_234_000_000,
        seq=1234,
        arm="left",
        q_rad=rng.normal(size=7),
        dq_rad_s=rng.normal(size=7),
        tau_J_Nm=rng.normal(size=7),
        O_T_EE=rng.normal(size=16),
        O_dP_EE=rng.normal(size=6),
        O_F_ext_hat_K=rng.normal(size=6),
        O_F_ff_K=rng.normal(size=6),
        control_command_success_rate=0.998,
        mp_id=7,
        grasping=True,
        wall_ns=98_765_432_100,
    )


def make_mp_command(rng: np.random.Generator) -> MPCommand:
    return MPCommand(
        stamp_ns=5_000_000,
        seq=3,
        arm="right",
        commander="supervisor-1",
        mp_id=42,
        mp_name="insert",
        frame_pos_m=rng.normal(size=3),
        frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        target_pos_m=rng.normal(size=3),
        target_quat_wxyz=np.array([0.0, 1.0, 0.0, 0.0]),
        stiffness_n_m=np.array([2000.0, 2000.0, 500.0]),
        rot_stiffness_nm_rad=np.array([100.0, 100.0, 50.0]),
        damping_ratio=1.0,
        velocity_m_s=np.array([0.0, 0.01, 0.0]),
        force_n=np.array([0.0, 0.0, -2.0]),
        profile="log",
        profile_axis=1,
        profile_f_max_n=8.0,
        profile_t_rise_s=0.5,
        trigger_detector="cci",
        trigger_attempt=2,
        trigger_zeta=np.array([0.0, 1.0]),
        wall_ns=11,
    )


def make_gripper_command(rng: np.random.Generator) -> GripperCommand:
    return GripperCommand(stamp_ns=1, seq=2, arm="left", commander="supervisor-1", grasp=True)


def make_clip_truth(rng: np.random.Generator) -> ClipTruth:
    return ClipTruth(
        stamp_ns=9,
        seq=10,
        clips=("clip_a", "clip_b", "clip_c"),
        touching_opening=np.array([True, False, False]),
        touching_base=np.array([False, False, True]),
        in_pocket=np.array([False, True, False]),
        at_rear_wall=np.array([False, True, False]),
        force_n=rng.uniform(0.0, 5.0, size=3),
        resist_y_n=rng.uniform(-5.0, 5.0, size=3),
    )


def make_sim_status(rng: np.random.Generator) -> SimStatus:
    return SimStatus(
        stamp_ns=1,
        seq=1,
        level="warn",
        code="command_rejected",
        arm="left",
        field="stiffness_n_m",
        message="stiffness 9000 N/m above the 5000 N/m limit",
        mp_id=12,
        wall_ns=123_456,
    )


def make_clock_ack(rng: np.random.Generator) -> ClockAck:
    return ClockAck(stamp_ns=12_000_000, seq=12, role="supervisor", sent=7, wall_ns=123_456)


MAKERS: dict[str, Callable[[np.random.Generator], Message]] = {
    "arm_state": make_arm_state,
    "mp_command": make_mp_command,
    "gripper_command": make_gripper_command,
    "clip_truth": make_clip_truth,
    "sim_status": make_sim_status,
    "clock_ack": make_clock_ack,
}


@message("test_polyline")
class Polyline(Message):
    """A test-only kind with a variable-length 2-D array field."""

    stamp_ns: int  # [ns]
    seq: int  # sequence number
    points_m: FloatArray = array(-1, 3)  # polyline vertices (N, 3) [m]


def arm_state_wire() -> dict[str, Any]:
    """A valid ArmState as the raw map that travels, to be broken by a test."""
    wire: dict[str, Any] = msgpack.unpackb(encode(make_arm_state(np.random.default_rng(SEED))))
    return wire


def pack(wire: object) -> bytes:
    data: bytes = msgpack.packb(wire)
    return data


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("kind", sorted(MAKERS))
def test_every_kind_decodes_to_a_message_equal_to_the_one_encoded(kind: str) -> None:
    original = MAKERS[kind](np.random.default_rng(SEED))

    decoded = decode(encode(original))

    assert type(decoded) is type(original)
    assert decoded == original
    for f in dataclasses.fields(cast(Any, original)):
        mine, theirs = getattr(original, f.name), getattr(decoded, f.name)
        if isinstance(mine, np.ndarray):
            np.testing.assert_array_equal(theirs, mine)
            assert theirs.dtype == mine.dtype
        else:
            assert theirs == mine and type(theirs) is type(mine)


def test_message_kinds_maps_every_wire_kind_to_its_class() -> None:
    kinds = message_kinds()

    for kind in MAKERS:
        assert kind == kinds[kind].KIND
    assert kinds["arm_state"] is ArmState
    assert kinds["test_polyline"] is Polyline


def test_the_wire_form_is_a_versioned_map_of_plain_values() -> None:
    msg = make_arm_state(np.random.default_rng(SEED))

    wire = msgpack.unpackb(encode(msg))

    assert wire["v"] == SCHEMA_VERSION
    assert wire["kind"] == "arm_state"
    assert set(wire) == {"v", "kind"} | {f.name for f in dataclasses.fields(msg)}
    assert wire["q_rad"] == msg.q_rad.tolist()
    assert all(type(x) is float for x in wire["O_T_EE"])
    assert wire["grasping"] is True and type(wire["mp_id"]) is int


def test_decoded_arrays_are_read_only_float64() -> None:
    decoded = decode(encode(make_arm_state(np.random.default_rng(SEED))), expect=ArmState)

    assert decoded.q_rad.dtype == np.float64
    with pytest.raises(ValueError, match="read-only"):
        decoded.q_rad[0] = 1.0


def test_a_message_keeps_its_own_copy_of_a_callers_array() -> None:
    q = np.zeros(7)
    msg = dataclasses.replace(make_arm_state(np.random.default_rng(SEED)), q_rad=q)

    q[0] = 99.0

    assert msg.q_rad[0] == 0.0
    assert q.flags.writeable  # the caller's array was not frozen either


def test_lists_and_numpy_scalars_are_accepted_and_normalised() -> None:
    msg = GripperCommand(
        stamp_ns=np.int64(5),  # type: ignore[arg-type]
        seq=np.int32(6),  # type: ignore[arg-type]
        arm="left",
        commander="x",
        grasp=np.bool_(False),  # type: ignore[arg-type]
    )
    truth = ClipTruth(
        stamp_ns=0,
        seq=0,
        clips=["a"],  # type: ignore[arg-type]
        touching_opening=[True],  # type: ignore[arg-type]
        touching_base=[False],  # type: ignore[arg-type]
        in_pocket=[False],  # type: ignore[arg-type]
        at_rear_wall=[False],  # type: ignore[arg-type]
        force_n=[2],  # type: ignore[arg-type]
        resist_y_n=[-1],  # type: ignore[arg-type]
    )

    assert type(msg.stamp_ns) is int and type(msg.seq) is int and msg.grasp is False
    assert truth.clips == ("a",) and truth.force_n.dtype == np.float64
    assert decode(encode(truth)) == truth


def test_a_variable_length_2d_array_round_trips_with_any_number_of_rows() -> None:
    rng = np.random.default_rng(SEED)
    for rows in (0, 1, 5):
        line = Polyline(stamp_ns=1, seq=rows, points_m=rng.normal(size=(rows, 3)))

        decoded = decode(encode(line), expect=Polyline)

        assert decoded.points_m.shape == (rows, 3)
        assert decoded == line


def test_messages_differ_when_one_array_element_differs() -> None:
    a = make_arm_state(np.random.default_rng(SEED))
    q = a.q_rad.copy()
    q[6] += 1e-12

    assert dataclasses.replace(a, q_rad=q) != a


def test_an_empty_clip_truth_is_valid() -> None:
    empty = ClipTruth(
        stamp_ns=0,
        seq=0,
        clips=(),
        touching_opening=np.zeros(0, dtype=bool),
        touching_base=np.zeros(0, dtype=bool),
        in_pocket=np.zeros(0, dtype=bool),
        at_rear_wall=np.zeros(0, dtype=bool),
        force_n=np.zeros(0),
        resist_y_n=np.zeros(0),
    )

    assert decode(encode(empty)) == empty


# --------------------------------------------------------------------------- rejections


def test_bytes_that_are_not_msgpack_are_rejected_as_payload() -> None:
    with pytest.raises(MessageError, match=r"message\.payload: not msgpack") as info:
        decode(b"\xc1 definitely not msgpack")
    assert info.value.field == "payload"


def test_msgpack_that_is_not_a_map_is_rejected_as_payload() -> None:
    with pytest.raises(MessageError, match=r"message\.payload: expected a map, got list"):
        decode(pack([1, 2, 3]))


@pytest.mark.parametrize("version", [None, 0, 2, True, "1"])
def test_a_missing_or_wrong_schema_version_is_rejected(version: object) -> None:
    wire = arm_state_wire()
    if version is None:
        del wire["v"]
    else:
        wire["v"] = version

    with pytest.raises(MessageError, match=r"message\.v: expected schema version 1"):
        decode(pack(wire))


def test_an_unknown_kind_is_rejected_naming_the_kind() -> None:
    wire = arm_state_wire()
    wire["kind"] = "arm_sate"

    with pytest.raises(MessageError, match=r"arm_sate\.kind: unknown kind") as info:
        decode(pack(wire))
    assert info.value.kind == "arm_sate"


def test_a_message_of_another_kind_than_expected_is_rejected() -> None:
    data = encode(make_gripper_command(np.random.default_rng(SEED)))

    with pytest.raises(MessageError, match=r"gripper_command\.kind: expected kind 'arm_state'"):
        decode(data, expect=ArmState)


def test_a_missing_field_is_rejected_by_name() -> None:
    wire = arm_state_wire()
    del wire["tau_J_Nm"]

    with pytest.raises(MessageError, match=r"arm_state\.tau_J_Nm: missing field"):
        decode(pack(wire))


def test_an_unknown_extra_field_is_rejected_by_name() -> None:
    wire = arm_state_wire()
    wire["q_deg"] = [0.0] * 7

    with pytest.raises(MessageError, match=r"arm_state\.q_deg: unknown field"):
        decode(pack(wire))


BAD_ARM_STATE_VALUES = [
    # field, wire value, expected error
    ("q_rad", [0.0] * 6, r"arm_state\.q_rad: expected shape \(7,\), got \(6,\)"),
    ("q_rad", [[0.0] * 7], r"arm_state\.q_rad: expected shape \(7,\), got \(1, 7\)"),
    ("q_rad", 0.0, r"arm_state\.q_rad: expected an array of shape \(7,\), got float"),
    ("q_rad", ["a"] * 7, r"arm_state\.q_rad: expected numbers"),
    ("q_rad", [True] * 7, r"arm_state\.q_rad: expected numbers, got elements of dtype bool"),
    ("tau_J_Nm", [0.0] * 8, r"arm_state\.tau_J_Nm: expected shape \(7,\), got \(8,\)"),
    ("q_rad", [[0.0], [0.0, 1.0]], r"arm_state\.q_rad: expected a rectangular array"),
    ("O_F_ext_hat_K", [0.0, 0.0, float("nan"), 0, 0, 0], r"arm_state\.O_F_ext_hat_K: non-finite"),
    ("O_T_EE", [float("inf")] + [0.0] * 15, r"arm_state\.O_T_EE: non-finite value inf at index"),
    ("control_command_success_rate", float("nan"), r"control_command_success_rate: non-finite"),
    ("control_command_success_rate", "1.0", r"control_command_success_rate: expected float"),
    ("seq", 3.0, r"arm_state\.seq: expected int, got float"),
    ("mp_id", True, r"arm_state\.mp_id: expected int, got bool"),
    ("grasping", 1, r"arm_state\.grasping: expected bool, got int"),
    ("arm", 0, r"arm_state\.arm: expected str, got int"),
]


@pytest.mark.parametrize(("field", "value", "error"), BAD_ARM_STATE_VALUES)
def test_a_wrong_type_shape_or_non_finite_value_is_rejected_by_field(
    field: str, value: object, error: str
) -> None:
    wire = arm_state_wire()
    wire[field] = value

    with pytest.raises(MessageError, match=error) as info:
        decode(pack(wire))
    assert (info.value.kind, info.value.field) == ("arm_state", field)


@pytest.mark.parametrize(
    ("field", "value", "error"),
    [
        ("profile", "quadratic", r"mp_command\.profile: must be one of \('constant'"),
        ("profile_axis", 3, r"mp_command\.profile_axis: must be in \[0, 2\], got 3"),
        ("profile_axis", -1, r"mp_command\.profile_axis: must be in \[0, 2\], got -1"),
    ],
)
def test_an_mp_command_with_an_unknown_profile_or_axis_is_rejected(
    field: str, value: object, error: str
) -> None:
    wire = msgpack.unpackb(encode(make_mp_command(np.random.default_rng(SEED))))
    wire[field] = value

    with pytest.raises(MessageError, match=error):
        decode(pack(wire))


def test_a_sim_status_with_an_unknown_level_is_rejected() -> None:
    wire = msgpack.unpackb(encode(make_sim_status(np.random.default_rng(SEED))))
    wire["level"] = "fatal"

    with pytest.raises(MessageError, match=r"sim_status\.level: must be one of"):
        decode(pack(wire))


def test_clip_truth_arrays_must_have_one_entry_per_clip() -> None:
    wire = msgpack.unpackb(encode(make_clip_truth(np.random.default_rng(SEED))))
    wire["in_pocket"] = [True, False]

    with pytest.raises(MessageError, match=r"clip_truth\.in_pocket: expected 3 entries"):
        decode(pack(wire))


def test_clip_truth_flags_must_be_bools_and_clips_must_be_str() -> None:
    wire = msgpack.unpackb(encode(make_clip_truth(np.random.default_rng(SEED))))

    with pytest.raises(MessageError, match=r"clip_truth\.touching_opening: expected bools"):
        decode(pack({**wire, "touching_opening": [1.0, 0.0, 0.0]}))
    with pytest.raises(MessageError, match=r"clip_truth\.clips: item 1: expected str"):
        decode(pack({**wire, "clips": ["a", 2, "c"]}))


def test_a_2d_array_with_the_wrong_row_width_is_rejected() -> None:
    with pytest.raises(MessageError, match=r"test_polyline\.points_m: expected shape \(N, 3\)"):
        Polyline(stamp_ns=0, seq=0, points_m=np.zeros((4, 2)))
    with pytest.raises(MessageError, match=r"test_polyline\.points_m: expected shape \(N, 3\)"):
        Polyline(stamp_ns=0, seq=0, points_m=np.zeros((0, 2)))


def test_a_message_holding_nan_cannot_be_built_so_it_can_never_be_encoded() -> None:
    q = np.zeros(7)
    q[3] = np.nan
    valid = make_arm_state(np.random.default_rng(SEED))

    with pytest.raises(MessageError, match=r"arm_state\.q_rad: non-finite value nan at index \(3,\)"):
        dataclasses.replace(valid, q_rad=q)


def test_an_int_msgpack_cannot_carry_is_refused_when_built() -> None:
    with pytest.raises(MessageError, match=r"gripper_command\.stamp_ns: .* does not fit in 64 bits"):
        GripperCommand(stamp_ns=2**64, seq=0, arm="left", commander="x", grasp=True)


def test_huge_but_finite_values_of_a_field_without_a_limit_are_accepted() -> None:
    force = np.array([1e308, 1e308, 1.0])  # their sum overflows; each one is finite

    command = dataclasses.replace(make_mp_command(np.random.default_rng(SEED)), force_n=force)

    np.testing.assert_array_equal(command.force_n, force)


def test_huge_but_finite_values_on_the_wire_of_a_field_without_a_limit_are_accepted() -> None:
    wire = cast(dict[str, Any], msgpack.unpackb(encode(make_mp_command(np.random.default_rng(SEED)))))
    wire["force_n"] = [1e308, 1e308, 0.0]  # the arrays' sum overflows

    msg = decode(pack(wire))

    assert isinstance(msg, MPCommand)
    np.testing.assert_array_equal(msg.force_n, wire["force_n"])


def test_ints_in_a_float_array_on_the_wire_are_floats_after_decoding() -> None:
    wire = arm_state_wire()
    wire["q_rad"] = [0, 1, 2, 3, 4, 5, 6]

    msg = decode(pack(wire))

    assert isinstance(msg, ArmState) and msg.q_rad.dtype == np.float64
    np.testing.assert_array_equal(msg.q_rad, np.arange(7.0))
    assert not msg.q_rad.flags.writeable and not msg.dq_rad_s.flags.writeable


def test_messages_are_frozen() -> None:
    msg = make_gripper_command(np.random.default_rng(SEED))

    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.grasp = False  # type: ignore[misc]


def test_encode_refuses_an_object_that_is_not_a_registered_kind() -> None:
    with pytest.raises(TypeError, match="not a registered message kind"):
        encode(object())  # type: ignore[arg-type]


# --------------------------------------------------------------------------- schema definition


def test_a_kind_must_start_with_stamp_ns_and_seq() -> None:
    with pytest.raises(TypeError, match="first fields must be stamp_ns: int, seq: int"):

        @message("test_no_stamp")
        class NoStamp(Message):
            seq: int
            stamp_ns: int


def test_a_kind_name_cannot_be_registered_twice() -> None:
    with pytest.raises(ValueError, match="already ArmState"):

        @message("arm_state")
        class Impostor(Message):
            stamp_ns: int
            seq: int


def test_a_field_of_an_unsupported_type_is_refused_at_definition() -> None:
    with pytest.raises(TypeError, match=r"test_dict_field\.extra: unsupported field type"):

        @message("test_dict_field")
        class DictField(Message):
            stamp_ns: int
            seq: int
            extra: dict[str, str]

    assert "test_dict_field" not in message_kinds()


# --------------------------------------------------------------------------- physical limits


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("O_F_ext_hat_K", 1e308),
        ("O_F_ext_hat_K", -2e6),
        ("O_F_ff_K", 1e7),
        ("tau_J_Nm", 1e300),
        ("q_rad", 1e3),
        ("dq_rad_s", 1e5),
        ("O_T_EE", 1e4),
        ("O_dP_EE", -1e5),
    ],
)
def test_a_finite_but_physically_absurd_arm_state_value_is_rejected_at_decode_by_field(
    field: str, value: float
) -> None:
    wire = arm_state_wire()
    wire[field] = [value] + wire[field][1:]
    with pytest.raises(MessageError) as err:
        decode(pack(wire))
    assert (err.value.kind, err.value.field) == ("arm_state", field)
    assert "magnitude" in err.value.reason


def test_a_physically_absurd_value_is_rejected_when_built_too() -> None:
    msg = make_arm_state(np.random.default_rng(SEED))
    with pytest.raises(MessageError, match="O_F_ext_hat_K"):
        dataclasses.replace(msg, O_F_ext_hat_K=np.array([1e308, 0.0, 0.0, 0.0, 0.0, 0.0]))


def test_values_at_the_limit_are_accepted() -> None:
    wire = arm_state_wire()
    wire["O_F_ext_hat_K"] = [EFFORT_LIMIT, -EFFORT_LIMIT, 0.0, 0.0, 0.0, 0.0]
    assert decode(pack(wire), ArmState).O_F_ext_hat_K[0] == EFFORT_LIMIT


@pytest.mark.parametrize(("field", "value"), [("seq", -1), ("stamp_ns", -5), ("epoch", -1)])
def test_a_negative_arm_state_seq_stamp_or_epoch_is_rejected(field: str, value: int) -> None:
    wire = arm_state_wire()
    wire[field] = value
    with pytest.raises(MessageError, match=field):
        decode(pack(wire))


@pytest.mark.parametrize("rate", [-0.1, 1.5])
def test_a_command_success_rate_outside_0_to_1_is_rejected(rate: float) -> None:
    wire = arm_state_wire()
    wire["control_command_success_rate"] = rate
    with pytest.raises(MessageError, match="control_command_success_rate"):
        decode(pack(wire))


def test_an_arm_state_recorded_before_the_epoch_field_decodes_with_epoch_0() -> None:
    wire = arm_state_wire()
    del wire["epoch"]
    msg = decode(pack(wire), ArmState)
    assert msg.epoch == 0
    assert msg == dataclasses.replace(make_arm_state(np.random.default_rng(SEED)), epoch=0)


def test_an_arm_state_built_without_an_epoch_has_epoch_0() -> None:
    assert make_arm_state(np.random.default_rng(SEED)).epoch == 0


def make_mp_context(quat: list[float]) -> MPContext:
    return MPContext(
        stamp_ns=1, seq=1, commander="sup", mp_id=3, mp_name="insertion", attempt=1, fixture="P1",
        frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array(quat), wall_ns=1,
    )  # fmt: skip


@pytest.mark.parametrize(
    "quat", [[2.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [1e-3, 0.0, 0.0, 0.0], [1.0, 1.0, 0, 0]]
)
def test_an_mp_context_with_a_non_unit_quaternion_is_rejected(quat: list[float]) -> None:
    with pytest.raises(MessageError, match="frame_quat_wxyz"):
        make_mp_context(quat)
    wire = cast(dict[str, Any], msgpack.unpackb(encode(make_mp_context([1.0, 0.0, 0.0, 0.0]))))
    wire["frame_quat_wxyz"] = quat
    with pytest.raises(MessageError, match="frame_quat_wxyz"):
        decode(pack(wire))


def test_an_mp_context_quaternion_a_rounding_error_off_unit_is_accepted() -> None:
    s = math.sqrt(0.5) * (1.0 + 1e-9)
    assert make_mp_context([s, 0.0, 0.0, s]).frame_quat_wxyz[0] == s
