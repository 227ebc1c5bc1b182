"""The Franka Emika Panda's published numbers: kinematics, limits, identified dynamics.

``sim.panda`` builds the arm from these (and re-exports every one of them); the sources
are cited there and next to each table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
