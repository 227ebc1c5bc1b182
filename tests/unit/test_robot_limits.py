"""Command limits and set-points of sim/robot.py, and the impedance law of sim/impedance.py."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from common.setpoints import mp_command
from common.wire.messages import MPCommand
from sim.impedance import (
    NULLSPACE_STIFFNESS,
    ImpedanceSetpoint,
    joint_torques,
    orientation_error,
    task_wrench,
)
from sim.physics import ArmKinematics
from sim.robot import (
    MAX_DAMPING_RATIO,
    MAX_FORCE_N,
    MAX_RISE_TIME_S,
    MAX_ROT_STIFFNESS_NM_RAD,
    MAX_SPEED_M_S,
    MAX_STIFFNESS_N_M,
    MIN_RISE_TIME_S,
    PANDA_REACH_M,
    ArmController,
    check_command,
    prepare,
)

SEED = 20250117
BASE_POS_M = np.array([0.0, 0.30, 0.0])
Q_REST = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
# Object frame of a fixture at yaw -90 deg: object y (insertion) is world +x.
YAW_M90_QUAT = (math.cos(-math.pi / 4), 0.0, 0.0, math.sin(-math.pi / 4))
FRAME_POS_M = (0.5, 0.2, 0.08)
# Forces are a few products of exact binary fractions [N].
FORCE_TOL_N = 1e-12
# Wrenches from the impedance law are sums of a handful of products [N, Nm].
WRENCH_TOL = 1e-9
# Task-space leak of the nullspace torque [N, Nm]. The regularisation eps = 1e-8
# in (J J^T + eps I) lets through about eps / sigma_min(J)^2 of the posture
# wrench: ~1e-5 for the seeded J (sigma_min ~ 0.23, posture wrench ~ 40); an
# unprojected or wrongly projected posture torque leaks O(10).
NULLSPACE_LEAK_TOL = 1e-4
# sin(a) against the skew part of products of 3x3 rotations: round-off [-].
ORIENTATION_TOL = 1e-12

NOMINAL: dict[str, Any] = {
    "arm": "left",
    "commander": "test",
    "mp_id": 7,
    "mp_name": "approach",
    "frame_pos_m": FRAME_POS_M,
    "frame_quat_wxyz": YAW_M90_QUAT,
    "target_pos_m": (0.0, -0.02, 0.01),
}


def command(**change: Any) -> MPCommand:
    return mp_command(**{**NOMINAL, **change})


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q @ np.diag(np.sign(np.diag(r)))
    return q if np.linalg.det(q) > 0 else -q


# --------------------------------------------------------------------------- check_command


def test_a_nominal_command_passes() -> None:
    assert check_command(command(), BASE_POS_M) == []


# Each entry breaks one limit and nothing else.
BROKEN_ALONE: dict[str, tuple[dict[str, Any], str]] = {
    "stiffness above the maximum": (
        {"stiffness_n_m": (2000.0, 1.01 * MAX_STIFFNESS_N_M, 2000.0)},
        "stiffness_n_m",
    ),
    "negative stiffness": ({"stiffness_n_m": (2000.0, 2000.0, -1.0)}, "stiffness_n_m"),
    "rot stiffness above the maximum": (
        {"rot_stiffness_nm_rad": (100.0, 100.0, 1.01 * MAX_ROT_STIFFNESS_NM_RAD)},
        "rot_stiffness_nm_rad",
    ),
    "damping ratio above the maximum": (
        {"damping_ratio": 1.01 * MAX_DAMPING_RATIO},
        "damping_ratio",
    ),
    "negative damping ratio": ({"damping_ratio": -0.1}, "damping_ratio"),
    # every component below the limit, the norm above it
    "speed above the maximum": (
        {"velocity_m_s": (0.8 * MAX_SPEED_M_S, 0.8 * MAX_SPEED_M_S, 0.0)},
        "velocity_m_s",
    ),
    "constant force above the maximum": (
        {"force_n": (0.0, 0.0, 1.01 * MAX_FORCE_N)},
        "force_n",
    ),
    "constant plus profile peak on the same axis above the maximum": (
        {
            "force_n": (0.0, 0.6 * MAX_FORCE_N, 0.0),
            "profile": "linear",
            "profile_axis": 1,
            "profile_f_max_n": 0.6 * MAX_FORCE_N,
        },
        "force_n",
    ),
    "constant plus profile peak on another axis above the maximum": (
        {
            "force_n": (0.8 * MAX_FORCE_N, 0.0, 0.0),
            "profile": "exp",
            "profile_axis": 1,
            "profile_f_max_n": 0.8 * MAX_FORCE_N,
        },
        "force_n",
    ),
    "profile rise time below the minimum": (
        {"profile": "linear", "profile_f_max_n": 5.0, "profile_t_rise_s": MIN_RISE_TIME_S / 2},
        "profile_t_rise_s",
    ),
    "profile rise time above the maximum": (
        {"profile": "log", "profile_f_max_n": 5.0, "profile_t_rise_s": 2 * MAX_RISE_TIME_S},
        "profile_t_rise_s",
    ),
    "non-unit frame quaternion": ({"frame_quat_wxyz": (1.0, 0.0, 0.0, 0.1)}, "frame_quat_wxyz"),
    "non-unit target quaternion": (
        {"target_quat_wxyz": (0.0, 1.0, 0.1, 0.0)},
        "target_quat_wxyz",
    ),
    # object +y is world +x here: the target lands at (1.0, 0.2, 0.08), 1.01 m from
    # the base; read in world axes it would be (0.5, 0.7, 0.08), within reach.
    "target beyond the reach of the base": ({"target_pos_m": (0.0, 0.5, 0.0)}, "target_pos_m"),
}


@pytest.mark.parametrize(("change", "field"), BROKEN_ALONE.values(), ids=BROKEN_ALONE.keys())
def test_a_command_breaking_one_limit_is_refused_on_that_field(change: dict[str, Any], field: str) -> None:
    problems = check_command(command(**change), BASE_POS_M)
    assert [p.field for p in problems] == [field]
    assert problems[0].reason


AT_THE_LIMIT: dict[str, dict[str, Any]] = {
    "stiffness": {"stiffness_n_m": (MAX_STIFFNESS_N_M,) * 3},
    "rot stiffness": {"rot_stiffness_nm_rad": (MAX_ROT_STIFFNESS_NM_RAD,) * 3},
    "damping ratio": {"damping_ratio": MAX_DAMPING_RATIO},
    "speed": {"velocity_m_s": (MAX_SPEED_M_S, 0.0, 0.0)},
    "force": {"force_n": (0.0, MAX_FORCE_N / 2, 0.0), "profile_f_max_n": MAX_FORCE_N / 2},
    "shortest rise": {"profile": "linear", "profile_t_rise_s": MIN_RISE_TIME_S},
    "longest rise": {"profile": "linear", "profile_t_rise_s": MAX_RISE_TIME_S},
}


@pytest.mark.parametrize("change", AT_THE_LIMIT.values(), ids=AT_THE_LIMIT.keys())
def test_a_command_exactly_at_a_limit_passes(change: dict[str, Any]) -> None:
    assert check_command(command(**change), BASE_POS_M) == []


def test_the_reach_limit_is_measured_from_the_base() -> None:
    # Straight ahead of the base along world x, just inside and just outside.
    inside = command(
        frame_pos_m=tuple(BASE_POS_M),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        target_pos_m=(0.99 * PANDA_REACH_M, 0.0, 0.0),
    )
    outside = command(
        frame_pos_m=tuple(BASE_POS_M),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        target_pos_m=(1.01 * PANDA_REACH_M, 0.0, 0.0),
    )
    assert check_command(inside, BASE_POS_M) == []
    assert [p.field for p in check_command(outside, BASE_POS_M)] == ["target_pos_m"]


# --------------------------------------------------------------------------- ArmController


def controller() -> ArmController:
    ctl = ArmController(BASE_POS_M, Q_REST)
    ctl.hold(np.array([0.45, 0.2, 0.1]), np.eye(3))
    return ctl


def test_a_refused_command_keeps_the_previous_set_point() -> None:
    ctl = controller()
    good = command(mp_id=3, force_n=(0.0, 2.0, 0.0))
    assert ctl.accept(good, 1.0, np.eye(3)) == []
    assert ctl.mp_id == 3
    bad = command(mp_id=4, stiffness_n_m=(2 * MAX_STIFFNESS_N_M, 0.0, 0.0))
    problems = ctl.accept(bad, 2.0, np.eye(3))
    assert [p.field for p in problems] == ["stiffness_n_m"]
    assert ctl.mp_id == 3
    assert ctl.cmd is good
    np.testing.assert_array_equal(ctl.feedforward_obj(2.0), [0.0, 2.0, 0.0])


def test_a_refused_command_leaves_a_holding_arm_holding() -> None:
    ctl = controller()
    assert ctl.accept(command(mp_id=5, damping_ratio=-1.0), 1.0, np.eye(3))
    assert ctl.holding
    assert ctl.mp_id == 0


def test_prepare_refuses_what_accept_refuses_and_applies_nothing() -> None:
    bad = command(stiffness_n_m=(2 * MAX_STIFFNESS_N_M, 0.0, 0.0))
    ready, problems = prepare(bad, BASE_POS_M)
    assert ready is None
    assert problems == check_command(bad, BASE_POS_M)
    assert [p.field for p in problems] == ["stiffness_n_m"]


def test_a_prepared_set_point_switched_later_is_the_one_accept_applies_then() -> None:
    cmd = command(mp_id=6, force_n=(0.0, 2.0, 0.0), velocity_m_s=(0.0, 0.01, 0.0))
    ready, problems = prepare(cmd, BASE_POS_M)
    assert ready is not None and problems == []
    rot_now = rot_z(0.3)
    kin = kinematics(np.random.default_rng(SEED))
    accepted, switched = controller(), controller()
    assert accepted.accept(cmd, 2.0, rot_now) == []
    switched.switch(ready, 2.0, rot_now)
    assert switched.cmd is cmd and switched.mp_id == 6
    for t_s in (2.0, 2.001, 2.002):  # the velocity moves the target each tick
        np.testing.assert_array_equal(accepted.torques(t_s, 0.001, kin), switched.torques(t_s, 0.001, kin))


def test_a_prepared_set_point_is_read_only_and_can_be_switched_to_again() -> None:
    ready, _ = prepare(command(velocity_m_s=(0.0, 0.01, 0.0)), BASE_POS_M)
    assert ready is not None
    target = ready.setpoint.pos_m.copy()
    with pytest.raises(ValueError, match="read-only"):
        ready.setpoint.pos_m[0] = 1.0
    ctl = controller()
    kin = kinematics(np.random.default_rng(SEED))
    ctl.switch(ready, 1.0, np.eye(3))
    first = [ctl.torques(1.0 + k * 0.001, 0.001, kin) for k in range(3)]
    np.testing.assert_array_equal(ready.setpoint.pos_m, target)  # the moving target is the arm's own
    ctl.switch(ready, 1.0, np.eye(3))
    again = [ctl.torques(1.0 + k * 0.001, 0.001, kin) for k in range(3)]
    np.testing.assert_array_equal(np.array(first), np.array(again))


T0_S = 5.0
T_RISE_S = 2.0
PROFILE_F_MAX_N = 8.0
CONSTANT_FORCE_N = (1.0, 2.0, -3.0)


def pushing_controller() -> ArmController:
    ctl = controller()
    cmd = command(
        mp_id=9,
        force_n=CONSTANT_FORCE_N,
        profile="linear",
        profile_axis=1,
        profile_f_max_n=PROFILE_F_MAX_N,
        profile_t_rise_s=T_RISE_S,
    )
    assert ctl.accept(cmd, T0_S, np.eye(3)) == []
    return ctl


@pytest.mark.parametrize(
    ("t_s", "fraction"),
    [
        (T0_S - 1.0, 0.0),
        (T0_S, 0.0),
        (T0_S + T_RISE_S / 4, 0.25),
        (T0_S + T_RISE_S / 2, 0.5),
        (T0_S + T_RISE_S, 1.0),
        (T0_S + 10 * T_RISE_S, 1.0),
    ],
)
def test_the_feedforward_follows_the_profile_from_the_time_the_command_was_accepted(
    t_s: float, fraction: float
) -> None:
    expected = np.array(CONSTANT_FORCE_N)
    expected[1] += fraction * PROFILE_F_MAX_N
    got = pushing_controller().feedforward_obj(t_s)
    np.testing.assert_allclose(got, expected, rtol=0, atol=FORCE_TOL_N)


def kinematics(rng: np.random.Generator) -> ArmKinematics:
    jac = rng.normal(size=(6, 7))
    return ArmKinematics(
        q=Q_REST.copy(),
        dq=np.zeros(7),
        pos_m=np.array([0.45, 0.2, 0.1]),
        rot=np.eye(3),
        jac=jac,
        jac_pinv_t=np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), jac),
        twist=np.zeros(6),
        bias=rng.normal(size=7),
    )


def test_the_applied_feedforward_is_the_profile_force_rotated_into_the_world() -> None:
    ctl = pushing_controller()
    ctl.torques(T0_S + T_RISE_S / 2, 0.001, kinematics(np.random.default_rng(SEED)))
    frame_rot = rot_z(-math.pi / 2)
    expected = frame_rot @ ctl.feedforward_obj(T0_S + T_RISE_S / 2)
    np.testing.assert_allclose(ctl.ff_wrench_world[:3], expected, rtol=0, atol=WRENCH_TOL)
    np.testing.assert_array_equal(ctl.ff_wrench_world[3:], np.zeros(3))


def test_hold_zeroes_the_feedforward() -> None:
    ctl = pushing_controller()
    kin = kinematics(np.random.default_rng(SEED))
    ctl.torques(T0_S + T_RISE_S, 0.001, kin)
    assert np.any(ctl.ff_wrench_world)
    ctl.hold(kin.pos_m, kin.rot)
    assert ctl.holding
    assert ctl.mp_id == 0
    np.testing.assert_array_equal(ctl.feedforward_obj(T0_S + T_RISE_S), np.zeros(3))
    np.testing.assert_array_equal(ctl.ff_wrench_world, np.zeros(6))
    ctl.torques(T0_S + 2 * T_RISE_S, 0.001, kin)
    np.testing.assert_array_equal(ctl.ff_wrench_world, np.zeros(6))


# --------------------------------------------------------------------------- impedance law


def test_the_orientation_error_of_a_rotation_with_itself_is_zero() -> None:
    rot = random_rotation(np.random.default_rng(SEED))
    np.testing.assert_allclose(orientation_error(rot, rot), np.zeros(3), rtol=0, atol=ORIENTATION_TOL)


@pytest.mark.parametrize("angle", [1e-3, 0.05, -0.05, 0.3])
def test_the_orientation_error_turns_the_current_orientation_towards_the_target(
    angle: float,
) -> None:
    current = random_rotation(np.random.default_rng(SEED))
    target = rot_z(angle) @ current  # turn the current frame by +angle about world z
    np.testing.assert_allclose(
        orientation_error(current, target),
        [0.0, 0.0, math.sin(angle)],
        rtol=0,
        atol=ORIENTATION_TOL,
    )


def setpoint(frame_rot: np.ndarray, stiffness: tuple[float, float, float]) -> ImpedanceSetpoint:
    return ImpedanceSetpoint.make(
        np.array([0.5, 0.1, 0.2]),
        random_rotation(np.random.default_rng(SEED + 1)),
        frame_rot,
        np.array(stiffness),
        np.array([50.0, 60.0, 70.0]),
        1.0,
    )


def test_the_task_wrench_with_no_error_and_no_motion_is_the_feedforward_force() -> None:
    sp = setpoint(random_rotation(np.random.default_rng(SEED)), (1000.0, 2000.0, 3000.0))
    sp.force_world_n[:] = [1.5, -2.0, 4.0]
    wrench = task_wrench(sp, sp.pos_m.copy(), sp.rot.copy(), np.zeros(6))
    np.testing.assert_allclose(wrench, [1.5, -2.0, 4.0, 0.0, 0.0, 0.0], rtol=0, atol=WRENCH_TOL)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_a_position_error_along_an_object_axis_pulls_with_that_axis_stiffness(axis: int) -> None:
    stiffness = (1000.0, 2000.0, 3000.0)
    frame_rot = random_rotation(np.random.default_rng(SEED))
    sp = setpoint(frame_rot, stiffness)
    error_m = 0.004
    direction = frame_rot[:, axis]  # the object axis, in world coordinates
    pos = sp.pos_m - error_m * direction  # the target is error_m ahead along it
    wrench = task_wrench(sp, pos, sp.rot.copy(), np.zeros(6))
    np.testing.assert_allclose(wrench[:3], stiffness[axis] * error_m * direction, rtol=0, atol=WRENCH_TOL)
    np.testing.assert_allclose(wrench[3:], np.zeros(3), rtol=0, atol=WRENCH_TOL)


def test_joint_torques_at_rest_with_no_wrench_are_exactly_the_bias() -> None:
    kin = kinematics(np.random.default_rng(SEED))
    tau = joint_torques(kin.jac, kin.jac_pinv_t, np.zeros(6), Q_REST, np.zeros(7), Q_REST, kin.bias)
    np.testing.assert_array_equal(tau, kin.bias)


def test_the_nullspace_torque_produces_no_task_space_wrench() -> None:
    rng = np.random.default_rng(SEED)
    jac = rng.normal(size=(6, 7))
    assert np.linalg.matrix_rank(jac) == 6
    jac_pinv_t = np.linalg.solve(jac @ jac.T + 1e-8 * np.eye(6), jac)
    wrench = rng.normal(size=6)
    q, dq, bias = rng.normal(size=7), rng.normal(size=7), rng.normal(size=7)
    tau = joint_torques(jac, jac_pinv_t, wrench, q, dq, Q_REST, bias)
    tau_ns = tau - jac.T @ wrench - bias
    # The posture task really pulls, and unprojected it would leak far past the tolerance.
    tau_posture = NULLSPACE_STIFFNESS * (Q_REST - q) - 2.0 * math.sqrt(NULLSPACE_STIFFNESS) * dq
    assert np.linalg.norm(jac_pinv_t @ tau_posture) > 1e3 * NULLSPACE_LEAK_TOL
    assert np.linalg.norm(tau_ns) > 1.0  # [Nm]
    np.testing.assert_allclose(jac_pinv_t @ tau_ns, np.zeros(6), rtol=0, atol=NULLSPACE_LEAK_TOL)
