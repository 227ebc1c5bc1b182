"""clipfix-launch --secure on real processes: a rogue zenoh session, without credentials or with the
estimator's, cannot move an arm, open a gripper, declare the commander's token or abort the
supervisor; zenoh's router denies each, and the run ends as it does without the rogue."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from common.access import CredentialSet, Identity
from common.bus import BusConfig, Credentials, ZenohBus
from common.errors import ClipFixError
from common.wire.keys import Keys
from common.wire.messages import (
    DETECTORS,
    ContactEvent,
    GripperCommand,
    Message,
    MPCommand,
    SupervisorStatus,
    decode,
)
from services.launch.processes import free_port, python_module
from tests.e2e.conftest import PROCESS_START_TIMEOUT_S
from tests.e2e.test_launch import (
    LAUNCHER_EXIT_TIMEOUT_S,
    ROUTE_TIMEOUT_S,
    SHORT_ROUTE_SCENE,
)
from tests.results import same_apart_from_wall_clock

pytestmark = pytest.mark.e2e

CELL = "e2e-secure"
SEED = 3
ARMS = ("left", "right")
ROGUE = "rogue"  # the commander name and fixture of every forged message: told apart from the cell's
ROGUE_CONNECT_TIMEOUT_S = 3.0  # how long a refused rogue retries before its open fails [s]
QUERY_TIMEOUT_S = 2.0  # how long the rogue waits for an answer to its abort [s]
CREDENTIALS_LINE = re.compile(r"credentials of this run in (\S+)$")


@dataclass
class SecureLaunch:
    """A ``clipfix-launch --secure --fast --json`` run whose log is read as it comes."""

    proc: subprocess.Popen[str]
    endpoint: str
    lines: list[str] = field(default_factory=list)
    credentials: CredentialSet | None = None
    has_credentials: threading.Event = field(default_factory=threading.Event)
    reader: threading.Thread | None = None

    def read_log(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            line = line.rstrip("\n")
            self.lines.append(line)
            if (m := CREDENTIALS_LINE.search(line)) and self.credentials is None:
                self.credentials = CredentialSet(Path(m.group(1)))
                self.has_credentials.set()
        self.has_credentials.set()  # the launcher ended: nobody waits in vain

    def log(self) -> str:
        return "\n".join(self.lines[-80:])


@pytest.fixture
def secure_launch(tmp_path: Path) -> Iterator[SecureLaunch]:
    scene = tmp_path / "p3-p4.toml"
    scene.write_text(SHORT_ROUTE_SCENE)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = python_module(
        "services.launch", "--secure", "--fast", "--json", "--listen", endpoint, "--cell", CELL,
        "--scene", str(scene), "--seed", str(SEED),
    )  # fmt: skip
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    run = SecureLaunch(proc, endpoint)
    reader = run.reader = threading.Thread(target=run.read_log, name="launch-log", daemon=True)
    reader.start()
    yield run
    if proc.poll() is None:  # a failed test: the launcher stops everything on SIGTERM
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(LAUNCHER_EXIT_TIMEOUT_S)
    reader.join(LAUNCHER_EXIT_TIMEOUT_S)


def finish(run: SecureLaunch) -> tuple[int, dict]:
    """Wait for the route's end; returns (exit code, the JSON result)."""
    assert run.proc.stdout is not None
    try:
        out = run.proc.stdout.read()
        code = run.proc.wait(ROUTE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the route took more than {ROUTE_TIMEOUT_S} s:\n{run.log()}")
    if run.reader is not None:
        run.reader.join(LAUNCHER_EXIT_TIMEOUT_S)  # every log line is in
    return code, json.loads(out)


def client(run: SecureLaunch, credentials: Credentials | None) -> ZenohBus:
    return ZenohBus(
        BusConfig(
            mode="client",
            connect=(run.endpoint,),
            credentials=credentials,
            connect_timeout_s=ROGUE_CONNECT_TIMEOUT_S,
        )
    )


def creds_of(run: SecureLaunch, identity: Identity) -> Credentials:
    assert run.has_credentials.wait(PROCESS_START_TIMEOUT_S) and run.credentials, run.log()
    return Credentials.read(run.credentials.file(identity))


class Observer:
    """A read-only session (the view's identity) that keeps what reaches the arms' and reflexes' keys."""

    def __init__(self, bus: ZenohBus, keys: Keys) -> None:
        self.messages: list[tuple[str, Message]] = []
        self.undecodable = 0
        self._mid_route = threading.Event()
        self._lock = threading.Lock()
        for key in (keys.arm_command_all(), keys.gripper_command_all(), keys.estimator_all()):
            bus.subscribe_raw(key, self._on_sample)
        bus.subscribe(keys.supervisor_status(), self._on_status, expect=SupervisorStatus)

    def _on_sample(self, key: str, data: bytes) -> None:
        try:
            msg = decode(data)
        except ClipFixError:
            with self._lock:
                self.undecodable += 1
            return
        with self._lock:
            self.messages.append((key, msg))

    def _on_status(self, st: SupervisorStatus) -> None:
        if st.iteration >= 1:  # clip fixing has begun: the arms are moving under commands
            self._mid_route.set()

    def wait_mid_route(self, timeout_s: float) -> bool:
        return self._mid_route.wait(timeout_s)

    def of(self, kind: type[Message]) -> list[Message]:
        with self._lock:
            return [m for _, m in self.messages if isinstance(m, kind)]


def forged_command(arm: str) -> MPCommand:
    """A set-point that would fling the hand 0.5 m up, stiff, at once."""
    return MPCommand(
        stamp_ns=0, seq=1, arm=arm, commander=ROGUE, mp_id=999_999, mp_name="rogue",
        frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        target_pos_m=np.array([0.4, 0.0, 0.8]), target_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]),
        stiffness_n_m=np.full(3, 3000.0), rot_stiffness_nm_rad=np.full(3, 100.0), damping_ratio=1.0,
        velocity_m_s=np.zeros(3), force_n=np.zeros(3), profile="constant", profile_axis=2,
        profile_f_max_n=0.0, profile_t_rise_s=0.1, trigger_detector="", trigger_attempt=-1,
        trigger_zeta=np.zeros(0), wall_ns=time.monotonic_ns(),
    )  # fmt: skip


def forged_event(detector: str, state: int) -> ContactEvent:
    return ContactEvent(
        stamp_ns=0, seq=1, mp_id=0, attempt=1, fixture=ROGUE, detector=detector, state=state,
        zeta=np.array([0.0, 1.0])[: state + 1], zeta_t_s=np.zeros(state + 1), wall_ns=time.monotonic_ns(),
    )  # fmt: skip


def attack(rogue: ZenohBus, keys: Keys) -> list[str]:
    """Everything a rogue commander would do; returns the abort query's answers (should be none)."""
    for arm in ARMS:
        rogue.publisher(keys.arm_command(arm), drop=False).put(forged_command(arm))
        grip = GripperCommand(stamp_ns=0, seq=1, arm=arm, commander=ROGUE, grasp=False)  # open
        rogue.publisher(keys.gripper_command(arm), drop=False).put(grip)
    rogue.declare_alive(keys.alive("commander", ROGUE))
    answers = rogue.query(keys.supervisor_query("abort"), timeout_s=QUERY_TIMEOUT_S)
    return [type(a).__name__ for a in answers]


def forge_reflexes(rogue: ZenohBus, keys: Keys) -> None:
    """Fire every armed reflex: a contact, then a detachment, on every detector's reflex key."""
    for detector in DETECTORS:
        for state in (1, 0):
            rogue.publisher(keys.estimator_reflex(detector), drop=False).put(forged_event(detector, state))


def test_a_rogue_session_is_denied_everything_and_the_secure_run_ends_as_without_it(secure_launch) -> None:
    run = secure_launch
    keys = Keys(CELL)

    # (a) without credentials, or with a made-up password, the router admits no session at all
    with pytest.raises(ClipFixError, match="could not open"):
        client(run, None)
    with pytest.raises(ClipFixError, match="could not open"):
        client(run, Credentials(str(Identity.SUPERVISOR), "guessed-password-0000"))

    with client(run, creds_of(run, Identity.VIEW)) as view:
        observer = Observer(view, keys)
        assert observer.wait_mid_route(ROUTE_TIMEOUT_S), "clip fixing never began:\n" + run.log()

        # (b) with the estimator's credentials: logged in, it reads, but may command nothing
        with client(run, creds_of(run, Identity.ESTIMATOR)) as rogue:
            answers = attack(rogue, keys)
            seen_by_rogue = rogue.query(keys.supervisor_query("status"), timeout_s=QUERY_TIMEOUT_S * 5)
            commanders = view.alive_now(keys.alive_role("commander"))
        # (c) with the vision stub's: a forged contact on the sim's reflex keys
        with client(run, creds_of(run, Identity.VISION)) as rogue:
            forge_reflexes(rogue, keys)

        code, result = finish(run)

    # zenoh's router logged each refused login (clipfix-router shows them: services/router/node.py)
    router_log = [line for line in run.lines if line.startswith("[router]")]
    assert any("UsrPwd extension - Recv InitSyn. Expected extension." in line for line in router_log)
    assert any("UsrPwd extension - Recv OpenSyn. Invalid password." in line for line in router_log)
    assert answers == [], "the supervisor answered the rogue's abort"
    assert seen_by_rogue, "the rogue's session could not even ask the status: the denials prove nothing"
    assert commanders == {keys.alive("commander", "supervisor")}, commanders
    commands = observer.of(MPCommand) + observer.of(GripperCommand)
    assert commands, "the observer saw no command at all: it would not have seen a forged one either"
    assert all(getattr(m, "commander", "") != ROGUE for m in commands), "a forged command got through"
    events = observer.of(ContactEvent)
    assert all(getattr(m, "fixture", "") != ROGUE for m in events), "a forged contact got through"
    assert observer.undecodable == 0

    assert "mode" in result, f"no result: {result}\n{run.log()}"
    assert [f["fixture"] for f in result["fixtures"]] == ["P3", "P4"], result
    assert code in (0, 1), run.log()
    assert set(result["processes"]) == {"router", "sim", "estimator", "vision", "supervisor"}
    assert all(c == 0 for c in result["processes"].values()), result["processes"]

    # the same route, same seed, without the rogue (and without access control): the same result
    baseline = insecure_result()
    assert (
        same_apart_from_wall_clock(
            {k: v for k, v in result.items() if k != "processes"},
            {k: v for k, v in baseline.items() if k != "processes"},
        )
        == []
    )


def insecure_result() -> dict:
    """The short route on the default (peer, no access control) path, same seed."""
    from tests.e2e.test_launch import run_route

    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"clipfix-secure-{os.getpid()}-p3-p4.toml"
    path.write_text(SHORT_ROUTE_SCENE)
    try:
        code, result, err = run_route("--scene", str(path), "--seed", str(SEED))
    finally:
        path.unlink()
    assert "mode" in result, f"no result: {result}\n{err[-5000:]}"
    assert code in (0, 1), err[-5000:]
    return result
