"""clipfix-arm against franky-sim: a third party's FR3 simulator that speaks libfranka's protocol.

One ``franky-sim`` (MuJoCo backend) and one ``clipfix-arm --arm left`` for the
module, on loopback; the tests talk to the bridge over zenoh as a commander
would. franky-sim runs its robot's clock at whatever pace the machine allows
(a third of real time on a loaded 2-core VM), so nothing here asserts a rate or
a latency: counts, order, positions within tolerances, and status codes.
"""

from __future__ import annotations

import random
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from common.bus import BusConfig, ZenohBus
from common.renewal import Renewer
from common.setpoints import armed, mp_command
from common.wire.keys import Keys
from common.wire.messages import SKILL_DETECTOR, ArmState, ContactEvent, GripperCommand, MPCommand, SimStatus
from services.arm.node import EXIT_ROBOT
from services.launch.processes import Child, free_port, python_module, spawn
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S, wait_for

pytest.importorskip("franky", reason="franky-control is not installed (pip install -e '.[test]')")
pytest.importorskip("franky_sim", reason="franky-sim is not installed (pip install -e '.[test]')")

pytestmark = pytest.mark.e2e

CELL = "e2earm"
ARM = "left"
MIN_STATES = 200  # states a stream must deliver within STREAM_S, at any pace franky-sim keeps
STREAM_S = 2.0  # [s] wall
HOLD_TOLERANCE_M = 0.002  # how far a held hand may drift [m]
STEP_M = 0.03  # the set-point's step [m]
LIFT_M = 0.005  # how far the feed-forward alone must lift the hand [m]
REACH_TOLERANCE_M = 0.005  # how near the hand must come to the step's target [m]
REACH_TIMEOUT_S = 40.0  # wall time, however slowly franky-sim runs
STATUS_TIMEOUT_S = 30.0
PR_SET_PDEATHSIG = 1
FRANKY_SIM_PORT = 1337  # libfranka's command port, on the simulated robot's own loopback address


def _free_loopback_host() -> str:
    """A 127.x.y.z address whose libfranka port is free: franky-sim binds one robot to it."""
    for _ in range(50):
        host = f"127.{random.randint(1, 254)}.{random.randint(0, 254)}.{random.randint(1, 254)}"
        with socket.socket() as s:
            try:
                s.bind((host, FRANKY_SIM_PORT))
            except OSError:
                continue
            return host
    raise RuntimeError("no free loopback address for franky-sim")


def _world_command(commander: str, mp_id: int, name: str, target: np.ndarray) -> MPCommand:
    """A stiff set-point at ``target`` in the robot's base frame, the hand pointing down."""
    return mp_command(
        arm=ARM,
        commander=commander,
        mp_id=mp_id,
        mp_name=name,
        frame_pos_m=(0.0, 0.0, 0.0),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        target_pos_m=tuple(target.tolist()),
    )


def _franky_sim_argv(*args: str) -> list[str]:
    """``franky-sim ARGS`` that ends with this process, even one killed with SIGKILL.

    franky-sim does not ask Linux for a signal when its parent dies, as ClipFix's own
    processes do (``common.bus.Shutdown``): its launcher asks for it before handing over.
    """
    code = (
        "import ctypes, runpy, signal, sys; "
        f"ctypes.CDLL(None).prctl({PR_SET_PDEATHSIG}, int(signal.SIGTERM), 0, 0, 0); "
        f"sys.argv = ['franky-sim', *{list(args)!r}]; "
        "runpy.run_module('franky_sim.run_server', run_name='__main__')"
    )
    return [sys.executable, "-c", code]


@dataclass(repr=False)  # its lists hold thousands of states: a failure's report must not print them
class Bridged:
    """franky-sim, the bridge, and a bus session with every state and status it sent."""

    sim: Child
    arm: Child
    bus: ZenohBus
    keys: Keys
    states: list[ArmState]
    statuses: list[SimStatus]

    def latest(self) -> ArmState:
        wait_for(lambda: bool(self.states), PROCESS_START_TIMEOUT_S, "a state from the bridge")
        return self.states[-1]

    def hand(self) -> np.ndarray:
        return self.latest().O_T_EE[12:15].copy()

    def wait_status(self, codes: str | tuple[str, ...], after_seq: int) -> SimStatus:
        """The first status with one of ``codes`` published after status ``after_seq``."""
        wanted = (codes,) if isinstance(codes, str) else codes
        deadline = time.monotonic() + STATUS_TIMEOUT_S
        while time.monotonic() < deadline:
            found = next((s for s in self.statuses if s.code in wanted and s.seq > after_seq), None)
            if found is not None:
                return found
            time.sleep(0.005)
        pytest.fail(f"timed out after {STATUS_TIMEOUT_S} s waiting for status {wanted}:\n{self.log()}")

    def last_status_seq(self) -> int:
        return max((s.seq for s in self.statuses), default=0)

    def log(self) -> str:
        return "\n".join(self.arm.lines[-20:])


@pytest.fixture(scope="module")
def bridged() -> Iterator[Bridged]:
    host = _free_loopback_host()
    sim = spawn("franky-sim", _franky_sim_argv("--simulator", "mujoco", "--hostname", host), echo=None)
    try:
        wait_for(
            lambda: any("Connect to the server" in line for line in sim.lines) or not sim.alive(),
            PROCESS_START_TIMEOUT_S,
            "franky-sim to listen",
        )
        assert sim.alive(), "franky-sim did not start:\n" + "\n".join(sim.lines[-30:])
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        arm = spawn(
            "arm",
            python_module(
                "services.arm",
                "--robot",
                host,
                "--arm",
                ARM,
                "--realtime",
                "ignore",
                "--cell",
                CELL,
                "--listen",
                endpoint,
            ),
            echo=None,
        )
        keys = Keys(CELL)
        states: list[ArmState] = []
        statuses: list[SimStatus] = []
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            if not bus.wait_alive(keys.alive("sim", f"arm-{ARM}"), PROCESS_START_TIMEOUT_S):
                arm.stop()
                pytest.fail("the bridge never declared its token:\n" + "\n".join(arm.lines[-30:]))
            bus.subscribe(keys.arm_state(ARM), states.append, expect=ArmState)
            bus.subscribe(keys.sim_status(), statuses.append, expect=SimStatus)
            yield Bridged(sim, arm, bus, keys, states, statuses)
        code = arm.stop()
        assert code == 0, f"clipfix-arm exited with {code}:\n" + "\n".join(arm.lines[-30:])
    finally:
        sim.stop()


def test_the_bridge_streams_the_simulated_robots_state_as_arm_states(bridged: Bridged) -> None:
    start = len(bridged.states)
    time.sleep(STREAM_S)
    got = bridged.states[start:]
    assert len(got) >= MIN_STATES, f"{len(got)} states in {STREAM_S} s:\n{bridged.log()}"
    seqs = [s.seq for s in got]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), "seq must increase"
    # seq counts the robot's 1 ms cycles: its stamp is the same clock.
    assert all(s.stamp_ns == s.seq * 1_000_000 for s in got)
    assert len({s.epoch for s in got}) == 1 and got[0].epoch != 0
    for s in got:
        assert s.arm == ARM and s.mp_id == 0 and 0.0 <= s.control_command_success_rate <= 1.0
        pose = s.O_T_EE.reshape(4, 4, order="F")
        np.testing.assert_allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-3)
        assert np.allclose(pose[3], [0, 0, 0, 1])
        assert 0.2 < np.linalg.norm(pose[:3, 3]) < 0.9  # an FR3's hand, from its base
        # franky-sim estimates no external wrench: libfranka's field comes through as sent.
        assert np.all(s.O_F_ext_hat_K == 0.0)


def test_the_hand_holds_still_without_a_command(bridged: Bridged) -> None:
    before = bridged.hand()
    seq0 = bridged.latest().seq
    wait_for(lambda: bridged.latest().seq > seq0 + 500, REACH_TIMEOUT_S, "500 robot cycles")
    drift = float(np.linalg.norm(bridged.hand() - before))
    assert drift < HOLD_TOLERANCE_M, f"the hand drifted {drift * 1e3:.2f} mm"


def test_the_hand_follows_a_set_point_a_few_centimetres_away(bridged: Bridged) -> None:
    commander = "e2e-follow"
    token = bridged.bus.declare_alive(bridged.keys.alive("commander", commander))
    renewer = Renewer(bridged.bus, bridged.keys, commander, (ARM,)).start()
    try:
        start = bridged.hand()
        target = start + np.array([0.0, STEP_M, 0.0])
        cmd = mp_command(
            arm=ARM,
            commander=commander,
            mp_id=7,
            mp_name="step",
            frame_pos_m=(0.0, 0.0, 0.0),
            frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
            target_pos_m=tuple(target.tolist()),
        )
        bridged.bus.publisher(bridged.keys.arm_command(ARM), drop=False).put(cmd)

        def arrived() -> bool:
            s = bridged.latest()
            return s.mp_id == 7 and float(np.linalg.norm(s.O_T_EE[12:15] - target)) < REACH_TOLERANCE_M

        wait_for(arrived, REACH_TIMEOUT_S, f"the hand within {REACH_TOLERANCE_M * 1e3:g} mm of the target")
    finally:
        renewer.stop()
        token.undeclare()


def test_a_pushing_set_point_expires_into_a_hold_when_its_commander_stops_renewing(bridged: Bridged) -> None:
    commander = "e2e-silent"
    token = bridged.bus.declare_alive(bridged.keys.alive("commander", commander))
    try:
        after = bridged.last_status_seq()
        here = bridged.hand()
        # A 2 N push on a 2000 N/m spring: the hand moves a millimetre, and the set-point
        # lives only as long as its commander renews it, which this one never does.
        cmd = mp_command(
            arm=ARM,
            commander=commander,
            mp_id=8,
            mp_name="push",
            frame_pos_m=(0.0, 0.0, 0.0),
            frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
            target_pos_m=tuple(here.tolist()),
            force_n=(0.0, 0.0, 2.0),
        )
        bridged.bus.publisher(bridged.keys.arm_command(ARM), drop=False).put(cmd)
        wait_for(lambda: bridged.latest().mp_id == 8, REACH_TIMEOUT_S, "the push in force")
        status = bridged.wait_status("setpoint_expired", after)
        assert status.arm == ARM and status.level == "error"
        wait_for(lambda: bridged.latest().mp_id == 0, REACH_TIMEOUT_S, "the hold in force")
        held = bridged.hand()
        seq0 = bridged.latest().seq
        wait_for(lambda: bridged.latest().seq > seq0 + 300, REACH_TIMEOUT_S, "300 robot cycles")
        assert float(np.linalg.norm(bridged.hand() - held)) < HOLD_TOLERANCE_M
        assert float(np.linalg.norm(held - here)) < REACH_TOLERANCE_M
    finally:
        token.undeclare()


def test_the_arm_holds_when_its_commanders_token_goes(bridged: Bridged) -> None:
    commander = "e2e-vanishing"
    token = bridged.bus.declare_alive(bridged.keys.alive("commander", commander))
    renewer = Renewer(bridged.bus, bridged.keys, commander, (ARM,)).start()
    after = bridged.last_status_seq()
    here = bridged.hand()
    cmd = mp_command(
        arm=ARM,
        commander=commander,
        mp_id=9,
        mp_name="hold-here",
        frame_pos_m=(0.0, 0.0, 0.0),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
        target_pos_m=here + np.array([0.0, 0.0, 0.01]),
    )
    bridged.bus.publisher(bridged.keys.arm_command(ARM), drop=False).put(cmd)
    wait_for(lambda: bridged.latest().mp_id == 9, REACH_TIMEOUT_S, "the set-point in force")
    renewer.stop()
    token.undeclare()
    status = bridged.wait_status("commander_lost", after)
    assert status.arm == ARM
    wait_for(lambda: bridged.latest().mp_id == 0, REACH_TIMEOUT_S, "the hold in force")
    held = bridged.hand()
    seq0 = bridged.latest().seq
    wait_for(lambda: bridged.latest().seq > seq0 + 300, REACH_TIMEOUT_S, "300 robot cycles")
    assert float(np.linalg.norm(bridged.hand() - held)) < HOLD_TOLERANCE_M


def test_a_feed_forward_force_pushes_the_hand_along_a_free_axis(bridged: Bridged) -> None:
    commander = "e2e-push"
    token = bridged.bus.declare_alive(bridged.keys.alive("commander", commander))
    renewer = Renewer(bridged.bus, bridged.keys, commander, (ARM,)).start()
    try:
        here = bridged.hand()
        # No spring along z: only the 3 N feed-forward (franky takes it as the acceleration
        # Lambda^-1 F) moves the hand up, slowly: franky-sim's joint friction takes most of
        # it (about 1 mm/s of robot time).
        cmd = mp_command(
            arm=ARM,
            commander=commander,
            mp_id=10,
            mp_name="lift",
            frame_pos_m=(0.0, 0.0, 0.0),
            frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
            target_pos_m=tuple(here.tolist()),
            stiffness_n_m=(2000.0, 2000.0, 0.0),
            force_n=(0.0, 0.0, 3.0),
        )
        pub = bridged.bus.publisher(bridged.keys.arm_command(ARM), drop=False)
        pub.put(cmd)
        wait_for(lambda: bridged.hand()[2] > here[2] + LIFT_M, REACH_TIMEOUT_S, "the hand lifted")
        s = bridged.latest()
        assert s.mp_id == 10
        np.testing.assert_allclose(s.O_F_ff_K, [0.0, 0.0, 3.0, 0.0, 0.0, 0.0], atol=1e-9)
        assert (
            abs(s.O_T_EE[12] - here[0]) < REACH_TOLERANCE_M
            and abs(s.O_T_EE[13] - here[1]) < REACH_TOLERANCE_M
        )
        pub.put(
            mp_command(
                arm=ARM,
                commander=commander,
                mp_id=11,
                mp_name="stay",
                frame_pos_m=(0.0, 0.0, 0.0),
                frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
                target_pos_m=tuple(bridged.hand().tolist()),
            )
        )
        wait_for(lambda: bridged.latest().mp_id == 11, REACH_TIMEOUT_S, "the stay set-point")
    finally:
        renewer.stop()
        token.undeclare()


def test_an_armed_set_point_fires_on_the_estimators_event(bridged: Bridged) -> None:
    commander = "e2e-reflex"
    token = bridged.bus.declare_alive(bridged.keys.alive("commander", commander))
    renewer = Renewer(bridged.bus, bridged.keys, commander, (ARM,)).start()
    try:
        after = bridged.last_status_seq()
        here = bridged.hand()
        pub = bridged.bus.publisher(bridged.keys.arm_command(ARM), drop=False)
        pub.put(_world_command(commander, 12, "wait", here))
        react = _world_command(commander, 13, "react", here + np.array([0.0, 0.0, 0.01]))
        pub.put(armed(react, SKILL_DETECTOR, 3, (0, 1)))
        wait_for(lambda: bridged.latest().mp_id == 12, REACH_TIMEOUT_S, "the waiting set-point")
        event = ContactEvent.from_arrays(
            stamp_ns=bridged.latest().stamp_ns,
            seq=1,
            mp_id=12,
            attempt=3,
            fixture="P4",
            detector=SKILL_DETECTOR,
            state=1,
            zeta=np.array([0.0, 1.0]),
            zeta_t_s=np.array([0.0, 0.1]),
            wall_ns=time.monotonic_ns(),
        )
        bridged.bus.publisher(bridged.keys.estimator_reflex(SKILL_DETECTOR), drop=False).put(event)
        status = bridged.wait_status("reflex", after)
        assert status.mp_id == 13
        wait_for(lambda: bridged.latest().mp_id == 13, REACH_TIMEOUT_S, "the fired set-point in force")
    finally:
        renewer.stop()
        token.undeclare()


def test_the_gripper_grasps_and_releases_and_the_state_says_whether_it_holds(bridged: Bridged) -> None:
    commander = "e2e-gripper"
    pub = bridged.bus.publisher(bridged.keys.gripper_command(ARM), drop=False)
    after = bridged.last_status_seq()
    pub.put(GripperCommand(stamp_ns=0, seq=1, arm=ARM, commander=commander, grasp=True))
    # franky-sim's fingers stop a little short of closed with nothing between them, which
    # counts as holding a cable of the default 5 mm: either answer is the gripper's.
    done = bridged.wait_status(("gripper", "grasp_failed"), after)
    holds = done.code == "gripper"
    wait_for(lambda: bridged.latest().grasping == holds, REACH_TIMEOUT_S, f"grasping={holds} in the state")
    after = bridged.last_status_seq()
    pub.put(GripperCommand(stamp_ns=0, seq=2, arm=ARM, commander=commander, grasp=False))
    assert bridged.wait_status("gripper", after).message == "release"
    wait_for(lambda: not bridged.latest().grasping, REACH_TIMEOUT_S, "grasping=False in the state")


def test_the_bridge_refuses_a_robot_that_is_not_there() -> None:
    host = _free_loopback_host()  # nothing listens there
    out = subprocess.run(
        python_module("services.arm", "--robot", host, "--arm", ARM, "--realtime", "ignore"),
        capture_output=True,
        text=True,
        timeout=PROCESS_START_TIMEOUT_S,
    )
    assert out.returncode == EXIT_ROBOT, out.stderr
    assert f"cannot take control of the robot at {host}" in out.stderr


def test_the_bridge_reports_a_lost_robot_and_exits() -> None:
    host = _free_loopback_host()
    sim = spawn("franky-sim", _franky_sim_argv("--simulator", "mujoco", "--hostname", host), echo=None)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    statuses: list[SimStatus] = []
    states: list[ArmState] = []
    keys = Keys(CELL)
    arm: Child | None = None
    try:
        wait_for(
            lambda: any("Connect to the server" in line for line in sim.lines),
            PROCESS_START_TIMEOUT_S,
            "franky-sim to listen",
        )
        arm = spawn(
            "arm",
            python_module(
                "services.arm",
                "--robot",
                host,
                "--arm",
                ARM,
                "--realtime",
                "ignore",
                "--cell",
                CELL,
                "--listen",
                endpoint,
            ),
            echo=None,
        )
        with ZenohBus(BusConfig(connect=(endpoint,))) as bus:
            bus.subscribe(keys.sim_status(), statuses.append, expect=SimStatus)
            bus.subscribe(keys.arm_state(ARM), states.append, expect=ArmState)
            assert bus.wait_alive(keys.alive("sim", f"arm-{ARM}"), PROCESS_START_TIMEOUT_S)
            wait_for(
                lambda: bool(states) or arm.returncode is not None,
                PROCESS_START_TIMEOUT_S,
                "a state from the bridge",
            )
            sim.signal_group(signal.SIGKILL)  # the robot's controller dies mid-motion
            wait_for(lambda: arm.returncode is not None, STATUS_TIMEOUT_S, "the bridge to exit")
            assert arm.returncode == EXIT_ROBOT, "\n".join(arm.lines[-30:])
            assert any(s.code == "robot_error" and s.level == "error" for s in statuses), "\n".join(
                arm.lines[-30:]
            )
    finally:
        if arm is not None:
            arm.stop()
        sim.stop()
