"""The Franka Emika Panda arm: published kinematics and identified dynamics, as a model.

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

The numbers themselves are in ``sim.panda_data`` and importable from here.
``dh_fk`` / ``ee_fk`` are the pure-numpy reference the model must reproduce. The model
itself is built with ``mujoco.MjSpec``: ``sim.panda_spec.add_arm`` adds the arm,
``add_actuators`` its motors, ``standalone_spec`` a complete model (``sim.model`` builds
the cell so); this module imports no mujoco, for the view's sake. ``check_arms`` is
what any model of several arms needs of them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.panda_data import (  # noqa: F401  (re-exported: sim.panda's public names)
    ARMATURE_KGM2,
    BASE_INERTIAL,
    DAMPING_NMS_RAD,
    DH_A_M,
    DH_ALPHA_RAD,
    DH_D_M,
    DQ_MAX_RAD_S,
    FINGER_BASE_M,
    FINGER_GAP_M,
    FINGER_HALF_SIZE_M,
    FINGER_LENGTH_M,
    FLANGE_D_M,
    FRICTIONLOSS_NM,
    GAZ_2019_FI1_NM,
    GAZ_2019_LINKS,
    GRASP_INERTIA_KGM2,
    GRASP_MASS_KG,
    HAND_CAPSULE,
    HAND_COM_FLANGE_M,
    HAND_INERTIA_FLANGE_KGM2,
    HAND_MASS_KG,
    HAND_YAW_RAD,
    LINK_CAPSULES,
    N_JOINTS,
    Q_MAX_RAD,
    Q_MIN_RAD,
    Q_READY,
    ROBOT_CONAFFINITY,
    ROBOT_CONTYPE,
    TAU_MAX_NM,
    TCP_OFFSET_M,
    LinkInertial,
    _Segment,
)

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


def check_arms(arms: Sequence[PandaArm]) -> None:
    """Raise unless ``arms`` can share one model: at least one arm, prefixes pairwise different.

    Raises:
        ValueError: no arms, or two arms sharing a prefix (their names would clash).
    """
    if not arms:
        raise ValueError("arms=[] is invalid: need at least one PandaArm")
    prefixes = [arm.prefix for arm in arms]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"arm prefixes {prefixes!r} are invalid: must be pairwise different")
