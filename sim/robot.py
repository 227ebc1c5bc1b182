"""The robot side of the FCI split: each arm's 1 kHz Cartesian impedance loop.

An ``ArmController`` holds the MP set-point in force, checks every incoming
command against the cell's limits (a refused command leaves the last valid
set-point in force), evaluates the feed-forward profile every tick, and turns
the set-point into joint torques with the impedance law of ``sim.impedance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.frames import quat_to_mat
from common.profiles import PROFILES, profile_fraction
from common.wire.messages import MPCommand
from sim.impedance import ImpedanceSetpoint, joint_torques, task_wrench
from sim.physics import ArmKinematics

# Limits a command must respect; a real cell refuses what is outside them.
MAX_STIFFNESS_N_M = 4000.0
MAX_ROT_STIFFNESS_NM_RAD = 300.0
MAX_FORCE_N = 30.0  # per arm, norm of the constant plus the profile's peak
MAX_SPEED_M_S = 0.3
MAX_DAMPING_RATIO = 2.0
MAX_RISE_TIME_S = 30.0
MIN_RISE_TIME_S = 0.01
PANDA_REACH_M = 0.855
QUAT_NORM_TOLERANCE = 1e-3
# How far the velocity-integrated target may run ahead of the hand [m]: the
# set-point stops there instead of winding up against an obstacle.
MAX_TARGET_LEAD_M = 0.05

# The hold set-point: stiff, critically damped, no feed-forward.
HOLD_STIFFNESS_N_M = 2000.0
HOLD_ROT_STIFFNESS_NM_RAD = 100.0

# A parallel gripper is symmetric under a half turn about its z axis.
_FLIP_Z = np.diag([-1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Rejection:
    """Why a command was refused: the field and the rule it broke."""

    field: str
    reason: str


def check_command(cmd: MPCommand, base_pos_m: np.ndarray) -> list[Rejection]:
    """Every limit ``cmd`` breaks (empty if it may be applied)."""
    out: list[Rejection] = []

    def bound(name: str, values: np.ndarray, lo: float, hi: float, unit: str) -> None:
        v = np.atleast_1d(values)
        if np.any(v < lo) or np.any(v > hi):
            out.append(Rejection(name, f"{v.tolist()} outside [{lo}, {hi}] {unit}"))

    bound("stiffness_n_m", cmd.stiffness_n_m, 0.0, MAX_STIFFNESS_N_M, "N/m")
    bound("rot_stiffness_nm_rad", cmd.rot_stiffness_nm_rad, 0.0, MAX_ROT_STIFFNESS_NM_RAD, "Nm/rad")
    bound("damping_ratio", np.array(cmd.damping_ratio), 0.0, MAX_DAMPING_RATIO, "")
    speed = float(np.linalg.norm(cmd.velocity_m_s))
    if speed > MAX_SPEED_M_S:
        out.append(Rejection("velocity_m_s", f"speed {speed:.3g} m/s above {MAX_SPEED_M_S} m/s"))
    peak = np.array(cmd.force_n, dtype=float)
    peak[cmd.profile_axis] += cmd.profile_f_max_n
    if float(np.linalg.norm(peak)) > MAX_FORCE_N or float(np.linalg.norm(cmd.force_n)) > MAX_FORCE_N:
        out.append(Rejection("force_n", f"peak feed-forward force above {MAX_FORCE_N} N"))
    if cmd.profile not in PROFILES:
        out.append(Rejection("profile", f"{cmd.profile!r} is not one of {PROFILES}"))
    elif cmd.profile != "constant" and not MIN_RISE_TIME_S <= cmd.profile_t_rise_s <= MAX_RISE_TIME_S:
        out.append(
            Rejection(
                "profile_t_rise_s",
                f"{cmd.profile_t_rise_s} outside [{MIN_RISE_TIME_S}, {MAX_RISE_TIME_S}] s",
            )
        )
    for name in ("frame_quat_wxyz", "target_quat_wxyz"):
        n = float(np.linalg.norm(getattr(cmd, name)))
        if abs(n - 1.0) > QUAT_NORM_TOLERANCE:
            out.append(Rejection(name, f"norm {n:.6g} is not 1"))
    if not out:
        target = cmd.frame_pos_m + quat_to_mat(cmd.frame_quat_wxyz) @ cmd.target_pos_m
        reach = float(np.linalg.norm(target - base_pos_m))
        if reach > PANDA_REACH_M:
            out.append(Rejection("target_pos_m", f"{reach:.3f} m from the base, beyond {PANDA_REACH_M} m"))
    return out


@dataclass(frozen=True)
class Prepared:
    """A command checked and resolved into the loop's terms, ready to switch to.

    Everything that does not depend on the instant of the switch is computed
    here, when the command arrives, so that a reflex firing on an event costs
    the loop a few microseconds (``ArmController.switch``), not a check.
    Read-only: one ``Prepared`` may be switched to more than once.
    """

    cmd: MPCommand
    setpoint: ImpedanceSetpoint  # target, orientation, object frame and gains (unflipped grasp)
    flipped_rot: np.ndarray  # (3, 3) the same grasp turned half a turn about z
    velocity_world: np.ndarray | None  # (3,) [m/s], None: a fixed target
    force_obj: np.ndarray  # (3,) constant feed-forward, object frame [N]
    force_world: np.ndarray  # (3,) the same in the world [N]
    profile_world: np.ndarray  # (3,) the profile's axis in the world


def prepare(cmd: MPCommand, base_pos_m: np.ndarray) -> tuple[Prepared | None, list[Rejection]]:
    """``cmd`` resolved for an arm based at ``base_pos_m``, or None and every limit it breaks."""
    problems = check_command(cmd, base_pos_m)
    if problems:
        return None, problems
    frame_rot = quat_to_mat(cmd.frame_quat_wxyz)
    target_rot = frame_rot @ quat_to_mat(cmd.target_quat_wxyz)
    v = frame_rot @ np.asarray(cmd.velocity_m_s, dtype=float)
    sp = ImpedanceSetpoint.make(
        cmd.frame_pos_m + frame_rot @ cmd.target_pos_m,
        target_rot,
        frame_rot,
        cmd.stiffness_n_m,
        cmd.rot_stiffness_nm_rad,
        float(cmd.damping_ratio),
    )
    force_obj = np.array(cmd.force_n, dtype=float)
    ready = Prepared(
        cmd=cmd,
        setpoint=sp,
        flipped_rot=sp.rot @ _FLIP_Z,
        velocity_world=v if np.any(v) else None,
        force_obj=force_obj,
        force_world=frame_rot @ force_obj,
        profile_world=frame_rot[:, cmd.profile_axis].copy(),
    )
    for a in (
        sp.pos_m,
        sp.rot,
        sp.frame6,
        sp.stiffness_world,
        sp.damping_world,
        ready.flipped_rot,
        v,
        force_obj,
        ready.force_world,
        ready.profile_world,
    ):
        a.setflags(write=False)
    return ready, []


class ArmController:
    """One arm's 1 kHz loop state.

    Args:
        base_pos_m: (3,) the arm's base position (for the reach check).
        q_rest: (7,) nullspace rest posture [rad].
    """

    def __init__(self, base_pos_m: np.ndarray, q_rest: np.ndarray) -> None:
        self.base_pos_m = np.asarray(base_pos_m, dtype=float)
        self.q_rest = np.asarray(q_rest, dtype=float).copy()
        self.cmd: MPCommand | None = None
        self.mp_id = 0
        self.commander = ""
        self._sp: ImpedanceSetpoint | None = None
        self._t0 = 0.0
        self._frame_rot = np.eye(3)
        self._target = np.zeros(3)
        self._ff_world = np.zeros(6)
        self._force_obj = np.zeros(3)
        self._force_world = np.zeros(3)  # _force_obj in the world
        self._profile_world = np.zeros(3)  # the profile's axis in the world
        self._velocity_world: np.ndarray | None = None
        self.spring_n = 0.0  # norm of the spring force |K (x_d - x)| at the last tick [N]
        self.pushing = False  # the set-point in force has a feed-forward force or profile

    # ------------------------------------------------------------- set-points
    def hold(self, pos_m: np.ndarray, rot: np.ndarray) -> None:
        """Stop pushing and hold the current pose (no feed-forward, stiff)."""
        self.cmd = None
        self.mp_id = 0
        self._frame_rot = np.eye(3)
        self._target = np.asarray(pos_m, dtype=float).copy()
        self._ff_world = np.zeros(6)
        self._force_obj = np.zeros(3)
        self._force_world = np.zeros(3)
        self._velocity_world = None
        self.pushing = False
        self._sp = ImpedanceSetpoint.make(
            self._target,
            rot,
            self._frame_rot,
            np.full(3, HOLD_STIFFNESS_N_M),
            np.full(3, HOLD_ROT_STIFFNESS_NM_RAD),
            1.0,
        )

    def target_jump_m(self, ready: Prepared, pos_m: np.ndarray) -> float:
        """How far ``ready``'s target lies from the hand at ``pos_m`` [m]."""
        return float(np.linalg.norm(ready.setpoint.pos_m - pos_m))

    @property
    def holding(self) -> bool:
        return self.cmd is None

    def accept(self, cmd: MPCommand, now_s: float, rot_now: np.ndarray) -> list[Rejection]:
        """Apply ``cmd`` from now on, or return why not (the old set-point stays)."""
        ready, problems = prepare(cmd, self.base_pos_m)
        if ready is not None:
            self.switch(ready, now_s, rot_now)
        return problems

    def switch(self, ready: Prepared, now_s: float, rot_now: np.ndarray) -> None:
        """Apply a prepared set-point from now on: a few microseconds, no checks left."""
        cmd, sp = ready.cmd, ready.setpoint
        # Of the two equivalent grasps, aim for the one nearer the hand now.
        target_rot = sp.rot
        # trace(A^T R) = vdot(A, R): how near A is to the hand's orientation now.
        if np.vdot(ready.flipped_rot, rot_now) > np.vdot(target_rot, rot_now):
            target_rot = ready.flipped_rot
        self.cmd = cmd
        self._force_obj = ready.force_obj
        self._force_world = ready.force_world
        self._profile_world = ready.profile_world
        self._velocity_world = ready.velocity_world
        self.mp_id = cmd.mp_id
        self.commander = cmd.commander
        self.pushing = bool(np.any(ready.force_obj) or cmd.profile_f_max_n)
        self._t0 = now_s
        self._frame_rot = sp.frame_rot
        self._target = sp.pos_m  # read-only: the velocity moves it by rebinding
        # The prepared arrays are shared, never written; pos_m and the force are per switch.
        self._sp = ImpedanceSetpoint(
            pos_m=sp.pos_m.copy(),
            rot=target_rot,
            frame6=sp.frame6,
            force_world_n=np.zeros(3),
            stiffness_world=sp.stiffness_world,
            damping_world=sp.damping_world,
        )

    # ------------------------------------------------------------------ ticks
    def feedforward_obj(self, now_s: float) -> np.ndarray:
        """Feed-forward force (3,) in the object frame at ``now_s`` [N]."""
        cmd = self.cmd
        if cmd is None:
            return np.zeros(3)
        f = self._force_obj.copy()
        if cmd.profile_f_max_n:
            f[cmd.profile_axis] += self._profile_n(now_s)
        return f

    def _profile_n(self, now_s: float) -> float:
        """The profile's force at ``now_s`` [N], along its axis (0 without a command or profile)."""
        cmd = self.cmd
        if cmd is None or not cmd.profile_f_max_n:
            return 0.0
        return cmd.profile_f_max_n * profile_fraction(cmd.profile, now_s - self._t0, cmd.profile_t_rise_s)

    def torques(self, now_s: float, dt_s: float, kin: ArmKinematics) -> np.ndarray:
        """Joint torques (7,) for this tick; also updates ``ff_wrench_world``."""
        sp = self.advance(now_s, dt_s, kin.pos_m, kin.rot)
        wrench = task_wrench(sp, kin.pos_m, kin.rot, kin.twist)
        return joint_torques(kin.jac, kin.jac_pinv_t, wrench, kin.q, kin.dq, self.q_rest, kin.bias)

    def advance(self, now_s: float, dt_s: float, pos_m: np.ndarray, rot: np.ndarray) -> ImpedanceSetpoint:
        """The set-point in force this tick, moved on to ``now_s``: its target, feed-forward and gains.

        Moves a velocity set-point's target by one tick (``dt_s``, never more than
        ``MAX_TARGET_LEAD_M`` ahead of the hand at ``pos_m``), evaluates the force
        profile, and updates ``spring_n`` and ``ff_wrench_world``. The sim's law turns it
        into torques (:meth:`torques`); a real arm's bridge hands it to the robot's own
        impedance loop. The returned object is the controller's own: read it, do not keep it.
        """
        if self._sp is None:
            self.hold(pos_m, rot)
        sp = self._sp
        assert sp is not None
        if self._velocity_world is not None:
            step = self._velocity_world * dt_s
            nxt = self._target + step
            lead = nxt - pos_m
            if float(lead @ lead) <= MAX_TARGET_LEAD_M**2 or float(lead @ step) < 0.0:
                self._target = nxt
        # feedforward_obj(now_s) in the world, from the parts prepare() rotated
        f_world = self._force_world
        if profile_n := self._profile_n(now_s):
            f_world = f_world + self._profile_world * profile_n
        # Updated in place: no allocation per tick.
        sp.pos_m[:] = self._target
        sp.force_world_n[:] = f_world
        self._ff_world[:3] = f_world
        spring = sp.stiffness_world[:3, :3] @ (self._target - pos_m)
        self.spring_n = math.sqrt(float(spring @ spring))
        return sp

    @property
    def ff_wrench_world(self) -> np.ndarray:
        """The feed-forward wrench (6,) applied at the last tick, world frame."""
        return self._ff_world.copy()
