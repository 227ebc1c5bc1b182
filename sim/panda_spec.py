"""The Panda of ``sim.panda`` built with ``mujoco.MjSpec``, MuJoCo's model-editing API.

The product's one builder of the arm (``sim.panda`` stays free of mujoco: the view
imports it). Every body gets an explicit inertial, the identified one; a host spec with
``compiler.inertiafromgeom`` on would replace it with the capsules'. The MJCF text
of tests/mjcf_text.py writes the same arm independently, and tests/unit/test_mjspec.py
holds the two compiled models equal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from sim.panda import _HAND_RGBA, _LINK_RGBA, PandaArm, check_arms, hand_inertial_in_hand_frame
from sim.panda_data import (
    ARMATURE_KGM2,
    BASE_INERTIAL,
    DAMPING_NMS_RAD,
    DH_A_M,
    DH_ALPHA_RAD,
    DH_D_M,
    FINGER_BASE_M,
    FINGER_GAP_M,
    FINGER_HALF_SIZE_M,
    FINGER_LENGTH_M,
    FLANGE_D_M,
    FRICTIONLOSS_NM,
    GAZ_2019_LINKS,
    GRASP_INERTIA_KGM2,
    GRASP_MASS_KG,
    HAND_CAPSULE,
    HAND_MASS_KG,
    HAND_YAW_RAD,
    LINK_CAPSULES,
    N_JOINTS,
    Q_MAX_RAD,
    Q_MIN_RAD,
    ROBOT_CONAFFINITY,
    ROBOT_CONTYPE,
    TAU_MAX_NM,
    TCP_OFFSET_M,
    _Segment,
)


def _set_inertial(
    body: mujoco.MjsBody, com: Sequence[float] | np.ndarray, mass: float, inertia: np.ndarray
) -> None:
    body.explicitinertial = True
    body.ipos = [float(c) for c in com]
    body.mass = float(mass)
    body.fullinertia = [
        float(inertia[0, 0]), float(inertia[1, 1]), float(inertia[2, 2]),
        float(inertia[0, 1]), float(inertia[0, 2]), float(inertia[1, 2]),
    ]  # fmt: skip


def _quat_x_vec(angle_rad: float) -> list[float]:
    return [math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0]


def _quat_z_vec(angle_rad: float) -> list[float]:
    return [math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)]


def _add_capsule(body: mujoco.MjsBody, name: str, seg: _Segment, radius: float, rgba: list[float]) -> None:
    g = body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[*seg[0], *seg[1]],
        contype=ROBOT_CONTYPE,
        conaffinity=ROBOT_CONAFFINITY,
        rgba=rgba,
    )
    g.size[0] = radius


def add_arm(parent: mujoco.MjsBody, arm: PandaArm) -> mujoco.MjsBody:
    """``arm`` as a child body subtree of ``parent``: links 0..7, the hand, its sites; returns its base."""
    p = arm.prefix
    link_rgba = [float(v) for v in _LINK_RGBA.split()]
    hand_rgba = [float(v) for v in _HAND_RGBA.split()]
    body = parent.add_body(name=f"{p}link0", pos=list(arm.base_pos), quat=_quat_z_vec(arm.base_yaw_rad))
    base = body
    _set_inertial(body, BASE_INERTIAL.com_m, BASE_INERTIAL.mass_kg, BASE_INERTIAL.inertia_matrix())
    for k, (seg, radius) in enumerate(LINK_CAPSULES[0]):
        _add_capsule(body, f"{p}link0_capsule{k}", seg, radius, link_rgba)
    for i in range(N_JOINTS):
        n = i + 1
        alpha, a, d = DH_ALPHA_RAD[i], DH_A_M[i], DH_D_M[i]
        link = GAZ_2019_LINKS[i]
        body = body.add_body(
            name=f"{p}link{n}", pos=[a, -d * math.sin(alpha), d * math.cos(alpha)], quat=_quat_x_vec(alpha)
        )
        _set_inertial(body, link.com_m, link.mass_kg, link.inertia_matrix())
        joint = body.add_joint(
            name=f"{p}joint{n}",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            range=[Q_MIN_RAD[i], Q_MAX_RAD[i]],
            frictionloss=FRICTIONLOSS_NM[i],
            armature=ARMATURE_KGM2[i],
        )
        joint.damping[0] = DAMPING_NMS_RAD
        for k, (seg, radius) in enumerate(LINK_CAPSULES[n]):
            _add_capsule(body, f"{p}link{n}_capsule{k}", seg, radius, link_rgba)
    hand_com, hand_inertia = hand_inertial_in_hand_frame()
    (h_from, h_to), h_radius = HAND_CAPSULE
    finger_y = FINGER_GAP_M / 2 + FINGER_HALF_SIZE_M[1]
    finger_z = FINGER_BASE_M + FINGER_LENGTH_M / 2
    hand = body.add_body(name=f"{p}hand", pos=[0.0, 0.0, FLANGE_D_M], quat=_quat_z_vec(HAND_YAW_RAD))
    _set_inertial(hand, hand_com, HAND_MASS_KG, hand_inertia)
    flange = hand.add_site(name=f"{p}flange", pos=[0.0, 0.0, 0.0], quat=_quat_z_vec(-HAND_YAW_RAD))
    flange.size[0] = 0.005
    _add_capsule(hand, f"{p}hand_capsule", (h_from, h_to), h_radius, hand_rgba)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        hand.add_geom(
            name=f"{p}finger_{side}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[0.0, sign * finger_y, finger_z],
            size=list(FINGER_HALF_SIZE_M),
            contype=ROBOT_CONTYPE,
            conaffinity=ROBOT_CONAFFINITY,
            rgba=hand_rgba,
        )
    tcp = hand.add_site(name=f"{p}tcp", pos=[0.0, 0.0, TCP_OFFSET_M])
    tcp.size[0] = 0.004
    grasp = hand.add_body(name=f"{p}grasp", pos=[0.0, 0.0, TCP_OFFSET_M])
    _set_inertial(grasp, (0.0, 0.0, 0.0), GRASP_MASS_KG, np.eye(3) * GRASP_INERTIA_KGM2)
    return base


def add_actuators(spec: mujoco.MjSpec, arm: PandaArm) -> None:
    """One torque motor per joint of ``arm`` (gear 1, ctrl in [Nm]), added to ``spec``."""
    for act, joint, tau in zip(arm.actuator_names, arm.joint_names, TAU_MAX_NM, strict=True):
        a = spec.add_actuator(
            name=act,
            target=joint,
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
            ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            ctrlrange=[-tau, tau],
        )
        a.set_to_motor()
        a.gear[0] = 1.0


def standalone_spec(arms: Sequence[PandaArm]) -> mujoco.MjSpec:
    """A complete model as an uncompiled spec: floor, the arms, their motors, a "ready" keyframe.

    Options are the cell's: 1 kHz, MuJoCo 4's discrete integrator. The floor is an
    environment geom (contype 1), so the arms collide with it and not with each other.

    Raises:
        ValueError: as :func:`sim.panda.check_arms` (no arms, or a prefix shared).
    """
    check_arms(arms)
    spec = mujoco.MjSpec()
    spec.modelname = "panda_standalone"
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    world = spec.worldbody
    world.add_light(
        name="sun", pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    )
    world.add_geom(
        name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3.0, 3.0, 0.05], contype=1, conaffinity=1
    )
    for arm in arms:
        add_arm(world, arm)
    for arm in arms:
        add_actuators(spec, arm)
    spec.add_key(name="ready", qpos=[q for arm in arms for q in arm.keyframe_qpos()])
    return spec
