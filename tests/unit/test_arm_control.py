"""services.arm.control: the real-arm bridge's set-points and safety, on made-up robot states."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from common.errors import ConfigError
from common.setpoints import armed, mp_command
from common.wire.messages import SKILL_DETECTOR, ContactEvent, MPCommand
from services.arm.control import BasePose, BridgeCore, RobotSample, parse_base_pose, wrench_as_acceleration
from sim.safety import SafetyLimits

HAND_DOWN = np.diag([1.0, -1.0, -1.0])  # the hand pointing down, as mp_command's default orientation
HAND_M = np.array([0.5, 0.0, 0.4])
RNG_SEED = 7


def _jacobian_and_mass(seed: int = RNG_SEED) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    jac = rng.normal(size=(6, 7))
    a = rng.normal(size=(7, 7))
    return jac, a @ a.T + 7.0 * np.eye(7)  # a symmetric positive definite inertia


def sample(time_ms: int, pos: np.ndarray = HAND_M, f_ext: np.ndarray | None = None) -> RobotSample:
    pose = np.eye(4)
    pose[:3, :3] = HAND_DOWN
    pose[:3, 3] = pos
    jac, mass = _jacobian_and_mass()
    return RobotSample(
        time_ms=time_ms,
        q=np.zeros(7),
        dq=np.zeros(7),
        tau_J=np.zeros(7),
        O_T_EE=pose,
        O_F_ext_hat_K=np.zeros(6) if f_ext is None else f_ext,
        control_command_success_rate=1.0,
        jacobian=jac,
        mass=mass,
    )


def command(mp_id: int, target: np.ndarray, commander: str = "c", **kw: object) -> MPCommand:
    return mp_command(
        arm="left",
        commander=commander,
        mp_id=mp_id,
        mp_name="step",
        frame_pos_m=(0.0, 0.0, 0.0),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        target_pos_m=tuple(target),
        **kw,  # type: ignore[arg-type]
    )


def core(**limits: float) -> BridgeCore:
    c = BridgeCore("left", SafetyLimits(**limits), BasePose(), epoch=5)
    c.commander_token("c", True)
    return c


def test_a_robot_state_becomes_an_arm_state_with_libfrankas_fields_and_the_robots_clock() -> None:
    c = core()
    f_ext = np.array([1.0, -2.0, 3.0, 0.1, 0.2, 0.3])
    state, ref, reports = c.tick(sample(1234, f_ext=f_ext), wall_s=0.0)
    assert state is not None and ref is not None and reports == []
    assert (state.seq, state.stamp_ns, state.epoch, state.arm, state.mp_id) == (
        1234,
        1_234_000_000,
        5,
        "left",
        0,
    )
    np.testing.assert_allclose(state.O_F_ext_hat_K, f_ext)
    np.testing.assert_allclose(state.O_T_EE.reshape(4, 4, order="F")[:3, 3], HAND_M)
    # No command yet: the hand is held where it is, stiff.
    np.testing.assert_allclose(ref.target[:3, 3], HAND_M)
    assert ref.gains_changed and not ref.wrench_ff.any()


def test_a_command_moves_the_reference_and_its_gains_are_sent_once() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    goal = HAND_M + np.array([0.0, 0.03, 0.0])
    c.command(command(3, goal, stiffness_n_m=(1000.0, 2000.0, 3000.0)))
    state, ref, _ = c.tick(sample(2), wall_s=0.0)
    assert ref is not None and state is not None
    np.testing.assert_allclose(ref.target[:3, 3], goal)
    np.testing.assert_allclose(np.diag(ref.stiffness)[:3], [1000.0, 2000.0, 3000.0])
    assert ref.gains_changed and state.mp_id == 3
    _, ref2, _ = c.tick(sample(3), wall_s=0.0)
    assert ref2 is not None and not ref2.gains_changed


def test_a_bad_command_is_refused_and_the_hold_stays() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    c.command(command(4, HAND_M, stiffness_n_m=(1e6, 0.0, 0.0)))
    state, ref, reports = c.tick(sample(2), wall_s=0.0)
    assert [r.code for r in reports] == ["command_rejected"] and reports[0].field == "stiffness_n_m"
    assert state is not None and state.mp_id == 0


def test_a_target_that_jumps_more_than_the_limit_holds_the_arm() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    c.command(command(4, HAND_M + np.array([0.2, 0.0, 0.0])))
    state, ref, reports = c.tick(sample(2), wall_s=0.0)
    assert [r.code for r in reports] == ["target_jump"]
    assert state is not None and state.mp_id == 0 and ref is not None
    np.testing.assert_allclose(ref.target[:3, 3], HAND_M)


def test_the_feed_forward_force_goes_to_the_robot_as_the_acceleration_lambda_inverse_f() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    c.command(command(5, HAND_M, force_n=(0.0, 0.0, 4.0)))
    state, ref, _ = c.tick(sample(2), wall_s=0.0)
    assert ref is not None and state is not None
    np.testing.assert_allclose(ref.wrench_ff, [0.0, 0.0, 4.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(state.O_F_ff_K, [0.0, 0.0, 4.0, 0.0, 0.0, 0.0])
    jac, mass = _jacobian_and_mass()
    lam = np.linalg.inv(jac @ np.linalg.inv(mass) @ jac.T)  # the slow, obvious reference
    np.testing.assert_allclose(lam @ ref.acceleration, ref.wrench_ff, atol=1e-9)


def test_wrench_as_acceleration_inverts_the_apparent_inertia() -> None:
    jac, mass = _jacobian_and_mass(3)
    w = np.array([1.0, -2.0, 0.5, 0.1, 0.0, -0.3])
    lam = np.linalg.inv(jac @ np.linalg.inv(mass) @ jac.T)
    np.testing.assert_allclose(lam @ wrench_as_acceleration(jac, mass, w), w, atol=1e-9)


def test_a_pushing_set_point_expires_when_its_commander_stops_renewing() -> None:
    c = core(setpoint_validity_s=0.3)
    c.tick(sample(1000), wall_s=0.0)
    c.command(command(6, HAND_M, force_n=(0.0, 2.0, 0.0)))
    c.tick(sample(1001), wall_s=0.0)
    for t in range(1002, 1300):
        _, _, reports = c.tick(sample(t), wall_s=0.0)
        assert reports == []
    c.renewed("c")
    codes = []
    for t in range(1300, 1700):
        state, _, reports = c.tick(sample(t), wall_s=0.0)
        codes += [r.code for r in reports]
    assert codes == ["setpoint_expired"]
    assert state is not None and state.mp_id == 0


def test_the_force_limit_holds_the_arm_from_o_f_ext_hat_k() -> None:
    c = core(external_force_n=30.0, sustain_s=0.005)
    c.tick(sample(1), wall_s=0.0)
    c.command(command(7, HAND_M + np.array([0.0, 0.0, 0.01])))
    c.tick(sample(2), wall_s=0.0)
    push = np.array([0.0, 40.0, 0.0, 0.0, 0.0, 0.0])
    codes = []
    for t in range(3, 12):
        _, _, reports = c.tick(sample(t, f_ext=push), wall_s=0.0)
        codes += [r.code for r in reports]
    assert codes == ["force_limit"]


def test_an_armed_set_point_fires_on_its_event_and_not_on_another() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    c.command(command(8, HAND_M))
    c.command(armed(command(9, HAND_M + np.array([0.0, 0.0, 0.01])), SKILL_DETECTOR, 2, (0, 1)))
    c.tick(sample(2), wall_s=0.0)

    def event(attempt: int) -> ContactEvent:
        return ContactEvent.from_arrays(
            stamp_ns=2_000_000,
            seq=1,
            mp_id=8,
            attempt=attempt,
            fixture="P4",
            detector=SKILL_DETECTOR,
            state=1,
            zeta=np.array([0.0, 1.0]),
            zeta_t_s=np.array([0.0, 0.001]),
            wall_ns=0,
        )

    c.event(event(1))
    state, _, reports = c.tick(sample(3), wall_s=0.0)
    assert reports == [] and state is not None and state.mp_id == 8
    c.event(event(2))
    state, _, reports = c.tick(sample(4), wall_s=0.0)
    assert [(r.code, r.mp_id) for r in reports] == [("reflex", 9)] and state is not None and state.mp_id == 9


def test_the_arm_holds_when_its_commanders_token_goes_or_never_comes() -> None:
    c = core()
    c.tick(sample(1), wall_s=0.0)
    c.command(command(10, HAND_M))
    c.tick(sample(2), wall_s=0.0)
    c.commander_token("c", False)
    _, _, reports = c.tick(sample(3), wall_s=0.0)
    assert [r.code for r in reports] == ["commander_lost"]
    c.command(command(11, HAND_M, commander="ghost"))
    _, _, reports = c.tick(sample(4), wall_s=0.0)
    assert reports == []
    _, _, reports = c.tick(sample(5), wall_s=0.6)
    assert [r.code for r in reports] == ["commander_not_alive"]


def test_a_non_finite_robot_state_is_skipped_and_counted() -> None:
    c = core()
    bad = sample(1)._replace(q=np.full(7, math.nan))
    assert c.tick(bad, wall_s=0.0) == (None, None, [])
    assert c.counts.bad_samples == 1
    state, ref, _ = c.tick(sample(2), wall_s=0.0)
    assert state is not None and ref is not None


def test_a_base_pose_maps_commands_into_the_robots_frame_and_states_out_of_it() -> None:
    base = BasePose((1.0, 2.0, 0.5), math.radians(90.0))
    c = BridgeCore("left", SafetyLimits(), base, epoch=1)
    c.commander_token("c", True)
    state, ref, _ = c.tick(sample(1), wall_s=0.0)
    assert state is not None and ref is not None
    # A hand at base (0.5, 0, 0.4) is at world (1, 2.5, 0.9) with the base turned a quarter.
    np.testing.assert_allclose(state.O_T_EE[12:15], [1.0, 2.5, 0.9], atol=1e-12)
    c.command(command(12, np.array([1.0, 2.5, 0.92])))
    _, ref, _ = c.tick(sample(2), wall_s=0.0)
    assert ref is not None
    np.testing.assert_allclose(ref.target[:3, 3], [0.5, 0.0, 0.42], atol=1e-12)


def test_a_base_pose_is_parsed_from_the_command_line_or_refused() -> None:
    assert parse_base_pose("0.1,0.2,0.3") == BasePose((0.1, 0.2, 0.3), 0.0)
    assert parse_base_pose("0,0,0,90").yaw_rad == pytest.approx(math.pi / 2)
    for bad in ("1,2", "a,b,c", "0,0,nan", "100,0,0"):
        with pytest.raises(ConfigError):
            parse_base_pose(bad)


def test_the_arm_control_loads_neither_the_bus_nor_the_robot_binding() -> None:
    code = (
        "import sys, services.arm.control; "
        "print(','.join(m for m in ('zenoh', 'franky') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"services.arm.control pulls in {out.stdout.strip()}"


def test_an_armed_reflex_holds_the_arm_when_the_estimators_indicators_stop() -> None:
    c = core(estimator_silence_s=0.02)
    c.tick(sample(1000), wall_s=0.0)
    c.command(command(13, HAND_M))
    c.command(armed(command(14, HAND_M), SKILL_DETECTOR, 1, (0, 1)))
    codes = []
    for t in range(1001, 1015):
        c.indicators(t * 1_000_000)  # the estimator keeps up
        _, _, reports = c.tick(sample(t), wall_s=0.0)
        codes += [r.code for r in reports]
    assert codes == []
    for t in range(1015, 1060):  # then goes quiet
        _, _, reports = c.tick(sample(t), wall_s=0.0)
        codes += [r.code for r in reports]
    assert codes == ["estimator_lost"]
