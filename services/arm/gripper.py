"""The real arm's gripper: franky's blocking gripper calls on a thread of their own, reported as the sim does.

Apart from the bridge because a grasp blocks for as long as the fingers move,
and the bridge's threads must never wait on it.
"""

from __future__ import annotations

import threading
from typing import Any

GRIPPER_SPEED_M_S = 0.05
GRASP_EPSILON_M = 0.003  # how far from the cable's width the fingers may stop for a grasp [m]


class GripperWorker:
    """Drives the robot's gripper from ``GripperCommand``s on a thread of its own (its calls block).

    The newest command wins: one that comes in while the fingers move waits, and
    replaces any other waiting. Reports as the sim does: ``gripper`` when done,
    ``grasp_failed`` when the fingers closed on nothing of the cable's width.

    Args:
        gripper: a connected ``franky.Gripper``.
        width_m: the cable's diameter: the fingers must stop within ``GRASP_EPSILON_M`` of it.
        force_n: the grasping force.
        report: where reports go (level, code, text).
        grasped: told whether the gripper now holds something.
    """

    def __init__(
        self,
        gripper: Any,
        width_m: float,
        force_n: float,
        report: Any,
        grasped: Any,
    ) -> None:
        self.gripper = gripper
        self.width_m = width_m
        self.force_n = force_n
        self._report = report
        self._grasped = grasped
        self._next: bool | None = None
        self._cv = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="gripper", daemon=True)
        self._thread.start()

    def command(self, grasp: bool) -> None:
        with self._cv:
            self._next = grasp
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._next is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                grasp, self._next = self._next, None
            try:
                if grasp:
                    ok = self.gripper.grasp(
                        self.width_m, GRIPPER_SPEED_M_S, self.force_n, GRASP_EPSILON_M, GRASP_EPSILON_M
                    )
                    self._grasped(bool(ok))
                    if ok:
                        self._report("info", "gripper", "grasp")
                    else:
                        self._report(
                            "warn", "grasp_failed", "the fingers closed on nothing of the cable's width"
                        )
                else:
                    self._grasped(False)
                    self.gripper.open(GRIPPER_SPEED_M_S)
                    self._report("info", "gripper", "release")
            except Exception as exc:  # noqa: BLE001  (a gripper error must not end the arm's stream)
                self._grasped(False)
                self._report("error", "gripper_error", f"{type(exc).__name__}: {exc}")

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=1.0)
