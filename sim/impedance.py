"""Cartesian impedance law of the arms' own 1 kHz loop (pure numpy, no MuJoCo).

The law follows franka_example_controllers' ``cartesian_impedance_example``:
``tau = J^T (K e - D v + F_ff) + N (K_ns (q_ns - q) - D_ns dq) + c(q, dq)``, with the
task wrench built in the MP's object frame and rotated to the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Nullspace posture stiffness [Nm/rad]: keeps the redundant elbow near the
# rest posture without fighting the task.
NULLSPACE_STIFFNESS = 10.0
# Effective mass used to turn a damping ratio into a damping [kg]: the Panda's
# end-effector apparent mass in the workspace is of this order.
REFERENCE_MASS_KG = 2.0
# Damping along force-controlled axes (zero stiffness) [Ns/m]: sets the free
# approach speed under a push, v = f / D.
FORCE_AXIS_DAMPING_NS_M = 50.0
ROT_DAMPING_NMS_RAD = 3.0


@dataclass(frozen=True)
class ImpedanceSetpoint:
    """One arm's set-point in world coordinates, resolved from an MP command."""

    pos_m: np.ndarray  # (3,) target position, world
    rot: np.ndarray  # (3, 3) target orientation, world
    frame_rot: np.ndarray  # (3, 3) object frame orientation, world (axes of K)
    stiffness_n_m: np.ndarray  # (3,) per object axis
    rot_stiffness_nm_rad: np.ndarray  # (3,) per object axis
    damping_ratio: float
    force_world_n: np.ndarray  # (3,) feed-forward force this tick, world


def orientation_error(rot: np.ndarray, rot_d: np.ndarray) -> np.ndarray:
    """Rotation vector taking ``rot`` to ``rot_d``, world frame, (3,) [rad]."""
    r_err = rot_d @ rot.T
    cos = np.clip((np.trace(r_err) - 1.0) * 0.5, -1.0, 1.0)
    angle = float(np.arccos(cos))
    axis = np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
    s = np.sin(angle)
    if s < 1e-9:
        return 0.5 * axis  # small-angle limit
    return axis * (angle / (2.0 * s))


def task_wrench(
    sp: ImpedanceSetpoint, pos_m: np.ndarray, rot: np.ndarray, twist: np.ndarray
) -> np.ndarray:
    """Impedance wrench at the end effector, world frame, (6,) [N, Nm].

    Args:
        sp: the set-point.
        pos_m: (3,) current EE position, world.
        rot: (3, 3) current EE orientation, world.
        twist: (6,) current EE twist [v, w], world.
    """
    f_rot = sp.frame_rot
    # Stiffness and damping are diagonal in the object frame.
    e_obj = f_rot.T @ (sp.pos_m - pos_m)
    v_obj = f_rot.T @ twist[:3]
    k = sp.stiffness_n_m
    d = np.where(
        k > 0.0,
        2.0 * sp.damping_ratio * np.sqrt(k * REFERENCE_MASS_KG),
        FORCE_AXIS_DAMPING_NS_M,
    )
    force = f_rot @ (k * e_obj - d * v_obj) + sp.force_world_n
    er_obj = f_rot.T @ orientation_error(rot, sp.rot)
    w_obj = f_rot.T @ twist[3:]
    kr = sp.rot_stiffness_nm_rad
    dr = np.where(kr > 0.0, 2.0 * sp.damping_ratio * np.sqrt(kr * 0.05), ROT_DAMPING_NMS_RAD)
    torque = f_rot @ (kr * er_obj - dr * w_obj)
    return np.concatenate([force, torque])


def joint_torques(
    jac: np.ndarray,
    wrench: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    q_rest: np.ndarray,
    bias: np.ndarray,
) -> np.ndarray:
    """Joint torques (7,) [Nm] realising ``wrench`` with a nullspace posture task.

    Args:
        jac: (6, 7) EE Jacobian, world frame.
        wrench: (6,) task wrench, world.
        q, dq: (7,) joint positions [rad] and velocities [rad/s].
        q_rest: (7,) nullspace rest posture [rad].
        bias: (7,) Coriolis + gravity torques the robot compensates [Nm].
    """
    tau_task = jac.T @ wrench
    # Dynamically inconsistent nullspace projector with the Jacobian
    # pseudo-inverse, as in the Franka example controller.
    jac_pinv = np.linalg.pinv(jac)
    null = np.eye(7) - jac.T @ jac_pinv.T
    tau_ns = null @ (NULLSPACE_STIFFNESS * (q_rest - q) - 2.0 * np.sqrt(NULLSPACE_STIFFNESS) * dq)
    return tau_task + tau_ns + bias
