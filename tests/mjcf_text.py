"""MJCF text of the cell's clips and arms: the tests' independent reference for the MjSpec builders.

The product builds its model with ``mujoco.MjSpec`` only (``sim.clips_spec``,
``sim.panda_spec``, ``sim.model``). This module writes the same clips and arms a
second way, as MJCF text, so that tests/unit/test_mjspec.py can compile both and
hold them equal, array for array:

- :func:`clip_body_xml`: one clip's ``<body>``, placed and turned; the host model
  needs ``<compiler angle="radian"/>`` and :func:`env_default_xml` in its ``<default>``;
- :func:`arm_body_xml` / :func:`arm_actuator_xml`: one Panda's ``<body>`` subtree and
  its torque ``<motor>``s, for a ``<worldbody>`` and an ``<actuator>``;
- :func:`standalone_xml`: a complete model with the given arms, the text twin of
  ``sim.panda_spec.standalone_spec``.

The numbers come from ``sim.clips`` and ``sim.panda`` / ``sim.panda_data``; the
clips' are written with 6 significant digits (9 for the body quaternion, 3 for hinge
ranges), the arms' with ``repr`` (exact doubles). The arm's text sets
``limited``/``ctrllimited`` explicitly and gives every body an ``<inertial>``, so it
does not rely on the host's ``autolimits``; a host with ``inertiafromgeom="true"``
would replace the identified inertias with the capsules'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from sim.clips import (
    CLIP_FRICTION,
    ENV_CONAFFINITY,
    ENV_CONTYPE,
    FINGER_CLOSE_RAD,
    FINGER_RANGE_RAD,
    FINGER_THICKNESS_M,
    FLARE_LENGTH_Y_M,
    FLARE_RISE_Z_M,
    LIP_DEPTH_M,
    REAR_WALL_THICKNESS_M,
    ClipSpec,
)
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
)


# --- Clips ------------------------------------------------------------------------------
def _finger_xml(fixture: str, spec: ClipSpec, side: Literal["upper", "lower"]) -> str:
    """One hinged finger: a plate from the hinge to the throat and a flare."""
    sign = 1.0 if side == "upper" else -1.0
    hinge_y = spec.finger_length_m
    hinge_z = sign * spec.pocket_half_height_m
    throat_z = sign * spec.throat_gap_m / 2
    dy, dz = -hinge_y, throat_z - hinge_z
    plate_len = math.hypot(dy, dz)
    plate_ang = math.atan2(dz, dy) + math.pi  # box long axis along +y, pointing back
    fdy, fdz = -FLARE_LENGTH_Y_M, sign * FLARE_RISE_Z_M
    flare_len = math.hypot(fdy, fdz)
    flare_ang = math.atan2(fdz, fdy) + math.pi
    t = FINGER_THICKNESS_M
    k = spec.hinge_stiffness_nm_rad
    name = f"{fixture}_{side}"
    # The spring's rest angle lies preload_rad past the closed stop (inwards).
    springref = sign * (FINGER_CLOSE_RAD + spec.preload_rad) if spec.preload_rad else 0.0
    # About +x, a negative angle lifts the upper finger's tip (opens it) and a
    # positive one lowers the lower finger's tip. A finger opens by up to
    # FINGER_RANGE_RAD and cannot fold inwards past its rest pose: its base
    # holds it there, as a real snap-fit's root does.
    lo, hi = (
        (-FINGER_RANGE_RAD, FINGER_CLOSE_RAD) if side == "upper" else (-FINGER_CLOSE_RAD, FINGER_RANGE_RAD)
    )
    # The plate surface that touches the cable is the inner one: offset the
    # box centre outwards by half its thickness.
    return f"""
      <body name="{name}" pos="0 {hinge_y:.6g} {hinge_z:.6g}">
        <joint name="{name}_hinge" type="hinge" axis="1 0 0" stiffness="{k:.6g}"
               springref="{springref:.6g}" damping="{0.01 * k:.6g}" armature="1e-6" range="{lo:.3g} {hi:.3g}"
               solreflimit="0.002 1" solimplimit="0.99 0.999 0.001"/>
        <geom name="{name}_plate" type="box" size="{spec.half_width_m:.6g} {plate_len / 2:.6g} {t / 2:.6g}"
              pos="0 {dy / 2:.6g} {dz / 2 + sign * t / 2:.6g}" euler="{plate_ang:.6g} 0 0" mass="0.002"/>
        <geom name="{name}_flare" type="box" size="{spec.half_width_m:.6g} {flare_len / 2:.6g} {t / 2:.6g}"
              pos="0 {dy + fdy / 2:.6g} {dz + fdz / 2 + sign * t / 2:.6g}" euler="{flare_ang:.6g} 0 0"
              mass="0.001"/>
      </body>"""


def clip_body_xml(fixture: str, spec: ClipSpec, pos: tuple[float, float, float], yaw_rad: float) -> str:
    """MJCF ``<body>`` of one clip placed with its throat centre at ``pos`` (world).

    The host model must use ``<compiler angle="radian"/>`` (angles here are in
    radians) and include :func:`env_default_xml` in its ``<default>``.

    Geoms are named ``<fixture>_base``, ``_lip`` (C only), ``_rear``, ``_roof``,
    ``_upper_plate``, ``_upper_flare`` (and ``_lower_*`` for U); the clip body
    itself is named ``<fixture>`` and carries the object frame.
    """
    w = spec.half_width_m
    depth = spec.rear_wall_y_m + REAR_WALL_THICKNESS_M
    h = spec.opening_height_m
    p = spec.pocket_half_height_m
    parts = [
        # Base: from the board up to the pocket floor.
        f'<geom name="{fixture}_base" type="box" size="{w:.6g} {depth / 2:.6g} {(h - p) / 2:.6g}" '
        f'pos="0 {depth / 2:.6g} {-(h + p) / 2:.6g}"/>',
        f'<geom name="{fixture}_rear" type="box" size="{w:.6g} {REAR_WALL_THICKNESS_M / 2:.6g} '
        f'{p + FINGER_THICKNESS_M:.6g}" pos="0 {spec.rear_wall_y_m + REAR_WALL_THICKNESS_M / 2:.6g} 0"/>',
        # Roof: the pocket's ceiling continued at the hinge's height from the
        # hinge back to the rear wall.
        f'<geom name="{fixture}_roof" type="box" size="{w:.6g} {spec.rear_gap_m / 2:.6g} '
        f'{FINGER_THICKNESS_M / 2:.6g}" pos="0 {spec.finger_length_m + spec.rear_gap_m / 2:.6g} '
        f'{p + FINGER_THICKNESS_M / 2:.6g}"/>',
        _finger_xml(fixture, spec, "upper"),
    ]
    if spec.kind == "C":
        # Rigid lower lip at the front: its top edge is the throat's lower side.
        lip_h = h - spec.throat_gap_m / 2
        parts.append(
            f'<geom name="{fixture}_lip" type="box" size="{w:.6g} {LIP_DEPTH_M / 2:.6g} {lip_h / 2:.6g}" '
            f'pos="0 {LIP_DEPTH_M / 2:.6g} {-(h + spec.throat_gap_m / 2) / 2:.6g}"/>'
        )
    else:
        parts.append(_finger_xml(fixture, spec, "lower"))
    x, y, z = pos
    half = yaw_rad / 2
    # Every geom of this clip carries the clip's own friction, and a priority over the
    # cable's so that it is this friction that applies (MuJoCo otherwise takes the larger).
    body = "\n      ".join(parts).replace(
        "<geom ", f'<geom priority="1" friction="{spec.friction:.6g} 0.005 0.0001" '
    )
    return f"""
    <body name="{fixture}" pos="{x:.6g} {y:.6g} {z:.6g}" quat="{math.cos(half):.9g} 0 0 {math.sin(half):.9g}"
          childclass="clipfix_env">
      {body}
    </body>"""


def env_default_xml() -> str:
    """The ``<default class="clipfix_env">`` shared by the board and the clips."""
    return f"""
    <default class="clipfix_env">
      <geom contype="{ENV_CONTYPE}" conaffinity="{ENV_CONAFFINITY}" friction="{CLIP_FRICTION} 0.005 0.0001"
            solref="0.004 1" rgba="0.15 0.15 0.17 1"/>
    </default>"""


# --- Arms -------------------------------------------------------------------------------
def _f(x: float) -> str:
    # repr round-trips a double exactly, which the 1e-9 kinematic check relies on.
    return repr(float(x))


def _vec(values: Sequence[float] | np.ndarray) -> str:
    return " ".join(_f(v) for v in values)


def _quat_x(angle_rad: float) -> str:
    return _vec((math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0))


def _quat_z(angle_rad: float) -> str:
    return _vec((math.cos(angle_rad / 2), 0.0, 0.0, math.sin(angle_rad / 2)))


def _inertial_xml(com: Sequence[float] | np.ndarray, mass: float, inertia: np.ndarray) -> str:
    full = (
        inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]
    )  # fmt: skip
    return f'<inertial pos="{_vec(com)}" mass="{_f(mass)}" fullinertia="{_vec(full)}"/>'


def _collision_attrs() -> str:
    return f'contype="{ROBOT_CONTYPE}" conaffinity="{ROBOT_CONAFFINITY}"'


def arm_body_xml(arm: PandaArm) -> str:
    """``arm`` as one ``<body>`` subtree for a ``<worldbody>``."""
    p = arm.prefix
    coll = _collision_attrs()
    lines = [
        f'<body name="{p}link0" pos="{_vec(arm.base_pos)}" quat="{_quat_z(arm.base_yaw_rad)}">',
        _inertial_xml(BASE_INERTIAL.com_m, BASE_INERTIAL.mass_kg, BASE_INERTIAL.inertia_matrix()),
        *_capsules_xml(arm, 0),
    ]
    for i in range(N_JOINTS):
        n = i + 1
        alpha, a, d = DH_ALPHA_RAD[i], DH_A_M[i], DH_D_M[i]
        link = GAZ_2019_LINKS[i]
        lines += [
            f'<body name="{p}link{n}" '
            f'pos="{_vec((a, -d * math.sin(alpha), d * math.cos(alpha)))}" '
            f'quat="{_quat_x(alpha)}">',
            _inertial_xml(link.com_m, link.mass_kg, link.inertia_matrix()),
            f'<joint name="{p}joint{n}" type="hinge" axis="0 0 1" limited="true" '
            f'range="{_f(Q_MIN_RAD[i])} {_f(Q_MAX_RAD[i])}" '
            f'damping="{_f(DAMPING_NMS_RAD)}" frictionloss="{_f(FRICTIONLOSS_NM[i])}" '
            f'armature="{_f(ARMATURE_KGM2[i])}"/>',
            *_capsules_xml(arm, n),
        ]
    hand_com, hand_inertia = hand_inertial_in_hand_frame()
    (h_from, h_to), h_radius = HAND_CAPSULE
    finger_y = FINGER_GAP_M / 2 + FINGER_HALF_SIZE_M[1]
    finger_z = FINGER_BASE_M + FINGER_LENGTH_M / 2
    grasp_inertia = np.eye(3) * GRASP_INERTIA_KGM2
    lines += [
        f'<body name="{p}hand" pos="0 0 {_f(FLANGE_D_M)}" quat="{_quat_z(HAND_YAW_RAD)}">',
        _inertial_xml(hand_com, HAND_MASS_KG, hand_inertia),
        f'<site name="{p}flange" pos="0 0 0" quat="{_quat_z(-HAND_YAW_RAD)}" size="0.005"/>',
        f'<geom name="{p}hand_capsule" type="capsule" fromto="{_vec(h_from + h_to)}" '
        f'size="{_f(h_radius)}" {coll} rgba="{_HAND_RGBA}"/>',
        *(
            f'<geom name="{p}finger_{side}" type="box" '
            f'pos="0 {_f(sign * finger_y)} {_f(finger_z)}" '
            f'size="{_vec(FINGER_HALF_SIZE_M)}" {coll} rgba="{_HAND_RGBA}"/>'
            for side, sign in (("left", 1.0), ("right", -1.0))
        ),
        f'<site name="{p}tcp" pos="0 0 {_f(TCP_OFFSET_M)}" size="0.004"/>',
        f'<body name="{p}grasp" pos="0 0 {_f(TCP_OFFSET_M)}">',
        _inertial_xml((0.0, 0.0, 0.0), GRASP_MASS_KG, grasp_inertia),
        "</body>",
        "</body>",
    ]
    lines += ["</body>"] * (N_JOINTS + 1)  # links 7..1, then the base
    return "\n".join(lines) + "\n"


def _capsules_xml(arm: PandaArm, link: int) -> list[str]:
    coll = _collision_attrs()
    return [
        f'<geom name="{arm.prefix}link{link}_capsule{k}" type="capsule" '
        f'fromto="{_vec(seg_from + seg_to)}" size="{_f(radius)}" {coll} '
        f'rgba="{_LINK_RGBA}"/>'
        for k, ((seg_from, seg_to), radius) in enumerate(LINK_CAPSULES[link])
    ]


def arm_actuator_xml(arm: PandaArm) -> str:
    """One torque ``<motor>`` per joint of ``arm`` (gear 1, ctrl in [Nm]) for an ``<actuator>``."""
    return (
        "\n".join(
            f'<motor name="{act}" joint="{joint}" gear="1" ctrllimited="true" '
            f'ctrlrange="{_f(-tau)} {_f(tau)}"/>'
            for act, joint, tau in zip(arm.actuator_names, arm.joint_names, TAU_MAX_NM, strict=True)
        )
        + "\n"
    )


def standalone_xml(arms: Sequence[PandaArm]) -> str:
    """A complete model: floor, the given arms with their motors, a "ready" keyframe.

    Options are the cell's: 1 kHz, MuJoCo 4's discrete integrator. The floor is an
    environment geom (contype 1), so the arms collide with it and not with each other.

    Args:
        arms: the arms, with pairwise different prefixes.

    Raises:
        ValueError: as :func:`sim.panda.check_arms`.
    """
    check_arms(arms)
    bodies = "".join(arm_body_xml(arm) for arm in arms)
    actuators = "".join(arm_actuator_xml(arm) for arm in arms)
    # Each arm's body subtree holds exactly its 7 hinges, so qpos follows arm order.
    qpos = _vec([q for arm in arms for q in arm.keyframe_qpos()])
    return (
        '<mujoco model="panda_standalone">\n'
        '<compiler angle="radian" autolimits="true"/>\n'
        '<option timestep="0.001" integrator="discrete"/>\n'
        "<worldbody>\n"
        '<light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>\n'
        '<geom name="floor" type="plane" size="3 3 0.05" contype="1" conaffinity="1"/>\n'
        f"{bodies}"
        "</worldbody>\n"
        f"<actuator>\n{actuators}</actuator>\n"
        f'<keyframe>\n<key name="ready" qpos="{qpos}"/>\n</keyframe>\n'
        "</mujoco>\n"
    )
