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
# Its damping [Nms/rad]: critical for a unit inertia.
NULLSPACE_DAMPING = 2.0 * NULLSPACE_STIFFNESS**0.5
# Effective mass used to turn a damping ratio into a damping [kg]: the Panda's
# end-effector apparent mass in the workspace is of this order.
REFERENCE_MASS_KG = 2.0
# Damping along force-controlled axes (zero stiffness) [Ns/m]: sets the free
# approach speed under a push, v = f / D: 30 mm/s for the contact MP's 3 N a
# hand. At 60 mm/s (50 Ns/m) the hands' momentum overshot the taut cable's
# clip force to 8 N under the 6 N push and snapped the S cable into the C
# clips, against the protocol's f_push < max f_c for a quasi-static contact.
FORCE_AXIS_DAMPING_NS_M = 100.0
ROT_DAMPING_NMS_RAD = 3.0
# Rotational counterpart of REFERENCE_MASS_KG [kg m^2].
REFERENCE_INERTIA_KGM2 = 0.05


@dataclass(frozen=True)
class ImpedanceSetpoint:
    """One arm's set-point in world coordinates, resolved from an MP command.

    Build it with :meth:`make`, which turns stiffness and damping ratio into the
    per-axis gains the 1 kHz law uses, once per set-point rather than per tick.
    """

    pos_m: np.ndarray  # (3,) target position, world
    rot: np.ndarray  # (3, 3) target orientation, world
    frame6: np.ndarray  # (6, 6) blockdiag(R, R): object frame axes, world
    force_world_n: np.ndarray  # (3,) feed-forward force this tick, world
    # Stiffness [N/m, Nm/rad] and damping [Ns/m, Nms/rad], diagonal per object
    # axis, turned into world coordinates, G diag(k) G^T: one product a tick
    # instead of the four that rotate into the object frame and back.
    stiffness_world: np.ndarray  # (6, 6)
    damping_world: np.ndarray  # (6, 6)

    @staticmethod
    def make(
        pos_m: np.ndarray,
        rot: np.ndarray,
        frame_rot: np.ndarray,
        stiffness_n_m: np.ndarray,
        rot_stiffness_nm_rad: np.ndarray,
        damping_ratio: float,
    ) -> ImpedanceSetpoint:
        k = np.asarray(stiffness_n_m, dtype=float)
        kr = np.asarray(rot_stiffness_nm_rad, dtype=float)
        d = np.where(k > 0.0, 2.0 * damping_ratio * np.sqrt(k * REFERENCE_MASS_KG), FORCE_AXIS_DAMPING_NS_M)
        dr = np.where(
            kr > 0.0,
            2.0 * damping_ratio * np.sqrt(kr * REFERENCE_INERTIA_KGM2),
            ROT_DAMPING_NMS_RAD,
        )
        frame6 = np.zeros((6, 6))
        frame6[:3, :3] = frame_rot
        frame6[3:, 3:] = frame_rot
        stiffness6 = np.concatenate([k, kr])
        damping6 = np.concatenate([d, dr])
        return ImpedanceSetpoint(
            pos_m=np.asarray(pos_m, dtype=float).copy(),
            rot=np.asarray(rot, dtype=float).copy(),
            frame6=frame6,
            force_world_n=np.zeros(3),
            stiffness_world=(frame6 * stiffness6) @ frame6.T,
            damping_world=(frame6 * damping6) @ frame6.T,
        )

    @property
    def frame_rot(self) -> np.ndarray:
        return self.frame6[:3, :3]


def orientation_error(rot: np.ndarray, rot_d: np.ndarray) -> np.ndarray:
    """Orientation error (3,) taking ``rot`` towards ``rot_d``, world frame.

    ``sin(angle) * axis`` from the skew part of ``R_d R^T``: exact direction,
    saturating magnitude, smooth everywhere but at half a turn.
    """
    return np.array(_skew_half(rot, rot_d))


def _skew_half(rot: np.ndarray, rot_d: np.ndarray) -> list[float]:
    # Plain floats: indexing numpy scalars out of the product costs more than the product.
    m = (rot_d @ rot.T).ravel().tolist()
    return [0.5 * (m[7] - m[5]), 0.5 * (m[2] - m[6]), 0.5 * (m[3] - m[1])]


def task_wrench(sp: ImpedanceSetpoint, pos_m: np.ndarray, rot: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """Impedance wrench at the end effector, world frame, (6,) [N, Nm].

    Stiffness and damping are diagonal in the object frame.

    Args:
        sp: the set-point.
        pos_m: (3,) current EE position, world.
        rot: (3, 3) current EE orientation, world.
        twist: (6,) current EE twist [v, w], world.
    """
    t0, t1, t2 = sp.pos_m.tolist()
    p0, p1, p2 = pos_m.tolist()
    err = np.array([t0 - p0, t1 - p1, t2 - p2, *_skew_half(rot, sp.rot)])
    wrench = sp.stiffness_world @ err - sp.damping_world @ twist
    wrench[:3] += sp.force_world_n
    return wrench


def joint_torques(
    jac: np.ndarray,
    jac_pinv_t: np.ndarray,
    wrench: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    q_rest: np.ndarray,
    bias: np.ndarray,
) -> np.ndarray:
    """Joint torques (7,) [Nm] realising ``wrench`` with a nullspace posture task.

    Args:
        jac: (6, 7) EE Jacobian, world frame.
        jac_pinv_t: (6, 7) ``(J J^T)^-1 J``, the transposed right pseudo-inverse
            (shared with the wrench estimate).
        wrench: (6,) task wrench, world.
        q, dq: (7,) joint positions [rad] and velocities [rad/s].
        q_rest: (7,) nullspace rest posture [rad].
        bias: (7,) Coriolis + gravity torques the robot compensates [Nm].
    """
    # Dynamically inconsistent nullspace projector I - J^T (J^+)^T with the
    # right pseudo-inverse J^+ = J^T (J J^T)^-1, as in the Franka example:
    # J^T w + (I - J^T (J^+)^T) t = J^T (w - (J^+)^T t) + t.
    tau_posture = NULLSPACE_STIFFNESS * (q_rest - q) - NULLSPACE_DAMPING * dq
    return jac.T @ (wrench - jac_pinv_t @ tau_posture) + tau_posture + bias
