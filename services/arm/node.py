"""The real-arm bridge: one Panda/FR3 through libfranka (franky) as the robot side of the FCI split.

It publishes the arm's ``ArmState`` at the robot's 1 kHz, straight from
libfranka's ``RobotState``, and applies ``MPCommand``s with the sim's rules
(``services.arm.control``): impedance set-points with feed-forward force and
profiles, reflexes armed on the estimator's events, the limits and watchdogs
of ``sim.safety``, and a hold when the commander goes.

The 1 kHz control law never runs in Python. franky's
``CartesianImpedanceTrackingMotion`` computes the torques in its C++ control
callback from a reference (pose, acceleration) and gains that Python writes
into wait-free buffers; the motion's per-cycle callback hands each
``RobotState`` to a Python thread of franky's own, off the control thread,
where this process publishes it and writes the next reference. A stalled
Python thread delays the reference, never the robot's cycle.

This module is the process: its arguments, taking control of the robot and
its gripper, the run. The bridge is ``services.arm.bridge``, the gripper's
thread ``services.arm.gripper``.

    clipfix-arm --robot 172.16.0.2 --arm left --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import secrets
import sys
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

from common.bus import add_bus_arguments
from common.cli import add_log_level, parser_from_doc
from common.errors import ConfigError
from common.node import Exit, Node, Running, Setup, add_cell_argument, run_node
from common.primitives import ARMS
from common.wire.keys import Keys
from common.wire.vocabulary import Role
from services.arm.bridge import EXIT_ROBOT, ArmBridge
from services.arm.control import BasePose, BridgeCore, parse_base_pose
from sim.safety import SafetyLimits, add_safety_arguments, safety_limits

__all__ = ["EXIT_ROBOT", "ArmBridge", "build_parser", "main"]

logger = logging.getLogger("clipfix.arm")

ROLE = Role.SIM  # the robot side of the split, whichever arm it drives: commanders wait for it
REALTIME = ("enforce", "ignore")


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-arm", __doc__)
    p.add_argument("--robot", required=True, help="the robot's FCI address (host name or IP)")
    p.add_argument("--arm", required=True, choices=ARMS, help="which arm of the cell this robot is")
    add_cell_argument(p)
    p.add_argument(
        "--base-pose",
        default="0,0,0",
        metavar="X,Y,Z[,YAW_DEG]",
        help="the robot's base in the cell's world frame [m, degrees about z] (default: 0,0,0: "
        "commands and states in the robot's own base frame)",
    )
    p.add_argument(
        "--realtime",
        choices=REALTIME,
        default="enforce",
        help="libfranka's real-time check: enforce (default: refuse to run without a real-time "
        "kernel, as on a real cell) or ignore (a simulator, a desktop kernel)",
    )
    p.add_argument("--no-gripper", action="store_true", help="do not connect the robot's gripper")
    p.add_argument(
        "--grasp-width-mm",
        type=float,
        default=5.0,
        help="the cable's diameter: a grasp holds when the fingers stop within 3 mm of it (default 5 mm)",
    )
    p.add_argument("--grasp-force-n", type=float, default=20.0, help="grasping force (default 20 N)")
    add_safety_arguments(p)
    add_log_level(p)
    add_bus_arguments(p, default_listen=(), default_connect=())
    return p


@dataclass
class _ArmSetup:
    """The bridge's limits and base, and the robot ``prepare`` takes control of."""

    limits: SafetyLimits
    base: BasePose
    franky: Any = None  # the franky module, imported in prepare
    robot: Any = None
    gripper: Any = None  # None: no gripper (--no-gripper, or none answered)


def configure(args: argparse.Namespace, keys: Keys) -> _ArmSetup:
    """Safety limits, base pose and grasp from the command line; refuses bad ones."""
    limits = safety_limits(args)
    base = parse_base_pose(args.base_pose)
    if not args.robot.strip():
        raise ConfigError("robot", args.robot, "must be the robot's FCI host name or address")
    if not 0.0 < args.grasp_width_mm <= 80.0:  # also refuses NaN
        raise ConfigError("grasp-width-mm", args.grasp_width_mm, "must be within (0, 80] mm")
    if not 0.0 < args.grasp_force_n <= 70.0:
        raise ConfigError("grasp-force-n", args.grasp_force_n, "must be within (0, 70] N")
    return _ArmSetup(limits, base)


def prepare(setup: Setup[_ArmSetup], stack: ExitStack) -> None:
    """Take control of the robot (and its gripper) before the bus; a robot that refuses: EXIT_ROBOT."""
    args, arm = setup.args, setup.config
    try:
        import franky
    except ImportError as exc:
        print(f"clipfix-arm: franky is not installed ({exc}); pip install 'clipfix[robot]'", file=sys.stderr)
        raise Exit(EXIT_ROBOT) from exc
    logger.info(
        "arm %s on robot %s, base %s, cell %s, bus %s, %s",
        args.arm,
        args.robot,
        arm.base,
        args.cell,
        setup.bus_config,
        arm.limits,
    )
    rt = franky.RealtimeConfig.Enforce if args.realtime == "enforce" else franky.RealtimeConfig.Ignore
    try:
        robot = franky.Robot(args.robot, realtime_config=rt)
        robot.recover_from_errors()
    except franky.Exception as exc:
        print(
            f"clipfix-arm: cannot take control of the robot at {args.robot}: {type(exc).__name__}: {exc}",
            file=sys.stderr,
        )
        raise Exit(EXIT_ROBOT) from exc
    arm.franky, arm.robot = franky, robot
    if not args.no_gripper:
        try:
            arm.gripper = franky.Gripper(args.robot)
        except franky.Exception as exc:
            logger.warning(
                "no gripper at %s (%s: %s); gripper commands will be refused",
                args.robot,
                type(exc).__name__,
                exc,
            )


def serve(run: Running[_ArmSetup]) -> int:
    """Bridge the robot and the bus until shutdown or a robot error; returns the bridge's exit status."""
    args, arm = run.args, run.config
    epoch = secrets.randbelow(2**63 - 1) + 1
    core = BridgeCore(args.arm, arm.limits, arm.base, epoch)
    bridge = ArmBridge(
        arm.franky,
        arm.robot,
        core,
        run.bus,
        run.keys,
        arm.gripper,
        args.grasp_width_mm * 1e-3,
        args.grasp_force_n,
    )
    run.alive(f"arm-{args.arm}")
    try:
        code = bridge.run(run.shutdown)
    finally:
        bridge.close()
    logger.info("safety peaks: %s", ", ".join(f"{k} {v:.3f}" for k, v in bridge.core.safety.peaks().items()))
    return code


def main(argv: list[str] | None = None) -> int:
    return run_node(Node("clipfix-arm", ROLE, build_parser(), configure, serve, prepare=prepare), argv)


if __name__ == "__main__":
    sys.exit(main())
