"""The robot-independent side of the real-arm bridge: MP set-points and safety on one arm's robot state.

``clipfix-arm`` (``services.arm.node``) connects one real Panda/FR3 through a
libfranka binding. The robot runs a Cartesian impedance law in its own 1 kHz
control thread; this module decides, for every robot state the binding hands
over, what that law must track and what goes out on the bus:

- each robot state becomes an ``ArmState`` (libfranka's own ``RobotState``
  fields, ``O_F_ext_hat_K`` included; the pose and wrenches turned from the
  robot's base frame into the cell's world frame by ``BasePose``);
- ``MPCommand``s are checked and resolved as the sim does (``sim.robot.prepare``)
  and held by the same ``sim.robot.ArmController`` (velocity targets, force
  profiles, hold), with reflexes armed on estimator events (``sim.reflex``);
- the sim's limits and watchdogs (``sim.safety.SafetyMonitor``) hold the arm,
  and a commander whose liveliness token goes, or never comes, loses its arm
  to a hold;
- the set-point in force becomes a ``Reference``: target pose, 6x6 stiffness
  and damping, and the feed-forward wrench, which the binding's impedance
  motion takes as a task-space acceleration (:func:`wrench_as_acceleration`).

Time is the robot's own clock (``RobotState.time``, one millisecond a control
cycle): ``seq`` is its cycle count and ``stamp_ns`` its time, so a gap in the
states the bridge saw shows as a gap in ``seq``. Nothing here imports the
binding or the bus: ``tests/unit/test_arm_control.py`` drives it with made-up
robot states.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from common.errors import ConfigError, MessageError
from common.wire.messages import ArmState, ContactEvent, MPCommand
from sim.reflex import Reflexes
from sim.robot import ArmController, Prepared, prepare
from sim.safety import SafetyLimits, SafetyMonitor, Violation

# A commander whose liveliness token has not been seen this long after its first
# accepted command is taken as gone [s] (the sim's rule, ``COMMANDER_GRACE_S``).
COMMANDER_GRACE_S = 0.5
# control_command_success_rate is libfranka's own (over its last 100 commands).
CONTROL_PERIOD_S = 0.001


class RobotSample(NamedTuple):
    """One robot state as the binding reports it, in the robot's base frame (libfranka names).

    ``jacobian`` and ``mass`` come from the robot's own model at ``q``: the bridge
    needs them to pass a feed-forward wrench to a motion that takes an
    acceleration, and to report the hand's twist.
    """

    time_ms: int  # RobotState.time: the robot's clock, one tick a control cycle [ms]
    q: np.ndarray  # (7,) [rad]
    dq: np.ndarray  # (7,) [rad/s]
    tau_J: np.ndarray  # (7,) measured link-side joint torques [Nm]
    O_T_EE: np.ndarray  # (4, 4) hand pose in the base frame
    O_F_ext_hat_K: np.ndarray  # (6,) estimated external wrench, base frame [N, Nm]
    control_command_success_rate: float
    jacobian: np.ndarray  # (6, 7) zero Jacobian of the end effector, base frame
    mass: np.ndarray  # (7, 7) joint-space inertia [kg m^2]


@dataclass(frozen=True)
class BasePose:
    """Where the robot's base frame O sits in the cell's world: a position and a yaw.

    The commanders speak the world frame (``MPCommand`` targets, ``ArmState``);
    libfranka speaks the base frame. A Franka stands upright on its base, so a
    yaw about the vertical is the only rotation taken.
    """

    pos_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        values = (*self.pos_m, self.yaw_rad)
        if len(self.pos_m) != 3 or not all(math.isfinite(v) for v in values):
            raise ConfigError("base_pose", values, "must be three finite coordinates [m] and a finite yaw")
        if max(abs(v) for v in self.pos_m) > 10.0:
            raise ConfigError("base_pose", self.pos_m, "must lie within 10 m of the world origin")

    @property
    def rot(self) -> np.ndarray:
        """(3, 3) the base frame's axes in the world."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def pose_to_world(self, o_t_ee: np.ndarray) -> np.ndarray:
        """(4, 4) a base-frame pose in the world."""
        w = np.eye(4)
        w[:3, :3] = self.rot
        w[:3, 3] = self.pos_m
        return w @ o_t_ee

    def vector6_to_world(self, v: np.ndarray) -> np.ndarray:
        """(6,) a base-frame wrench or twist [linear, angular] in the world."""
        r = self.rot
        return np.concatenate([r @ v[:3], r @ v[3:]])

    def point_to_base(self, p_world: np.ndarray) -> np.ndarray:
        """(3,) a world point in the base frame."""
        return self.rot.T @ (np.asarray(p_world, dtype=float) - np.asarray(self.pos_m))

    def rot_to_base(self, r_world: np.ndarray) -> np.ndarray:
        """(3, 3) a world orientation in the base frame."""
        return self.rot.T @ r_world

    def matrix6_to_base(self, m_world: np.ndarray) -> np.ndarray:
        """(6, 6) a world-frame gain matrix in the base frame."""
        r6 = np.zeros((6, 6))
        r6[:3, :3] = self.rot
        r6[3:, 3:] = self.rot
        return r6.T @ m_world @ r6


@dataclass(frozen=True)
class Reference:
    """What the robot's impedance loop tracks from now on, in the robot's base frame."""

    target: np.ndarray  # (4, 4) hand pose set-point
    stiffness: np.ndarray  # (6, 6) [N/m, Nm/rad], symmetric positive semi-definite
    damping: np.ndarray  # (6, 6) [Ns/m, Nms/rad]
    wrench_ff: np.ndarray  # (6,) feed-forward wrench [N, Nm]
    acceleration: np.ndarray  # (6,) the same as the task-space acceleration Lambda^-1 F [m/s^2, rad/s^2]
    gains_changed: bool  # a new set-point was switched in: its gains must be sent


@dataclass(frozen=True)
class Status:
    """A report for the status key (``SimStatus``): what the bridge did or refused."""

    level: str
    code: str
    text: str
    field: str = ""
    mp_id: int = 0


@dataclass
class Counts:
    """What the 1 kHz path skipped instead of dying on it."""

    bad_samples: int = 0  # robot states with a non-finite value, or outside ArmState's bounds
    errors: int = 0  # ticks where something raised; the reference in force stays


def wrench_as_acceleration(jacobian: np.ndarray, mass: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """The task-space acceleration (6,) whose inertial feed-forward ``Lambda a`` is ``wrench``.

    ``Lambda = (J M^-1 J^T)^-1`` is the hand's apparent inertia, so ``a = J M^-1 J^T F``
    is exact (no inverse of Lambda needed) wherever J has full rank; an impedance law
    that adds ``Lambda(q) a`` then applies ``F`` at the ``q`` the model was taken at.

    Args:
        jacobian: (6, 7) zero Jacobian.
        mass: (7, 7) joint-space inertia.
        wrench: (6,) [N, Nm].
    """
    return jacobian @ np.linalg.solve(mass, jacobian.T @ wrench)


def sample_is_finite(s: RobotSample) -> bool:
    """Whether every number of ``s`` is finite (a bad sample is skipped, never acted on)."""
    arrays = (s.q, s.dq, s.tau_J, s.O_T_EE, s.O_F_ext_hat_K, s.jacobian, s.mass)
    return all(bool(np.all(np.isfinite(a))) for a in arrays) and math.isfinite(s.control_command_success_rate)


@dataclass
class _Commanders:
    """Commanders' liveliness: tokens seen, tokens lost, and who commanded without one (thread-safe)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: set[str] = field(default_factory=set)
    lost: list[str] = field(default_factory=list)
    first_cmd_wall_s: dict[str, float] = field(default_factory=dict)


class BridgeCore:
    """One arm's set-points, reflexes and safety over its robot states (see the module docstring).

    Args:
        arm: the arm's name on the bus (``left``, ``right``).
        limits: the sim's limits and watchdogs.
        base: the robot's base in the world.
        epoch: this bridge's epoch in every ``ArmState`` (never 0).
    """

    def __init__(self, arm: str, limits: SafetyLimits, base: BasePose, epoch: int) -> None:
        if epoch <= 0:
            raise ConfigError("epoch", epoch, "must be a positive integer")
        self.arm = arm
        self.base = base
        self.epoch = epoch
        self.safety = SafetyMonitor((arm,), limits, CONTROL_PERIOD_S)
        self.reflexes: Reflexes[Prepared] = Reflexes()
        self.controller: ArmController | None = None  # made at the first sample: its rest posture is q
        self.counts = Counts()
        self._cmds: list[MPCommand] = []
        self._events: list[ContactEvent] = []
        self._inbox_lock = threading.Lock()
        self._commanders = _Commanders()
        self._now_s = 0.0
        self._last: RobotSample | None = None
        self._gains_changed = True
        self.grasping = False  # the gripper holds something (set by whoever drives it)

    # ------------------------------------------------------------ what comes in (any thread)
    def command(self, cmd: MPCommand) -> None:
        """An ``MPCommand`` for this arm came in; the next tick takes it."""
        with self._inbox_lock:
            self._cmds.append(cmd)

    def event(self, event: ContactEvent) -> None:
        """A contact event came in; the next tick fires the reflexes it names."""
        with self._inbox_lock:
            self._events.append(event)

    def renewed(self, commander: str) -> None:
        """``commander`` renewed its set-points (``SetpointRenewal``)."""
        self.safety.heard(commander, self._now_s)

    def indicators(self, stamp_ns: int) -> None:
        """The estimator's indicators of the tick at ``stamp_ns`` came in; a stamp ahead counts as now."""
        self.safety.indicators(min(stamp_ns * 1e-9, self._now_s))

    def commander_token(self, name: str, alive: bool) -> None:
        """A commander's liveliness token came (True) or went (False)."""
        c = self._commanders
        with c.lock:
            if alive:
                c.alive.add(name)
            else:
                c.alive.discard(name)
                c.lost.append(name)

    # ------------------------------------------------------------------ the tick
    def tick(
        self, s: RobotSample, wall_s: float | None = None
    ) -> tuple[ArmState | None, Reference | None, list[Status]]:
        """Take one robot state: the state to publish, the reference to track, and the reports.

        A sample with a non-finite value is counted and skipped (None, None): the
        robot's loop goes on with the reference in force. A state ``ArmState``
        refuses (a value out of its bounds) is counted and not published, and the
        reference still follows. ``wall_s`` is ``time.monotonic()`` (the commanders'
        grace period is wall time).
        """
        if not sample_is_finite(s):
            self.counts.bad_samples += 1
            return None, None, []
        wall = time.monotonic() if wall_s is None else wall_s
        self._now_s = s.time_ms * 1e-3
        out: list[Status] = []
        pose_w = self.base.pose_to_world(s.O_T_EE)
        pos_w, rot_w = pose_w[:3, 3], pose_w[:3, :3]
        if self.controller is None:
            self.controller = ArmController(np.asarray(self.base.pos_m, dtype=float), s.q)
            self.controller.hold(pos_w, rot_w)
        ctl = self.controller
        dt = CONTROL_PERIOD_S if self._last is None else max(0.0, (s.time_ms - self._last.time_ms) * 1e-3)
        self._last = s
        self._take_inputs(pos_w, rot_w, wall, out)
        sp = ctl.advance(self._now_s, dt, pos_w, rot_w)
        f_ext_w = self.base.vector6_to_world(s.O_F_ext_hat_K)
        if not ctl.holding:
            f0, f1, f2 = f_ext_w[:3].tolist()
            v = self.safety.tick(
                self.arm,
                self._now_s,
                external_n=math.sqrt(f0 * f0 + f1 * f1 + f2 * f2),
                spring_n=ctl.spring_n,
                pushing=ctl.pushing,
                commander=ctl.commander,
                reflex_armed=self.reflexes.armed(self.arm) is not None,
            )
            if v is not None:
                self._violated(v, out)
                sp = ctl.advance(self._now_s, 0.0, pos_w, rot_w)
        try:
            state: ArmState | None = self._state(s, pose_w, f_ext_w)
        except MessageError:
            self.counts.bad_samples += 1
            state = None
        target = np.eye(4)
        target[:3, :3] = self.base.rot_to_base(sp.rot)
        target[:3, 3] = self.base.point_to_base(sp.pos_m)
        wrench_b = np.zeros(6)
        wrench_b[:3] = self.base.rot.T @ sp.force_world_n
        accel = wrench_as_acceleration(s.jacobian, s.mass, wrench_b) if wrench_b.any() else np.zeros(6)
        ref = Reference(
            target=target,
            stiffness=self.base.matrix6_to_base(sp.stiffness_world),
            damping=self.base.matrix6_to_base(sp.damping_world),
            wrench_ff=wrench_b,
            acceleration=accel,
            gains_changed=self._gains_changed,
        )
        self._gains_changed = False
        return state, ref, out

    def _state(self, s: RobotSample, pose_w: np.ndarray, f_ext_w: np.ndarray) -> ArmState:
        """The ``ArmState`` of sample ``s``: libfranka's fields, in the world frame.

        Raises:
            MessageError: a value is outside ``ArmState``'s bounds.
        """
        ctl = self.controller
        assert ctl is not None
        return ArmState.from_arrays(
            stamp_ns=s.time_ms * 1_000_000,
            seq=s.time_ms,
            arm=self.arm,
            q_rad=s.q,
            dq_rad_s=s.dq,
            tau_J_Nm=s.tau_J,
            O_T_EE=pose_w.reshape(16, order="F"),
            O_dP_EE=self.base.vector6_to_world(s.jacobian @ s.dq),
            O_F_ext_hat_K=f_ext_w,
            O_F_ff_K=ctl.ff_wrench_world,
            control_command_success_rate=min(1.0, max(0.0, s.control_command_success_rate)),
            mp_id=ctl.mp_id,
            grasping=self.grasping,
            epoch=self.epoch,
            wall_ns=time.monotonic_ns(),
        )

    # ---------------------------------------------------------------- internals
    def _take_inputs(self, pos_w: np.ndarray, rot_w: np.ndarray, wall_s: float, out: list[Status]) -> None:
        """Events first (their reflexes), then commander losses, then the tick's commands."""
        ctl = self.controller
        assert ctl is not None
        with self._inbox_lock:
            events, self._events = self._events, []
            cmds, self._cmds = self._cmds, []
        for reflex in self.reflexes.fire(events):
            if self._switch(reflex, pos_w, rot_w, out):
                out.append(
                    Status(
                        "info",
                        "reflex",
                        f"mp_id={reflex.cmd.mp_id} {reflex.cmd.mp_name!r} fired",
                        mp_id=reflex.cmd.mp_id,
                    )
                )
        self._check_commanders(wall_s, out)
        for cmd in cmds:
            if cmd.arm != self.arm:
                out.append(
                    Status(
                        "error",
                        "command_rejected",
                        f"sent to {self.arm} for {cmd.arm!r}",
                        field="arm",
                        mp_id=cmd.mp_id,
                    )
                )
                continue
            self.safety.heard(cmd.commander, self._now_s)
            ready, problems = prepare(cmd, ctl.base_pos_m)
            if ready is None:
                for p in problems:
                    out.append(
                        Status(
                            "error",
                            "command_rejected",
                            f"mp_id={cmd.mp_id}: {p.reason}",
                            field=p.field,
                            mp_id=cmd.mp_id,
                        )
                    )
                continue
            if cmd.trigger_detector:
                self.reflexes.arm(cmd, ready)
            else:
                self.reflexes.disarm(self.arm)
                if not self._switch(ready, pos_w, rot_w, out):
                    continue
            self._note_commander(cmd.commander, wall_s)

    def _switch(self, ready: Prepared, pos_w: np.ndarray, rot_w: np.ndarray, out: list[Status]) -> bool:
        """Switch ``ready`` in unless its target jumps too far (then hold); whether it was."""
        ctl = self.controller
        assert ctl is not None
        jump = ctl.target_jump_m(ready, pos_w)
        if (v := self.safety.switched(self.arm, jump, self._now_s)) is not None:
            self._violated(v, out)
            return False
        ctl.switch(ready, self._now_s, rot_w)
        self._gains_changed = True
        return True

    def _violated(self, v: Violation, out: list[Status]) -> None:
        ctl = self.controller
        assert ctl is not None
        during = f" in mp_id={ctl.cmd.mp_id} {ctl.cmd.mp_name!r}" if ctl.cmd is not None else ""
        self._hold(v.code, f"{v.text}{during}; holding", out, level="error")

    def _hold(self, code: str, text: str, out: list[Status], level: str = "warn") -> None:
        """Hold the hand where it is now (stiff, no feed-forward) and report why."""
        ctl = self.controller
        assert ctl is not None and self._last is not None
        pose_w = self.base.pose_to_world(self._last.O_T_EE)
        ctl.hold(pose_w[:3, 3], pose_w[:3, :3])
        ctl.commander = ""
        self.reflexes.disarm(self.arm)
        self._gains_changed = True
        out.append(Status(level, code, text))

    def _note_commander(self, commander: str, wall_s: float) -> None:
        c = self._commanders
        with c.lock:
            if commander not in c.alive and commander not in c.first_cmd_wall_s:
                c.first_cmd_wall_s[commander] = wall_s

    def _check_commanders(self, wall_s: float, out: list[Status]) -> None:
        """Hold the arm when the commander in force lost its token, or never showed one."""
        ctl = self.controller
        assert ctl is not None
        c = self._commanders
        with c.lock:
            lost, c.lost = c.lost, []
            late = []
            for name, t0 in list(c.first_cmd_wall_s.items()):
                if name in c.alive:
                    del c.first_cmd_wall_s[name]
                elif wall_s - t0 > COMMANDER_GRACE_S:
                    del c.first_cmd_wall_s[name]
                    late.append(name)
        for name in lost:
            if not ctl.holding and ctl.commander == name:
                self._hold("commander_lost", f"commander {name!r} disappeared; holding", out)
        for name in late:
            if not ctl.holding and ctl.commander == name:
                self._hold("commander_not_alive", f"commander {name!r} has no liveliness token", out)


def parse_base_pose(text: str) -> BasePose:
    """``X,Y,Z[,YAW_DEG]`` in the world [m, degrees] as a ``BasePose``.

    Raises:
        ConfigError: not three or four numbers, or out of range.
    """
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError("base_pose", text, "must be X,Y,Z[,YAW_DEG] in metres and degrees") from None
    if len(values) not in (3, 4):
        raise ConfigError("base_pose", text, "must be X,Y,Z[,YAW_DEG] in metres and degrees")
    yaw = math.radians(values[3]) if len(values) == 4 else 0.0
    return BasePose((values[0], values[1], values[2]), yaw)


__all__ = [
    "BasePose",
    "BridgeCore",
    "Counts",
    "Reference",
    "RobotSample",
    "Status",
    "parse_base_pose",
    "wrench_as_acceleration",
]
