"""Shape tracking between fixtures: the master carries the cable's end, the follower regrasps it.

The paths come from ``services.core.tracking``; the follower's grasp point from
the vision shape.
"""

from __future__ import annotations

import numpy as np

from common.frames import quat_to_mat
from common.primitives import object_coords
from common.setpoints import mp_command
from common.wire.messages import GripperCommand
from common.wire.vocabulary import MP
from services.core.tracking import (
    Frame,
    PlanError,
    check_path,
    follower_carry,
    follower_lift,
    follower_path,
    interpolate,
    master_path,
    point_along,
)
from services.supervisor.commander import COMMANDER
from services.supervisor.status import RunState
from services.supervisor.vision_check import VisionCheck


class ShapeTracking(VisionCheck):
    """The move from one fixture to the next."""

    def _tracking_frame(self, name: str) -> Frame:
        f = self.frames[name]
        return Frame(name, np.array(f.pos_m), quat_to_mat(f.quat_wxyz))

    def _stream(self, arm: str, waypoints: list[np.ndarray]) -> None:
        """Move one hand through ``waypoints`` (world), one set-point per ``config.track_period_s``."""
        start = self.link.hand(arm)
        step = self.config.track_speed_m_s * self.config.track_period_s
        self._set(mp=MP.TRACK)
        for target in interpolate(start, waypoints, step):
            self._put_track(arm, target)
            self._wait(self.config.track_period_s)
        last = waypoints[-1]
        self._until(
            lambda: float(np.linalg.norm(self.link.hand(arm) - last)) < self.config.arrived_m,
            self.config.track_arrive_s,
        )

    def _put_track(self, arm: str, target: np.ndarray) -> None:
        """One tracking set-point: ``arm``'s hand to ``target`` (world), stiff, no force."""
        frame = self.frame
        self._cmd[arm].put(
            mp_command(
                arm=arm, commander=COMMANDER, mp_id=self._next_context(MP.TRACK, 0), mp_name=MP.TRACK.value,
                frame_pos_m=frame.pos_m, frame_quat_wxyz=frame.quat_wxyz,
                target_pos_m=tuple(object_coords(frame, target)),
            )
        )  # fmt: skip
        self.link.count()

    def _gripper(self, arm: str, close: bool) -> None:
        self._grip[arm].put(
            GripperCommand(
                stamp_ns=int(self.link.sim_time() * 1e9), seq=self.mp_id, arm=arm,
                commander=COMMANDER, grasp=close,
            )
        )  # fmt: skip
        self.link.count()
        self._wait(self.config.grip_s)

    def track(self, frm: str, to: str) -> None:
        """Shape tracking from fixture ``frm`` (done) to ``to``: regrasp in front of ``to``."""
        self._set(state=RunState.TRACKING, fixture=to, iteration=0, zeta=(0,), mp=MP.TRACK)
        cfg = self.tracking
        a, b = self._tracking_frame(frm), self._tracking_frame(to)
        fixtures = [self._tracking_frame(n) for n in self.frames]
        self.frame = self.frames[to]
        follower_here = self.link.hand(self.follower)
        lift = follower_lift(follower_here, cfg)
        self._gripper(self.follower, False)
        self._stream(self.follower, lift)
        master_here = self.link.hand(self.master)
        path = master_path(master_here, a, b, cfg)
        check_path(master_here, path, lift[-1], fixtures, cfg, allowed=(frm, to))
        self._stream(self.master, path)
        self._wait(self.config.cable_settle_s)
        shape = self._fresh_shape()
        grasp = point_along(shape.points, cfg.span_m)
        follower_here = self.link.hand(self.follower)
        down = follower_path(follower_here, grasp, cfg)
        master_now = self.link.hand(self.master)
        check_path(follower_here, down, master_now, fixtures, cfg, allowed=(frm, to))
        self._stream(self.follower, down)
        with self.link.lock:
            self.link.grasp_failed = False
        self._gripper(self.follower, True)
        if self.link.grasp_failed:
            raise PlanError(f"the follower found no cable at {np.round(grasp, 3).tolist()}")
        carry = follower_carry(grasp, b, cfg)
        check_path(grasp, carry, master_now, fixtures, cfg, allowed=(frm, to))
        self._stream(self.follower, carry)
