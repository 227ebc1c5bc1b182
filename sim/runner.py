"""One control tick of the whole cell: controllers in, physics, robot state out.

``CellRunner`` is the robot side of the FCI split without any bus: the sim
server, the physics tests and the benchmark drive the same object.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np

from common.wire.messages import MPCommand
from sim.physics import Cell
from sim.robot import ArmController, Prepared, Rejection, prepare

# control_command_success_rate is taken over this many recent ticks, as
# libfranka does over its last 100 commands.
SUCCESS_WINDOW_TICKS = 100


class ArmSnapshot(NamedTuple):
    """What one arm reports after a tick (libfranka RobotState names)."""

    q_rad: np.ndarray  # (7,)
    dq_rad_s: np.ndarray  # (7,)
    tau_J_Nm: np.ndarray  # (7,)
    O_T_EE: np.ndarray  # (4, 4)
    O_dP_EE: np.ndarray  # (6,)
    O_F_ext_hat_K: np.ndarray  # (6,)
    O_F_ff_K: np.ndarray  # (6,)
    control_command_success_rate: float
    mp_id: int
    grasping: bool


class CellRunner:
    """Drives a ``Cell`` one control period at a time."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.tick_count = 0
        self.controllers: dict[str, ArmController] = {}
        self._ok: dict[str, deque[bool]] = {}
        self._ok_count: dict[str, int] = {}
        for name, arm in cell.arms.items():
            ctl = ArmController(np.array(arm.spec.base_pos), cell.q(name))
            pos, rot = cell.ee_pose(name)
            ctl.hold(pos, rot)
            self.controllers[name] = ctl
            self._ok[name] = deque([True] * SUCCESS_WINDOW_TICKS, maxlen=SUCCESS_WINDOW_TICKS)
            self._ok_count[name] = SUCCESS_WINDOW_TICKS
        self._pose = np.tile(np.eye(4), (len(self.controllers), 1, 1))  # homogeneous, rewritten per tick
        self._tau = np.zeros((len(self.controllers), 7))  # this tick's torques, one row an arm

    @property
    def time_s(self) -> float:
        return self.cell.time_s

    def command(self, cmd: MPCommand) -> list[Rejection]:
        """Apply an MP set-point to its arm, or return why it was refused."""
        ready, problems = self.prepare(cmd)
        if ready is not None:
            self.switch(ready)
        return problems

    def prepare(self, cmd: MPCommand) -> tuple[Prepared | None, list[Rejection]]:
        """``cmd`` checked and resolved for :meth:`switch`, or None and why it was refused."""
        if cmd.arm not in self.controllers:
            return None, [Rejection("arm", f"{cmd.arm!r} is not one of {sorted(self.controllers)}")]
        return prepare(cmd, self.controllers[cmd.arm].base_pos_m)

    def switch(self, ready: Prepared) -> None:
        """Apply a prepared set-point to its arm from this tick on."""
        _, rot = self.cell.ee_pose(ready.cmd.arm)
        self.controllers[ready.cmd.arm].switch(ready, self.cell.time_s, rot)

    def hold(self, arm: str) -> None:
        """Stop pushing and hold the current pose."""
        pos, rot = self.cell.ee_pose(arm)
        self.controllers[arm].hold(pos, rot)

    def grasp(self, arm: str, close: bool) -> bool:
        """Close (True: False if there was no cable to take) or open the gripper."""
        if close:
            return self.cell.bind_grasp(arm)
        self.cell.release_grasp(arm)
        return True

    def tick(self) -> dict[str, ArmSnapshot]:
        """Compute torques from the current state, step the physics, report."""
        cell = self.cell
        now = cell.time_s
        dt = cell.scene.control_period_s
        tau = self._tau
        for i, (name, ctl) in enumerate(self.controllers.items()):
            tau[i] = ctl.torques(now, dt, cell.kinematics(name))
        for name, ok in zip(self.controllers, cell.apply_torques(tau), strict=True):
            window = self._ok[name]
            self._ok_count[name] += int(ok) - int(window[0])
            window.append(ok)
        cell.step()
        self.tick_count += 1
        return self._snapshots()

    def _snapshots(self) -> dict[str, ArmSnapshot]:
        """Every arm's report, from the cell's stacked arrays (one numpy call serves all arms)."""
        cell = self.cell
        kin = cell.kinematics_all()
        pose = self._pose
        pose[:, :3, :3] = kin.rot
        pose[:, :3, 3] = kin.pos_m
        poses = pose.copy()
        tau_j = cell.measured_torques()
        f_ext = cell.external_wrenches()
        return {
            name: ArmSnapshot(
                q_rad=kin.q[i],
                dq_rad_s=kin.dq[i],
                tau_J_Nm=tau_j[i],
                O_T_EE=poses[i],
                O_dP_EE=kin.twist[i],
                O_F_ext_hat_K=f_ext[i],
                O_F_ff_K=ctl.ff_wrench_world,
                control_command_success_rate=self._ok_count[name] / SUCCESS_WINDOW_TICKS,
                mp_id=ctl.mp_id,
                grasping=cell.grasping(name),
            )
            for i, (name, ctl) in enumerate(self.controllers.items())
        }
