"""Message.from_arrays: the sim's trusted 1 kHz construction path of common.wire.messages."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from common.errors import MessageError
from common.wire.messages import ArmState, decode, encode

SEED = 20240612


def arm_state_fields(rng: np.random.Generator) -> dict[str, Any]:
    """What sim_server passes: float64 arrays straight out of numpy, Python scalars."""
    return {
        "stamp_ns": 2_001_000_000,
        "seq": 2001,
        "arm": "right",
        "q_rad": rng.normal(size=7),
        "dq_rad_s": rng.normal(size=7),
        "tau_J_Nm": rng.normal(size=7),
        "O_T_EE": rng.normal(size=(4, 4)).reshape(16, order="F"),
        "O_dP_EE": rng.normal(size=6),
        "O_F_ext_hat_K": rng.normal(size=6),
        "O_F_ff_K": rng.normal(size=6),
        "control_command_success_rate": 97 / 100,
        "mp_id": 12,
        "grasping": True,
        "wall_ns": 123_456_789_000,
        "epoch": 7,
    }


FIELDS = arm_state_fields(np.random.default_rng(SEED))
FLOAT_ARRAYS = [k for k, v in FIELDS.items() if isinstance(v, np.ndarray)]
FLOAT_SCALARS = [k for k, v in FIELDS.items() if type(v) is float]


def test_the_fixture_covers_every_field_of_arm_state() -> None:
    assert list(FIELDS) == [f.name for f in dataclasses.fields(ArmState)]
    assert len(FLOAT_ARRAYS) == 7
    assert FLOAT_SCALARS == ["control_command_success_rate"]


def test_from_arrays_builds_the_arm_state_the_constructor_builds() -> None:
    fields = arm_state_fields(np.random.default_rng(SEED))
    trusted = ArmState.from_arrays(**fields)
    checked = ArmState(**fields)
    assert type(trusted) is ArmState
    assert trusted == checked
    for name in FIELDS:
        assert np.array_equal(getattr(trusted, name), getattr(checked, name)), name


def test_from_arrays_differs_when_a_field_differs() -> None:
    fields = arm_state_fields(np.random.default_rng(SEED))
    other = {**fields, "q_rad": fields["q_rad"] + 1e-9}
    assert ArmState.from_arrays(**fields) != ArmState(**other)


def test_an_arm_state_from_arrays_survives_an_encode_decode_round_trip() -> None:
    fields = arm_state_fields(np.random.default_rng(SEED))
    msg = ArmState.from_arrays(**fields)
    back = decode(encode(msg), ArmState)
    assert back == msg
    assert back == ArmState(**fields)


# from_arrays sums with ndarray.sum(), which warns on the overflow it then handles.
@pytest.mark.filterwarnings("ignore:overflow encountered in reduce:RuntimeWarning")
def test_huge_but_finite_values_whose_sum_overflows_pass_here_and_are_refused_at_decode() -> None:
    # from_arrays proves finiteness only; the physical limits are the receivers' check
    fields = arm_state_fields(np.random.default_rng(SEED))
    fields["tau_J_Nm"] = np.full(7, 1e308)  # the sum is inf; every value is finite
    msg = ArmState.from_arrays(**fields)
    np.testing.assert_array_equal(msg.tau_J_Nm, fields["tau_J_Nm"])
    with pytest.raises(MessageError, match="tau_J_Nm"):
        decode(encode(msg))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("name", FLOAT_ARRAYS)
def test_a_non_finite_value_in_a_float_array_raises_naming_that_field(name: str, bad: float) -> None:
    fields = arm_state_fields(np.random.default_rng(SEED))
    fields[name] = fields[name].copy()
    fields[name][3] = bad
    with pytest.raises(MessageError) as info:
        ArmState.from_arrays(**fields)
    assert info.value.kind == "arm_state"
    assert info.value.field == name


@pytest.mark.parametrize("name", FLOAT_SCALARS)
def test_a_nan_float_scalar_raises_naming_that_field(name: str) -> None:
    fields = {**arm_state_fields(np.random.default_rng(SEED)), name: float("nan")}
    with pytest.raises(MessageError) as info:
        ArmState.from_arrays(**fields)
    assert info.value.kind == "arm_state"
    assert info.value.field == name


def test_a_nan_numpy_float_scalar_raises_naming_that_field() -> None:
    fields = {
        **arm_state_fields(np.random.default_rng(SEED)),
        "control_command_success_rate": np.float64("nan"),
    }
    with pytest.raises(MessageError) as info:
        ArmState.from_arrays(**fields)
    assert info.value.field == "control_command_success_rate"
