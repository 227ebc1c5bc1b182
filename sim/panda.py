"""The Franka Emika Panda arm: published kinematics and identified dynamics, as MJCF text.

Everything here is built from published numbers, with no meshes and nothing fetched at
run time:

- Kinematics: Franka's modified (Craig) Denavit-Hartenberg table, joint limits and the
  Franka Hand's flange-to-TCP transform, from Franka's documentation ("Robot and
  interface specifications", https://frankaemika.github.io/docs/control_parameters.html)
  and libfranka's default ``NE_T_EE`` / ``F_T_EE``.
- Link dynamics: C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca,
  "Dynamic Identification of the Franka Emika Panda Robot With Retrieval of Feasible
  Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019, Supplementary
  Material tables VIII and IX, as transcribed by the authors in
  github.com/marcocognetti/FrankaEmikaPandaDynModel
  (``matlab/ConvertDynPars2VREP/DynPars2VREP.m``, friction in
  ``cpp/panda_dyn_model_example/include/franka_model.h``).

``dh_fk`` / ``ee_fk`` are the pure-numpy reference the MJCF must reproduce. A scene
splices ``PandaArm.body_xml()`` into its ``<worldbody>`` and ``PandaArm.actuator_xml()``
into its ``<actuator>``; ``standalone_xml`` shows how, and is what the tests compile.
The emitted XML sets ``limited``/``ctrllimited`` explicitly and gives every body an
``<inertial>``, so it does not rely on the host's ``autolimits``; the host must not set
``inertiafromgeom="true"``, which would replace the identified inertias with the
capsules' and is the one compiler setting this module cannot defend against.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

N_JOINTS = 7

# --- Kinematics -------------------------------------------------------------------------
# Modified DH (Craig): the fixed transform into link i is Rot_x(alpha_{i-1}) Trans_x(a_{i-1})
# followed by Rot_z(q_i) Trans_z(d_i). Row i holds (a_{i-1}, d_i, alpha_{i-1}), as in
# Franka's "Denavit-Hartenberg parameters" table. Lengths [m], angles [rad].
DH_A_M: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088)
DH_D_M: tuple[float, ...] = (0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0)
DH_ALPHA_RAD: tuple[float, ...] = (
    0.0,
    -math.pi / 2,
    math.pi / 2,
    math.pi / 2,
    -math.pi / 2,
    math.pi / 2,
    math.pi / 2,
)
# Flange row of the same table (a = 0, alpha = 0, no joint) [m].
FLANGE_D_M = 0.107

# Franka's "Limits for Panda" (joint space) [rad], [rad/s], [Nm].
Q_MIN_RAD: tuple[float, ...] = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
Q_MAX_RAD: tuple[float, ...] = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
DQ_MAX_RAD_S: tuple[float, ...] = (2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100)
TAU_MAX_NM: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)

# libfranka's / franka_ros' "ready" pose [rad].
Q_READY: tuple[float, ...] = (
    0.0,
    -math.pi / 4,
    0.0,
    -3 * math.pi / 4,
    0.0,
    math.pi / 2,
    math.pi / 4,
)

# Franka Hand, as the Franka manual asks to enter it in Desk and as libfranka's default
# F_T_EE: the hand is turned -pi/4 about the flange z axis and the TCP (centre of the
# closed finger tips) is 0.1034 m out along that axis; z points out of the fingers.
HAND_YAW_RAD = -math.pi / 4
TCP_OFFSET_M = 0.1034
HAND_MASS_KG = 0.73
# The manual gives the hand's centre of mass "to end effector flange", i.e. in the
# flange frame, and its inertia about that centre [m], [kg m^2]. Both are nominal
# figures rather than identified ones.
HAND_COM_FLANGE_M: tuple[float, float, float] = (-0.01, 0.0, 0.03)
HAND_INERTIA_FLANGE_KGM2: tuple[float, float, float] = (0.001, 0.0025, 0.0017)
# Finger geometry, rough: Franka publishes no collision sizes. The fingers start
# 0.0584 m out from the flange (franka_description's finger joint origin), run about
# 0.055 m, past the TCP, and are held open (no finger joints: the cable end is held by a
# constraint) so a cable end at the TCP has FINGER_GAP_M of clearance between them.
FINGER_BASE_M = 0.0584
FINGER_LENGTH_M = 0.055
FINGER_GAP_M = 0.02
FINGER_HALF_SIZE_M: tuple[float, float, float] = (0.0105, 0.006, FINGER_LENGTH_M / 2)

# The grasp body only carries the cable's connect constraint; it needs some inertia to
# be a body at all, and this much is far below anything it would disturb.
GRASP_MASS_KG = 1e-6
GRASP_INERTIA_KGM2 = 1e-12


# --- Dynamics ---------------------------------------------------------------------------
@dataclass(frozen=True)
class LinkInertial:
    """Mass properties of one link, in that link's DH frame.

    Attributes:
        mass_kg: link mass [kg].
        com_m: centre of mass in the link frame, (3,) [m].
        ixx, iyy, izz, ixy, ixz, iyz: inertia tensor about the centre of mass,
            axes parallel to the link frame [kg m^2].
    """

    mass_kg: float
    com_m: tuple[float, float, float]
    ixx: float
    iyy: float
    izz: float
    ixy: float
    ixz: float
    iyz: float

    def inertia_matrix(self) -> np.ndarray:
        """Inertia tensor about the centre of mass, (3, 3) [kg m^2]."""
        return np.array(
            [
                [self.ixx, self.ixy, self.ixz],
                [self.ixy, self.iyy, self.iyz],
                [self.ixz, self.iyz, self.izz],
            ]
        )


# Gaz et al. 2019, links 1..7. Link 1's centre of mass along its own axis (z) cannot be
# identified from joint torques, since joint 1 is vertical and the link turns only about
# it; the authors' table gives 0 there (franka_description later used -0.04762). It has
# no effect on any joint torque. Likewise link 1's ixx, iyy are only "feasible" values.
GAZ_2019_LINKS: tuple[LinkInertial, ...] = (
    LinkInertial(
        4.970684, (3.875e-03, 2.081e-03, 0.0),
        ixx=7.0337e-01, iyy=7.0661e-01, izz=9.1170e-03,
        ixy=-1.3900e-04, ixz=6.7720e-03, iyz=1.9169e-02,
    ),
    LinkInertial(
        0.646926, (-3.141e-03, -2.872e-02, 3.495e-03),
        ixx=7.9620e-03, iyy=2.8110e-02, izz=2.5995e-02,
        ixy=-3.9250e-03, ixz=1.0254e-02, iyz=7.0400e-04,
    ),
    LinkInertial(
        3.228604, (2.7518e-02, 3.9252e-02, -6.6502e-02),
        ixx=3.7242e-02, iyy=3.6155e-02, izz=1.0830e-02,
        ixy=-4.7610e-03, ixz=-1.1396e-02, iyz=-1.2805e-02,
    ),
    LinkInertial(
        3.587895, (-5.317e-02, 1.04419e-01, 2.7454e-02),
        ixx=2.5853e-02, iyy=1.9552e-02, izz=2.8323e-02,
        ixy=7.7960e-03, ixz=-1.3320e-03, iyz=8.6410e-03,
    ),
    LinkInertial(
        1.225946, (-1.1953e-02, 4.1065e-02, -3.8437e-02),
        ixx=3.5549e-02, iyy=2.9474e-02, izz=8.6270e-03,
        ixy=-2.1170e-03, ixz=-4.0370e-03, iyz=2.2900e-04,
    ),
    LinkInertial(
        1.666555, (6.0149e-02, -1.4117e-02, -1.0517e-02),
        ixx=1.9640e-03, iyy=4.3540e-03, izz=5.4330e-03,
        ixy=1.0900e-04, ixz=-1.1580e-03, iyz=3.4100e-04,
    ),
    LinkInertial(
        7.35522e-01, (1.0517e-02, -4.252e-03, 6.1597e-02),
        ixx=1.2516e-02, iyy=1.0027e-02, izz=4.8150e-03,
        ixy=-4.2800e-04, ixz=-1.1960e-03, iyz=-7.4100e-04,
    ),
)  # fmt: skip

# The base (link 0) is welded to the world, so its mass enters no equation of motion.
# Gaz et al. do not give it; this is franka_description's CAD estimate, kept so that the
# model's total mass is not missing a body.
BASE_INERTIAL = LinkInertial(
    0.629769, (-4.1018e-02, -1.4e-04, 4.9974e-02),
    ixx=3.15e-03, iyy=3.88e-03, izz=4.285e-03, ixy=8.2904e-07, ixz=1.5e-04, iyz=8.2299e-06,
)  # fmt: skip

# Joint friction. Gaz et al. identify tau_f = FI1 / (1 + exp(-FI2 (dq + FI3))) - const per
# joint: a smoothed Coulomb friction that saturates at FI1 (1 - s) for dq -> +inf and at
# -FI1 s for dq -> -inf (s = 1 / (1 + exp(-FI2 FI3)) ~ 0.5). MuJoCo's frictionloss is a
# symmetric Coulomb level, so it takes the mean of the two, FI1 / 2 [Nm].
GAZ_2019_FI1_NM: tuple[float, ...] = (0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489)
FRICTIONLOSS_NM: tuple[float, ...] = tuple(f / 2 for f in GAZ_2019_FI1_NM)
# Gaz's model has no viscous term beyond the sigmoid's slope, which frictionloss already
# stands for. This small viscous damping is not identified: it only bleeds energy out of
# the high-frequency motion a stiff cable constraint can excite [Nm s/rad].
DAMPING_NMS_RAD = 0.1
# Reflected rotor inertia (rotor inertia x gear ratio^2) [kg m^2]. Gaz et al. identify
# from the link-side torque sensors, so their link inertias exclude the rotors, which
# MuJoCo's armature adds back. These are the figures Franka gives for the FR3
# (as reproduced in Drake's manipulation/models/franka_description/README.md). No Panda
# figures were found; this assumes its drives, of the same torque classes
# (87 Nm axes 1-4, 12 Nm axes 5-7), are close. On the real arm Franka's link-side torque
# loop hides part of this inertia from a torque-controlled user, so the simulated arm
# is, if anything, more sluggish than the real one.
ARMATURE_KGM2: tuple[float, ...] = (
    0.605721456,
    0.605721456,
    0.462474144,
    0.462474144,
    0.205544064,
    0.205544064,
    0.205544064,
)

# --- Collision geometry -----------------------------------------------------------------
# Robot geoms have contype 2 / conaffinity 1: a pair collides when either geom's contype
# meets the other's conaffinity, so robot geoms meet environment geoms (contype 1) but
# neither themselves nor the other arm.
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1

# Capsules roughly enclosing each link's shell (housings ~0.1-0.12 m across), in that
# link's DH frame: ((from, to), radius) [m]. The segments
# follow the DH chain: e.g. link 2 runs from joint 2 to joint 3 along its -y, link 5
# (the forearm) runs back along its -z from the wrist to the elbow offset.
_Segment = tuple[tuple[float, float, float], tuple[float, float, float]]
LINK_CAPSULES: tuple[tuple[tuple[_Segment, float], ...], ...] = (
    ((((0.0, 0.0, 0.06), (0.0, 0.0, 0.15)), 0.06),),  # link 0, the base
    ((((0.0, 0.0, -0.19), (0.0, 0.0, -0.03)), 0.06),),  # link 1
    ((((0.0, 0.0, 0.0), (0.0, -0.2, 0.0)), 0.06),),  # link 2
    (  # link 3: upper arm tube, then out to the elbow offset
        (((0.0, 0.0, -0.13), (0.0, 0.0, 0.0)), 0.06),
        (((0.0, 0.0, 0.0), (0.0825, 0.0, 0.0)), 0.055),
    ),
    (  # link 4: elbow housing about joint 4, then towards the forearm
        (((0.0, 0.0, -0.055), (0.0, 0.0, 0.055)), 0.055),
        (((0.0, 0.0, 0.0), (-0.0825, 0.12, 0.0)), 0.055),
    ),
    ((((0.0, 0.0, -0.26), (0.0, 0.0, 0.0)), 0.05),),  # link 5, the forearm
    (  # link 6: wrist housing about joint 6, then out to joint 7
        (((0.0, 0.0, -0.03), (0.0, 0.0, 0.03)), 0.06),
        (((0.0, 0.0, 0.0), (0.088, 0.0, 0.0)), 0.05),
    ),
    ((((0.0, 0.0, -0.01), (0.0, 0.0, 0.06)), 0.045),),  # link 7, up to the flange
)
# Hand housing in the hand frame: a capsule across the finger travel (hand y).
HAND_CAPSULE: tuple[_Segment, float] = (((0.0, -0.075, 0.035), (0.0, 0.075, 0.035)), 0.03)

_LINK_RGBA = "0.92 0.92 0.92 1"
_HAND_RGBA = "0.25 0.25 0.25 1"
_PREFIX_RE = re.compile(r"[A-Za-z0-9_\-]*")


# --- Pure-numpy reference kinematics ----------------------------------------------------
def _rot_x(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(rot: np.ndarray, pos: Sequence[float]) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rot
    pose[:3, 3] = pos
    return pose


def _dh_fixed(i: int) -> np.ndarray:
    """Joint-independent part of the transform into link i+1, (4, 4)."""
    alpha, a, d = DH_ALPHA_RAD[i], DH_A_M[i], DH_D_M[i]
    return _pose(_rot_x(alpha), (a, -d * math.sin(alpha), d * math.cos(alpha)))


def _check_q(q: np.ndarray | Sequence[float]) -> np.ndarray:
    q_arr = np.asarray(q, dtype=float)
    if q_arr.shape != (N_JOINTS,):
        raise ValueError(f"q has shape {q_arr.shape}, expected ({N_JOINTS},)")
    if not np.all(np.isfinite(q_arr)):
        raise ValueError(f"q must be finite, got {q_arr}")
    return q_arr


def link_frames(q: np.ndarray | Sequence[float]) -> np.ndarray:
    """Poses of links 1..7 and of the flange in the arm base frame.

    Args:
        q: joint angles, (7,) [rad].

    Returns:
        (8, 4, 4) homogeneous transforms: rows 0..6 are links 1..7 (origin on the joint
        axis, z along it), row 7 the flange.
    """
    q_arr = _check_q(q)
    frames = np.empty((N_JOINTS + 1, 4, 4))
    pose = np.eye(4)
    for i in range(N_JOINTS):
        pose = pose @ _dh_fixed(i) @ _pose(_rot_z(float(q_arr[i])), (0.0, 0.0, 0.0))
        frames[i] = pose
    frames[N_JOINTS] = pose @ _pose(np.eye(3), (0.0, 0.0, FLANGE_D_M))
    return frames


def dh_fk(q: np.ndarray | Sequence[float]) -> np.ndarray:
    """Flange pose in the arm base frame (libfranka's O_T_F), (4, 4).

    Args:
        q: joint angles, (7,) [rad].
    """
    return link_frames(q)[N_JOINTS]


def flange_to_ee() -> np.ndarray:
    """The Franka Hand's F_T_EE: TCP pose in the flange frame, (4, 4)."""
    return _pose(_rot_z(HAND_YAW_RAD), (0.0, 0.0, TCP_OFFSET_M))


def ee_fk(q: np.ndarray | Sequence[float]) -> np.ndarray:
    """TCP pose in the arm base frame (libfranka's O_T_EE), (4, 4); z out of the fingers.

    Args:
        q: joint angles, (7,) [rad].
    """
    return dh_fk(q) @ flange_to_ee()


def hand_inertial_in_hand_frame() -> tuple[np.ndarray, np.ndarray]:
    """The hand's centre of mass (3,) [m] and inertia (3, 3) [kg m^2] in the hand frame."""
    rot_fh = _rot_z(HAND_YAW_RAD)  # hand axes in flange coordinates
    com = rot_fh.T @ np.asarray(HAND_COM_FLANGE_M)
    inertia = rot_fh.T @ np.diag(HAND_INERTIA_FLANGE_KGM2) @ rot_fh
    return com, inertia


# --- MJCF emission ----------------------------------------------------------------------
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


@dataclass(frozen=True)
class PandaArm:
    """One Panda with a Franka Hand, named by a prefix and placed on the floor.

    Attributes:
        prefix: prepended to every element name, e.g. "left_"; letters, digits, "_", "-".
        base_pos: base (link 0) origin in the world, (3,) [m].
        base_yaw_rad: base rotation about the world z axis [rad].
    """

    prefix: str
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.prefix, str) or _PREFIX_RE.fullmatch(self.prefix) is None:
            raise ValueError(f"prefix={self.prefix!r} is invalid: must be letters, digits, '_' or '-'")
        pos = np.asarray(self.base_pos, dtype=float)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"base_pos={self.base_pos!r} is invalid: must be 3 finite numbers [m]")
        if not math.isfinite(self.base_yaw_rad):
            raise ValueError(f"base_yaw_rad={self.base_yaw_rad!r} is invalid: must be finite")

    # Names ------------------------------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}joint{i}" for i in range(1, N_JOINTS + 1))

    @property
    def actuator_names(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}actuator{i}" for i in range(1, N_JOINTS + 1))

    @property
    def base_body(self) -> str:
        return f"{self.prefix}link0"

    @property
    def link_bodies(self) -> tuple[str, ...]:
        """Bodies of links 1..7, each carrying the joint of the same number."""
        return tuple(f"{self.prefix}link{i}" for i in range(1, N_JOINTS + 1))

    @property
    def hand_body(self) -> str:
        """The Franka Hand: origin at the flange, axes turned -pi/4 about its z."""
        return f"{self.prefix}hand"

    @property
    def flange_site(self) -> str:
        """Site at the flange with the flange's axes, in the hand body.

        Being in the hand body, a force/torque sensor on it measures the wrench between
        link 7 and the hand.
        """
        return f"{self.prefix}flange"

    @property
    def tcp_site(self) -> str:
        """Site at the TCP with libfranka's EE axes (z out of the fingers)."""
        return f"{self.prefix}tcp"

    @property
    def grasp_body(self) -> str:
        """Near-massless body at the TCP for the cable's ``connect`` equality."""
        return f"{self.prefix}grasp"

    def keyframe_qpos(self) -> tuple[float, ...]:
        """This arm's share of a keyframe's qpos: the ready pose, (7,) [rad]."""
        return Q_READY

    # MJCF -------------------------------------------------------------------------------
    def body_xml(self) -> str:
        """The arm as one ``<body>`` subtree for a ``<worldbody>``."""
        p = self.prefix
        coll = _collision_attrs()
        lines = [
            f'<body name="{p}link0" pos="{_vec(self.base_pos)}" quat="{_quat_z(self.base_yaw_rad)}">',
            _inertial_xml(BASE_INERTIAL.com_m, BASE_INERTIAL.mass_kg, BASE_INERTIAL.inertia_matrix()),
            *self._capsules_xml(0),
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
                *self._capsules_xml(n),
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

    def _capsules_xml(self, link: int) -> list[str]:
        coll = _collision_attrs()
        return [
            f'<geom name="{self.prefix}link{link}_capsule{k}" type="capsule" '
            f'fromto="{_vec(seg_from + seg_to)}" size="{_f(radius)}" {coll} '
            f'rgba="{_LINK_RGBA}"/>'
            for k, ((seg_from, seg_to), radius) in enumerate(LINK_CAPSULES[link])
        ]

    def actuator_xml(self) -> str:
        """One torque ``<motor>`` per joint (gear 1, ctrl in [Nm]) for an ``<actuator>``."""
        return (
            "\n".join(
                f'<motor name="{act}" joint="{joint}" gear="1" ctrllimited="true" '
                f'ctrlrange="{_f(-tau)} {_f(tau)}"/>'
                for act, joint, tau in zip(self.actuator_names, self.joint_names, TAU_MAX_NM, strict=True)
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
        ValueError: no arms, or two arms sharing a prefix (their names would clash).
    """
    if not arms:
        raise ValueError("arms=[] is invalid: need at least one PandaArm")
    prefixes = [arm.prefix for arm in arms]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"arm prefixes {prefixes!r} are invalid: must be pairwise different")
    bodies = "".join(arm.body_xml() for arm in arms)
    actuators = "".join(arm.actuator_xml() for arm in arms)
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


# --- MjSpec -----------------------------------------------------------------------------
# The same arm as ``PandaArm.body_xml`` / ``actuator_xml`` write, built with MuJoCo's
# model-editing API: the numbers go in as the doubles the MJCF text round-trips.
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
    """``arm`` as a child body subtree of ``parent`` (``PandaArm.body_xml``'s); returns its base."""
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
    """``PandaArm.actuator_xml``'s torque motors of ``arm``, added to ``spec``."""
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
    """``standalone_xml``'s model as an uncompiled spec: floor, the arms, their motors, "ready"."""
    standalone_xml(arms)  # the same checks of the arms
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
