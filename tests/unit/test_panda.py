"""Tests of sim/panda.py: the arm model (sim.panda_spec) against the published kinematics and dynamics."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim import panda, panda_spec

SEED = 20190
N_RANDOM_CONFIGS = 20
# The model carries the DH numbers at full double precision, so poses agree to
# round-off [m] (and dimensionless for rotation matrix entries).
POSE_TOL = 1e-9
# Gravity torques from MuJoCo against the hand-rolled reference [Nm].
GRAVITY_TOL_NM = 1e-9
# How far a gravity-compensated arm may drift in 1 s [rad].
HOLD_TOL_RAD = 1e-3
HOLD_DURATION_S = 1.0
# Franka's datasheet gives the arm "approx. 18 kg"; links 1..7 plus the hand must land
# near it [kg].
ARM_MASS_RANGE_KG = (15.0, 20.0)

LEFT = panda.PandaArm(prefix="left_", base_pos=(0.1, -0.35, 0.02), base_yaw_rad=0.3)
RIGHT = panda.PandaArm(prefix="right_", base_pos=(0.1, 0.35, 0.02), base_yaw_rad=-2.5)


def _compile(arms: list[panda.PandaArm]) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = panda_spec.standalone_spec(arms).compile()
    return model, mujoco.MjData(model)


def _pose(xpos: np.ndarray, xmat: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(xmat).reshape(3, 3)
    pose[:3, 3] = xpos
    return pose


def _body_pose(data: mujoco.MjData, name: str) -> np.ndarray:
    body = data.body(name)
    return _pose(body.xpos, body.xmat)


def _site_pose(data: mujoco.MjData, name: str) -> np.ndarray:
    site = data.site(name)
    return _pose(site.xpos, site.xmat)


def _in_base(data: mujoco.MjData, arm: panda.PandaArm, world_pose: np.ndarray) -> np.ndarray:
    return np.linalg.inv(_body_pose(data, arm.base_body)) @ world_pose


def _set_q(model: mujoco.MjModel, data: mujoco.MjData, arm: panda.PandaArm, q) -> None:
    for name, value in zip(arm.joint_names, q, strict=True):
        data.qpos[model.joint(name).qposadr[0]] = value


def _dof(model: mujoco.MjModel, joint: str) -> int:
    return int(model.joint(joint).dofadr[0])


def _random_qs(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(panda.Q_MIN_RAD, panda.Q_MAX_RAD, size=(N_RANDOM_CONFIGS, panda.N_JOINTS))


def _reference_gravity_torques(q: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Joint torques holding the arm still, from the published table alone, (7,) [Nm].

    Slow and plain: each joint carries the gravity moment of every mass outboard of it,
    tau_j = sum_b z_j . ((c_b - o_j) x (-m_b g)).
    """
    frames = panda.link_frames(q)
    flange = frames[panda.N_JOINTS]
    masses = [(link.mass_kg, frames[i] @ (*link.com_m, 1.0)) for i, link in enumerate(panda.GAZ_2019_LINKS)]
    masses.append((panda.HAND_MASS_KG, flange @ (*panda.HAND_COM_FLANGE_M, 1.0)))
    masses.append((panda.GRASP_MASS_KG, panda.ee_fk(q)[:, 3]))
    tau = np.zeros(panda.N_JOINTS)
    for j in range(panda.N_JOINTS):
        origin, axis = frames[j][:3, 3], frames[j][:3, 2]
        for b, (mass, com) in enumerate(masses):
            if b >= j:  # bodies j.. (0-based links j+1..7), then hand and grasp
                tau[j] += axis @ np.cross(com[:3] - origin, -mass * gravity)
    return tau


def test_model_compiles_and_every_arm_element_is_named_with_its_prefix() -> None:
    model, _ = _compile([LEFT])
    for objtype, count in (
        (mujoco.mjtObj.mjOBJ_BODY, model.nbody),
        (mujoco.mjtObj.mjOBJ_JOINT, model.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, model.ngeom),
        (mujoco.mjtObj.mjOBJ_SITE, model.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu),
    ):
        for i in range(count):
            name = mujoco.mj_id2name(model, objtype, i)
            if objtype == mujoco.mjtObj.mjOBJ_BODY and i == 0:
                continue  # the world body
            assert name, f"unnamed {objtype.name} {i}"
            assert name.startswith("left_") or name == "floor", name
    for name in (*LEFT.link_bodies, LEFT.base_body, LEFT.hand_body, LEFT.grasp_body):
        model.body(name)
    model.site(LEFT.tcp_site)
    model.site(LEFT.flange_site)


def test_tcp_site_matches_ee_fk_at_random_configurations() -> None:
    model, data = _compile([LEFT])
    for q in _random_qs(np.random.default_rng(SEED)):
        _set_q(model, data, LEFT, q)
        mujoco.mj_kinematics(model, data)
        tcp = _in_base(data, LEFT, _site_pose(data, LEFT.tcp_site))
        np.testing.assert_allclose(tcp, panda.ee_fk(q), rtol=0, atol=POSE_TOL)


def test_flange_of_link7_and_flange_site_match_dh_fk_at_random_configurations() -> None:
    model, data = _compile([LEFT])
    link7_to_flange = np.eye(4)
    link7_to_flange[2, 3] = panda.FLANGE_D_M
    for q in _random_qs(np.random.default_rng(SEED + 1)):
        _set_q(model, data, LEFT, q)
        mujoco.mj_kinematics(model, data)
        link7 = _in_base(data, LEFT, _body_pose(data, LEFT.link_bodies[-1]))
        np.testing.assert_allclose(link7 @ link7_to_flange, panda.dh_fk(q), rtol=0, atol=POSE_TOL)
        flange = _in_base(data, LEFT, _site_pose(data, LEFT.flange_site))
        np.testing.assert_allclose(flange, panda.dh_fk(q), rtol=0, atol=POSE_TOL)


def test_every_link_body_sits_at_its_dh_frame() -> None:
    model, data = _compile([LEFT])
    for q in _random_qs(np.random.default_rng(SEED + 2)):
        _set_q(model, data, LEFT, q)
        mujoco.mj_kinematics(model, data)
        frames = panda.link_frames(q)
        for i, name in enumerate(LEFT.link_bodies):
            body = _in_base(data, LEFT, _body_pose(data, name))
            np.testing.assert_allclose(body, frames[i], rtol=0, atol=POSE_TOL, err_msg=name)


def test_dh_fk_at_zero_is_the_closed_form_pose() -> None:
    # At q = 0 the Panda stands straight up with the flange pointing down:
    # x = a4 + a5 + a7, z = d1 + d3 + d5 - d_flange, R = diag(1, -1, -1).
    expected = np.diag([1.0, -1.0, -1.0, 1.0])
    expected[:3, 3] = (0.0825 - 0.0825 + 0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107)
    np.testing.assert_allclose(panda.dh_fk(np.zeros(7)), expected, rtol=0, atol=1e-12)
    expected_ee = expected.copy()
    expected_ee[:3, :3] = expected[:3, :3] @ np.array(
        [[math.sqrt(0.5), math.sqrt(0.5), 0.0], [-math.sqrt(0.5), math.sqrt(0.5), 0.0], [0, 0, 1]]
    )
    expected_ee[2, 3] -= 0.1034
    np.testing.assert_allclose(panda.ee_fk(np.zeros(7)), expected_ee, rtol=0, atol=1e-12)


def test_dh_fk_rejects_a_q_of_the_wrong_shape() -> None:
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        panda.dh_fk(np.zeros(6))


def test_joint_ranges_equal_the_published_limits() -> None:
    model, _ = _compile([LEFT])
    for i, name in enumerate(LEFT.joint_names):
        joint = model.joint(name)
        assert joint.limited[0] == 1, name
        assert joint.range[0] == panda.Q_MIN_RAD[i], name
        assert joint.range[1] == panda.Q_MAX_RAD[i], name
    assert panda.Q_MIN_RAD == (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
    assert panda.Q_MAX_RAD == (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)


def test_link_masses_centres_and_inertias_equal_the_identified_ones() -> None:
    model, _ = _compile([LEFT])
    published_masses = (4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522)
    for name, link, mass in zip(LEFT.link_bodies, panda.GAZ_2019_LINKS, published_masses, strict=True):
        body = model.body(name)
        assert body.mass[0] == pytest.approx(mass, abs=1e-12), name
        # MuJoCo stores the inertia in its principal frame: compare the full tensor.
        flat = np.zeros(9)
        mujoco.mju_quat2Mat(flat, body.iquat)
        rot = flat.reshape(3, 3)
        inertia = rot @ np.diag(body.inertia) @ rot.T
        np.testing.assert_allclose(inertia, link.inertia_matrix(), rtol=0, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(body.ipos, link.com_m, rtol=0, atol=1e-12, err_msg=name)
    assert model.body(LEFT.hand_body).mass[0] == pytest.approx(0.73, abs=1e-12)


def test_total_arm_mass_is_near_the_datasheet_figure() -> None:
    model, _ = _compile([LEFT])
    moving = (*LEFT.link_bodies, LEFT.hand_body, LEFT.grasp_body)
    total = sum(float(model.body(name).mass[0]) for name in moving)
    assert ARM_MASS_RANGE_KG[0] < total < ARM_MASS_RANGE_KG[1], total


def test_gravity_torques_equal_a_reference_built_from_the_published_table() -> None:
    model, data = _compile([LEFT])
    for q in _random_qs(np.random.default_rng(SEED + 3)):
        _set_q(model, data, LEFT, q)
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        bias = np.array([data.qfrc_bias[_dof(model, j)] for j in LEFT.joint_names])
        np.testing.assert_allclose(
            bias, _reference_gravity_torques(q, model.opt.gravity), rtol=0, atol=GRAVITY_TOL_NM
        )


def test_gravity_compensated_arm_holds_the_ready_pose_for_one_second() -> None:
    model, data = _compile([LEFT])
    dofs = [_dof(model, j) for j in LEFT.joint_names]
    # Without joint friction nothing but the compensation holds the arm up.
    model.dof_frictionloss[dofs] = 0.0
    _set_q(model, data, LEFT, panda.Q_READY)
    mujoco.mj_forward(model, data)
    actuators = [model.actuator(name).id for name in LEFT.actuator_names]
    worst = 0.0
    for _ in range(round(HOLD_DURATION_S / model.opt.timestep)):
        data.ctrl[actuators] = data.qfrc_bias[dofs]
        mujoco.mj_step(model, data)
        q = np.array([data.qpos[model.joint(j).qposadr[0]] for j in LEFT.joint_names])
        assert np.all(np.isfinite(q))
        worst = max(worst, float(np.max(np.abs(q - panda.Q_READY))))
    assert worst < HOLD_TOL_RAD
    # It must also have needed the torque: the uncompensated arm falls.
    mujoco.mj_resetData(model, data)
    _set_q(model, data, LEFT, panda.Q_READY)
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert abs(data.qpos[model.joint(LEFT.joint_names[3]).qposadr[0]] - panda.Q_READY[3]) > 1e-3


def test_actuators_are_torque_motors_limited_to_tau_max() -> None:
    model, _ = _compile([LEFT])
    for name, joint, tau in zip(LEFT.actuator_names, LEFT.joint_names, panda.TAU_MAX_NM, strict=True):
        act = model.actuator(name)
        assert act.trnid[0] == model.joint(joint).id, name
        assert act.gear[0] == 1.0
        assert act.ctrllimited[0] == 1
        np.testing.assert_array_equal(act.ctrlrange, (-tau, tau))
        assert act.biastype[0] == mujoco.mjtBias.mjBIAS_NONE
    assert panda.TAU_MAX_NM == (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)


def test_robot_geoms_collide_with_the_environment_and_not_with_robots() -> None:
    model, _ = _compile([LEFT])
    for i in range(model.ngeom):
        geom = model.geom(i)
        if geom.name == "floor":
            continue
        assert geom.type[0] != mujoco.mjtGeom.mjGEOM_MESH, geom.name
        assert (geom.contype[0], geom.conaffinity[0]) == (2, 1), geom.name
    for finger in ("left_finger_left", "left_finger_right", "left_hand_capsule"):
        model.geom(finger)


def test_two_overlapping_arms_make_no_contacts_with_each_other() -> None:
    twin = panda.PandaArm(prefix="twin_", base_pos=LEFT.base_pos, base_yaw_rad=LEFT.base_yaw_rad)
    model, data = _compile([LEFT, twin])
    mujoco.mj_resetDataKeyframe(model, data, model.key("ready").id)
    mujoco.mj_forward(model, data)
    floor = model.geom("floor").id
    for contact in data.contact[: data.ncon]:
        assert floor in (contact.geom1, contact.geom2)


def test_two_arms_with_different_prefixes_and_bases_compile_without_name_clashes() -> None:
    model, data = _compile([LEFT, RIGHT])
    assert model.nu == 2 * panda.N_JOINTS
    mujoco.mj_resetDataKeyframe(model, data, model.key("ready").id)
    mujoco.mj_kinematics(model, data)
    for arm in (LEFT, RIGHT):
        tcp = _in_base(data, arm, _site_pose(data, arm.tcp_site))
        np.testing.assert_allclose(tcp, panda.ee_fk(panda.Q_READY), rtol=0, atol=POSE_TOL)
        base = data.body(arm.base_body)
        np.testing.assert_allclose(base.xpos, arm.base_pos, rtol=0, atol=1e-12)
    assert not np.allclose(data.site(LEFT.tcp_site).xpos, data.site(RIGHT.tcp_site).xpos)


def test_arms_sharing_a_prefix_are_rejected() -> None:
    with pytest.raises(ValueError, match="pairwise different"):
        panda.check_arms([LEFT, panda.PandaArm(prefix="left_")])


def test_a_model_without_arms_is_rejected_before_it_is_built() -> None:
    with pytest.raises(ValueError, match="at least one"):
        panda_spec.standalone_spec([])


@pytest.mark.parametrize("prefix", ["left arm", 'a"b', "<x>"])
def test_a_prefix_that_would_break_the_xml_is_rejected(prefix: str) -> None:
    with pytest.raises(ValueError, match="prefix"):
        panda.PandaArm(prefix=prefix)


def test_a_base_position_that_is_not_three_finite_numbers_is_rejected() -> None:
    with pytest.raises(ValueError, match="base_pos"):
        panda.PandaArm(prefix="left_", base_pos=(0.0, math.nan, 0.0))
