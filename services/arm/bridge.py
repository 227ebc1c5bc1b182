"""The bus side of one bridged arm: subscriptions in, franky's per-cycle state through the core, states out.

``ArmBridge`` owns the franky impedance motion and what runs on franky's
callback thread; ``services.arm.node`` is the process around it (arguments,
taking control of the robot, the run).
"""

from __future__ import annotations

import logging
import time
from typing import Any

import msgpack
import numpy as np

from common.bus import Bus, Shutdown
from common.errors import ClipFixError
from common.throttle import ThrottledLog
from common.wire.keys import Keys
from common.wire.messages import (
    DETECTORS,
    ContactEvent,
    GripperCommand,
    MPCommand,
    SetpointRenewal,
    SimStatus,
)
from common.wire.vocabulary import Role
from services.arm.control import BridgeCore, Reference, RobotSample, Status
from services.arm.gripper import GripperWorker
from sim.impedance import NULLSPACE_STIFFNESS
from sim.robot import HOLD_ROT_STIFFNESS_NM_RAD, HOLD_STIFFNESS_N_M

logger = logging.getLogger("clipfix.arm")

COMMANDER_ROLE = Role.COMMANDER
# The robot could not be reached, refused the connection, or stopped the motion (a
# reflex, a lost connection): the arm is held by the robot itself, the bridge exits.
EXIT_ROBOT = 3
# How fast franky's own loop blends in new gains [s]: the sim switches in one tick; a
# few ticks keep the commanded torque continuous on a real arm, on top of max_delta_tau.
GAINS_TIME_CONSTANT_S = 0.005
# franky's cap on the commanded torque's change per cycle [Nm]: libfranka refuses
# torque steps that break the robot's rate limits.
MAX_DELTA_TAU_NM = 1.0
# franky clips the pose error it feeds the spring [m]: the target-jump limit
# (10 cm) refuses larger steps before they get here.
ERROR_CLIP_M = 0.10
START_TIMEOUT_S = 10.0  # how long the motion may take to start [s]
POLL_S = 0.05  # how often the main thread checks the motion for an error [s]
STATS_PERIOD_S = 1.0
WORK_WINDOW = 1000  # cycles the stats' work percentiles cover


def _sample(state: Any, model: Any, frame: Any) -> RobotSample:
    """A franky ``RobotState`` as a ``RobotSample``, with the model's Jacobian and inertia at its q."""
    return RobotSample(
        time_ms=int(state.time.to_msec()),
        q=np.asarray(state.q, dtype=float),
        dq=np.asarray(state.dq, dtype=float),
        tau_J=np.asarray(state.tau_J, dtype=float),
        O_T_EE=np.asarray(state.O_T_EE.matrix, dtype=float),
        O_F_ext_hat_K=np.asarray(state.O_F_ext_hat_K, dtype=float),
        control_command_success_rate=float(state.control_command_success_rate),
        jacobian=np.asarray(model.zero_jacobian(frame, state), dtype=float),
        mass=np.asarray(model.mass(state), dtype=float),
    )


class ArmBridge:
    """The bus side of one bridged arm: subscriptions in, the tick on franky's callback thread, states out.

    Args:
        franky: the ``franky`` module (imported by :func:`main`, so that this module loads without it).
        robot: a connected ``franky.Robot``.
        core: the arm's set-points and safety.
        bus: an open bus.
        keys: the cell's keys.
        gripper: a connected ``franky.Gripper``, or None: gripper commands are refused.
        grasp_width_m: the cable's diameter, for the grasp.
        grasp_force_n: the grasping force.
    """

    def __init__(
        self,
        franky: Any,
        robot: Any,
        core: BridgeCore,
        bus: Bus,
        keys: Keys,
        gripper: Any = None,
        grasp_width_m: float = 0.005,
        grasp_force_n: float = 20.0,
    ) -> None:
        self.franky = franky
        self.robot = robot
        self.core = core
        self.bus = bus
        self.keys = keys
        self.arm = core.arm
        self._log = ThrottledLog(logger)
        self._model = robot.model
        self._frame = franky.Frame.EndEffector
        self._status_seq = 0
        self._last_time_ms = 0
        self.ticks = 0
        self.published = 0
        self.missed = 0  # robot cycles whose state never reached this thread (seq gaps)
        self._work = np.zeros(WORK_WINDOW)  # seconds the Python side took per cycle, a ring
        self._stats_wall = time.monotonic()
        self.gripper = (
            None
            if gripper is None
            else GripperWorker(
                gripper, grasp_width_m, grasp_force_n, self._gripper_report, self._set_grasping
            )
        )
        self._pub_state = bus.publisher(keys.arm_state(self.arm))
        self._pub_status = bus.publisher(keys.sim_status(), drop=True)
        self._subs = [
            bus.subscribe(keys.arm_command(self.arm), core.command, expect=MPCommand),
            bus.subscribe(keys.arm_renew(self.arm), self._on_renewal, expect=SetpointRenewal),
            bus.subscribe(keys.gripper_command(self.arm), self._on_gripper, expect=GripperCommand),
            bus.subscribe_raw(keys.estimator_indicators(), self._on_indicators, inline=True),
            bus.watch_alive(keys.alive_role(COMMANDER_ROLE), self._on_commander),
        ]
        self._subs += [
            bus.subscribe(keys.estimator_reflex(d), core.event, expect=ContactEvent) for d in DETECTORS
        ]
        q0 = np.asarray(robot.current_joint_state.position, dtype=float)
        self.motion = franky.CartesianImpedanceTrackingMotion(
            translational_stiffness=HOLD_STIFFNESS_N_M,
            rotational_stiffness=HOLD_ROT_STIFFNESS_NM_RAD,
            posture_task=franky.PostureTask(q0, NULLSPACE_STIFFNESS),
            max_delta_tau=MAX_DELTA_TAU_NM,
            translational_error_clip=np.full(3, ERROR_CLIP_M),
            gains_time_constant=GAINS_TIME_CONSTANT_S,
        )
        self.motion.set_reference(franky.CartesianReference(target=robot.current_pose.end_effector_pose))
        self.motion.register_callback(self._on_cycle)

    # ------------------------------------------------------------ bus threads
    def _on_renewal(self, msg: SetpointRenewal) -> None:
        self.core.renewed(msg.commander)

    def _on_gripper(self, msg: GripperCommand) -> None:
        self.core.renewed(msg.commander)  # heard from, as by the sim
        if self.gripper is None:
            self.status("warn", "gripper_unsupported", "this bridge drives no gripper; command ignored")
            return
        self.gripper.command(msg.grasp)

    def _gripper_report(self, level: str, code: str, text: str) -> None:
        self.status(level, code, text)

    def _set_grasping(self, grasping: bool) -> None:
        self.core.grasping = grasping

    def _on_commander(self, key: str, alive: bool) -> None:
        try:
            _, name = self.keys.alive_parts(key)
        except ClipFixError:
            return
        self.core.commander_token(name, alive)

    def _on_indicators(self, _key: str, data: bytes) -> None:
        """Inline: the estimator's indicators came in (the watchdog's input); only their stamp is read."""
        try:
            stamp = msgpack.unpackb(data).get("stamp_ns")
        except Exception:  # noqa: BLE001  (any bad payload: not the estimator speaking)
            return
        if isinstance(stamp, int) and not isinstance(stamp, bool):
            self.core.indicators(stamp)

    # --------------------------------------------------- franky's callback thread
    def _on_cycle(self, state: Any, _step: Any, _rel: Any, _abs: Any, _signal: Any) -> None:
        """One robot cycle's state, on franky's callback thread (not its control thread)."""
        t0 = time.perf_counter()
        try:
            self._tick(state)
        except Exception as exc:  # noqa: BLE001  (one bad cycle must not end the stream)
            self.core.counts.errors += 1
            self._log.warning("cycle", "cycle skipped: %s: %s", type(exc).__name__, exc)
        self._work[self.ticks % WORK_WINDOW] = time.perf_counter() - t0

    def _tick(self, state: Any) -> None:
        sample = _sample(state, self._model, self._frame)
        if sample.time_ms <= self._last_time_ms:
            return  # franky re-delivers no state; a clock that goes back is not this stream
        if self._last_time_ms:
            self.missed += sample.time_ms - self._last_time_ms - 1
        self._last_time_ms = sample.time_ms
        self.ticks += 1
        msg, ref, reports = self.core.tick(sample)
        if ref is not None:
            self._apply(ref)
        if msg is not None:
            self._pub_state.put(msg)
            self.published += 1
        for r in reports:
            self.report(r)
        now = time.monotonic()
        if now - self._stats_wall > STATS_PERIOD_S:
            self._stats_wall = now
            c = self.core.counts
            done = self._work[: min(self.ticks, WORK_WINDOW)]
            work = np.percentile(done, [50, 99]) * 1e6 if done.size else np.zeros(2)
            self.status(
                "info",
                "stats",
                f"ticks={self.ticks} published={self.published} missed={self.missed} "
                f"bad_samples={c.bad_samples} errors={c.errors} work_p50_us={work[0]:.0f} "
                f"work_p99_us={work[1]:.0f}",
            )

    def _apply(self, ref: Reference) -> None:
        """Hand ``ref`` to franky's impedance motion (its gains only when they changed)."""
        f = self.franky
        if ref.gains_changed:
            gains = f.CartesianImpedanceGains()
            gains.stiffness = 0.5 * (ref.stiffness + ref.stiffness.T)
            gains.damping = 0.5 * (ref.damping + ref.damping.T)
            self.motion.set_gains(gains)
        accel = None
        if ref.acceleration.any():
            accel = f.TwistAcceleration(ref.acceleration[:3], ref.acceleration[3:])
        self.motion.set_reference(
            f.CartesianReference(target=f.Affine(ref.target), target_acceleration=accel)
        )

    # --------------------------------------------------------------- outputs
    def report(self, r: Status) -> None:
        self.status(r.level, r.code, r.text, field=r.field, mp_id=r.mp_id)

    def status(self, level: str, code: str, text: str, *, field: str = "", mp_id: int = 0) -> None:
        """Log and publish a ``SimStatus`` for this arm (the key the sim reports on)."""
        self._status_seq += 1
        if level == "info":
            logger.info("%s %s: %s", code, self.arm, text)
        else:
            self._log.warning(code, "%s %s: %s", code, self.arm, text)
        self._pub_status.put(
            SimStatus(
                stamp_ns=self._last_time_ms * 1_000_000,
                seq=self._status_seq,
                level=level,
                code=code,
                arm=self.arm,
                field=field,
                message=text,
                mp_id=mp_id,
                wall_ns=time.monotonic_ns(),
            )
        )

    # ------------------------------------------------------------------ run
    def run(self, shutdown: Shutdown) -> int:
        """Start the motion and watch it until shutdown (0) or a robot error (``EXIT_ROBOT``)."""
        self.robot.move(self.motion, asynchronous=True)
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            while self.ticks == 0:  # the motion starts in franky's control thread
                if shutdown.wait(POLL_S) or time.monotonic() > deadline:
                    self.robot.poll_motion()  # raises the reason, if the robot gave one
                    self.status("error", "robot_error", "the motion did not start")
                    return EXIT_ROBOT
            self.status("info", "started", f"robot {self.robot.fci_hostname}, franky impedance tracking")
            while not shutdown.requested:
                # True once the motion has ended (franky's docstring says the opposite; its
                # code returns whether the motion finished), raising the robot's error if any.
                if self.robot.poll_motion():
                    self.status("error", "robot_error", "the robot ended the motion; the arm is the robot's")
                    return EXIT_ROBOT
                shutdown.wait(POLL_S)
        except self.franky.Exception as exc:
            # libfranka stopped the motion (a reflex, a lost connection): the robot holds
            # the arm itself; the bridge can no longer command it.
            self.status("error", "robot_error", f"{type(exc).__name__}: {exc}")
            return EXIT_ROBOT
        self._stop()
        return 0

    def _stop(self) -> None:
        """End the torque loop by franky's own stop: damp the arm to rest, then let it go idle."""
        try:
            self.robot.move(self.franky.TorqueStopMotion())
        except self.franky.Exception as exc:
            logger.warning("stopping the motion: %s: %s", type(exc).__name__, exc)
        self.status(
            "info",
            "stopped",
            f"after {self.ticks} robot cycles, {self.published} states, {self.missed} cycles missed",
        )

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        if self.gripper is not None:
            self.gripper.close()
