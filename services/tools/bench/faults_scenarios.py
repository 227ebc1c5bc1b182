"""The fault scenarios, one function each: inject the fault into a fresh cell, check the reaction.

Each returns a ``FaultResult``: the reaction it measured against its limit, the checks
it made and what the fault cost (``services.tools.bench.faults`` describes each scenario).
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from common.frames import quat_to_mat
from common.renewal import RENEW_EVERY_S, Renewer
from common.setpoints import mp_command
from common.wire.messages import ArmState, GripperCommand, MPCommand, decode
from common.wire.record import RecordReader
from common.wire.vocabulary import ARM_NAMES as ARMS
from common.wire.vocabulary import Role
from services.launch.processes import python_module, spawn
from services.recorder.node import SYNC_PERIOD_S
from services.tools.bench.faults_cell import (
    EVENT_TIMEOUT_S,
    FAULT_CELL,
    FIXTURE,
    START_TIMEOUT_S,
    both_held,
    fault_cell,
    fault_outcome,
    into_insertion,
    supervisor_json,
    wait_hold,
    wait_sim,
    wait_until,
)
from sim.safety import SafetyLimits
from sim.scene import Scene

CLIP_FORCE_MARGIN_N = 2.0  # no clip may see more than its force at the fault plus this
CLEAR_XYZ_M = (0.47, -0.24, 0.08)  # over bare board, clear of P4 (the right hand starts at 0.53, -0.20)
SETTLED_S = 1.5  # sim time by which the arms rest in their start pose [s]
RESTART_RECOVERY_S = 2.0  # sim time of a restarted sim by which the supervisor commands it again [s]
LOSSY_MAX_POINTS = 10.0  # detection success may differ by this many points at 5 % loss
LOSSY_TIMEOUT_S = 1800.0  # one live Table I [s]
ROUTE_TIMEOUT_S = 300.0  # wall time for the supervisor to finish its route after a restart [s]
LIMITS = SafetyLimits()


@dataclass
class FaultResult:
    """One scenario's outcome: its reaction against its limit, and what was lost."""

    name: str
    passed: bool
    reaction_ms: float | None  # sim time from the fault's cause to the sim's hold [ms]
    limit_ms: float  # the reaction it must not exceed [ms]
    lost: str  # what the fault cost, e.g. "nothing: the arms held, the route stopped as a fault"
    detail: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def checked(
        cls,
        name: str,
        checks: dict[str, bool],
        reaction_ms: float | None,
        limit_ms: float,
        lost: str,
        **detail: Any,
    ) -> FaultResult:
        """A result that passed when every one of ``checks`` held; ``detail`` lists them first."""
        return cls(name, all(checks.values()), reaction_ms, limit_ms, lost, {"checks": checks, **detail})


def estimator_fault(sig: signal.Signals = signal.SIGKILL) -> FaultResult:
    """The estimator killed or stopped mid-insertion (see the module docstring)."""
    name = "estimator-kill" if sig == signal.SIGKILL else "estimator-stop"
    limit_ms = LIMITS.estimator_silence_s * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        into_insertion(cell)
        clip_ns = int(seen.now_s() * 1e9)
        clip_at_fault = seen.last_clip_force(FIXTURE)
        cell.children["estimator"].signal_group(sig)
        wait_until(
            lambda: bool(seen.held(("estimator_lost",))), EVENT_TIMEOUT_S, "the sim's estimator watchdog"
        )
        hold = seen.held(("estimator_lost",))[0]
        seen.pull()
        with seen.lock:
            last_indicator_ns = seen.indicator_ns
        reaction_ms = (hold.stamp_ns - last_indicator_ns) * 1e-6
        wait_until(
            lambda: seen.now_s() >= hold.stamp_ns * 1e-9 + 0.5, EVENT_TIMEOUT_S, "0.5 s after the hold"
        )
        pushing = seen.pushing()
        clip_after = seen.clip_force(FIXTURE, since_ns=clip_ns)
        result = supervisor_json(cell.children["supervisor"])
    outcome = fault_outcome(result)
    checks = {
        "reaction within the limit (+1 tick: the hold follows the tick that found it)": reaction_ms
        <= limit_ms + 1.5,
        "both arms held, no feed-forward": both_held(pushing),
        "clip force at most its force at the fault + 2 N": clip_after <= clip_at_fault + CLIP_FORCE_MARGIN_N,
        "the supervisor reported the fault": outcome == "fault: estimator_lost",
    }
    return FaultResult.checked(
        name,
        checks,
        round(reaction_ms, 2),
        limit_ms,
        "nothing: the arms held where they were; the route stopped as a fault, not a failed attempt",
        clip_force_at_fault_n=round(clip_at_fault, 2),
        clip_force_after_n=round(clip_after, 2),
        supervisor_outcome=outcome,
        hold=hold.message,
    )


def supervisor_stall() -> FaultResult:
    """The supervisor stopped mid-insertion: the arms hold at the set-point deadline."""
    limit_ms = LIMITS.setpoint_validity_s * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        into_insertion(cell)
        stop_s = seen.now_s()
        cell.children["supervisor"].signal_group(signal.SIGSTOP)
        wait_until(
            lambda: len(seen.held(("setpoint_expired",))) >= 1, EVENT_TIMEOUT_S, "the set-point deadline"
        )
        holds = seen.held(("setpoint_expired",))
        seen.pull()
        with seen.lock:
            renewal_ns = seen.renewal_ns
        # The deadline runs from the last renewal or the last switch (a reflex the estimator
        # fired meanwhile); the hold message names how long the commander was silent.
        reaction_ms = (holds[0].stamp_ns - renewal_ns) * 1e-6
        wait_sim(seen, 0.3, "after the hold")
        pushing = seen.pushing()
        cell.children["supervisor"].signal_group(signal.SIGCONT)
        result = supervisor_json(cell.children["supervisor"])
    outcome = fault_outcome(result)
    checks = {
        "held at the deadline (after the last renewal, within one renewal period)": (
            limit_ms - 1.0 <= reaction_ms <= limit_ms + RENEW_EVERY_S * 1e3 + 1.5
        ),
        "both arms held, no feed-forward": both_held(pushing),
        "the supervisor reported the fault once resumed": outcome == "fault: setpoint_expired",
    }
    return FaultResult.checked(
        "supervisor-stop",
        checks,
        round(reaction_ms, 2),
        limit_ms,
        "nothing: the arms held; the supervisor, resumed, stopped its route as a fault",
        stopped_at_s=round(stop_s, 3),
        holds=[h.message for h in holds],
        supervisor_outcome=outcome,
    )


def _hand_at(mp_id: int, name: str, xyz: Sequence[float], **kw: Any) -> MPCommand:
    """A set-point of the right hand at ``xyz`` (world) from the force-limit scenario's commander.

    In the frame of ``FIXTURE`` turned about z only, as the skill's set-points are: the hand
    then keeps the orientation it has (down, yawed with the fixture), and ``kw``'s gains
    and forces act along the world's axes turned by that yaw (z is z).
    """
    _, quat = Scene().design_frame(FIXTURE)
    rot = quat_to_mat(quat)
    return mp_command(arm="right", commander="faults", mp_id=mp_id, mp_name=name, frame_pos_m=(0.0, 0.0, 0.0),
                      frame_quat_wxyz=quat, target_pos_m=tuple(rot.T @ np.asarray(xyz, dtype=float)),
                      **kw)  # fmt: skip


def force_limit() -> FaultResult:
    """A commander pushes an arm into the board: the sim's force limit holds it."""
    limit_ms = LIMITS.sustain_s * 1e3
    with fault_cell() as cell:
        seen, bus, keys = cell.seen, cell.bus, cell.keys
        bus.declare_alive(keys.alive(Role.COMMANDER, "faults"))
        renewer = Renewer(bus, keys, "faults", ARMS).start()
        try:
            # The arms settle into their start pose in the first second.
            wait_until(lambda: seen.now_s() >= SETTLED_S, EVENT_TIMEOUT_S, "the arms to settle")
            cmd_pub = bus.publisher(keys.arm_command("right"), drop=False)
            # Free the hands and take the right one clear of every clip, over bare board.
            for arm in ARMS:
                bus.publisher(keys.gripper_command(arm), drop=False).put(
                    GripperCommand(stamp_ns=0, seq=1, arm=arm, commander="faults", grasp=False)
                )
            wait_sim(seen, 0.3, "the grippers to open")
            seen.pull()
            with seen.lock:
                start = np.array(seen.states["right"].O_T_EE[12:15])
            # In 5 mm steps, 20 ms of sim time apart: a jump would trip the spring limit.
            steps = max(1, int(np.ceil(np.linalg.norm(np.subtract(CLEAR_XYZ_M, start)) / 0.005)))
            for i, f in enumerate(np.linspace(0.0, 1.0, steps + 1)[1:], start=1):
                cmd_pub.put(_hand_at(i, "clear of the clips", start + f * np.subtract(CLEAR_XYZ_M, start)))
                wait_sim(seen, 0.02, "the hand's step")
            wait_sim(seen, 1.0, "the hand over bare board")
            # The board's top is at z = 0.05 m: the target 3 cm below it, with a 500 N/m
            # spring along z (15 N there) and a 25 N feed-forward push down.
            x, y, _ = CLEAR_XYZ_M
            cmd = _hand_at(
                steps + 1, "push into the board", (x, y, 0.02),
                stiffness_n_m=(2000.0, 2000.0, 500.0), force_n=(0.0, 0.0, -25.0),
            )  # fmt: skip
            over: list[int] = []

            def watch(m: ArmState) -> None:
                if (
                    m.arm == "right"
                    and not over
                    and np.linalg.norm(m.O_F_ext_hat_K[:3]) > LIMITS.external_force_n
                ):
                    over.append(m.stamp_ns)

            bus.subscribe(keys.arm_state("right"), watch, expect=ArmState)
            cmd_pub.put(cmd)
            hold = wait_hold(seen, "force_limit")
            wait_sim(seen, 0.2, "after the hold")
            pushing = seen.pushing()
        finally:
            renewer.stop()
    reaction_ms = (hold.stamp_ns - over[0]) * 1e-6 if over else None
    checks = {
        "held once the force had been over the limit for the sustain time": (
            reaction_ms is not None and limit_ms - 1.5 <= reaction_ms <= limit_ms + 1.5
        ),
        "the pushing arm has no feed-forward after the hold": pushing.get("right", 1.0) < 1e-9,
        "reported on the right arm": hold.arm == "right",
    }
    return FaultResult.checked(
        "force-limit",
        checks,
        None if reaction_ms is None else round(reaction_ms, 2),
        limit_ms,
        "nothing: the arm held; the commander's set-point was dropped",
        hold=hold.message,
    )


def sim_restart() -> FaultResult:
    """The sim killed mid-insertion and started again: estimator and supervisor carry on."""
    limit_ms = RESTART_RECOVERY_S * 1e3
    with fault_cell("estimator", "vision", "supervisor") as cell:
        seen = cell.seen
        into_insertion(cell)
        old_sim = cell.children["sim"]
        old_sim.signal_group(signal.SIGKILL)
        old_sim.stop()
        seen.pull()
        with seen.lock:
            first_epoch = seen.epoch
        cell.children["sim"] = spawn("sim", cell.argv["sim"], echo=None)
        wait_until(
            lambda: seen.now_s() >= 0 and seen.epoch != first_epoch,
            EVENT_TIMEOUT_S,
            "the restarted sim's states",
        )
        seen.pull()
        with seen.lock:
            new_epoch = seen.epoch
        wait_until(
            lambda: seen.now_s() >= 0 and new_epoch in seen.commanded_ns,
            EVENT_TIMEOUT_S,
            "the supervisor's set-points",
        )
        # Sim time of the new instance, from its start to the supervisor's first set-point in force.
        reaction_ms = seen.commanded_ns[new_epoch] * 1e-6
        result = supervisor_json(cell.children["supervisor"], timeout_s=ROUTE_TIMEOUT_S)
        estimator_alive = cell.children["estimator"].alive()
        with seen.lock:
            reports = [
                f"{m.stamp_ns * 1e-9:.3f} s {m.code}: {m.message}" for m in seen.status if m.level != "info"
            ]
        sup_log = cell.children["supervisor"].lines[-8:]
    fixtures = (result or {}).get("fixtures") or [{}]
    outcome = str(fixtures[-1].get("outcome", "no result"))
    faults = int(fixtures[-1].get("faults", 0))
    checks = {
        "the supervisor commanded the new sim within the limit": reaction_ms <= limit_ms,
        "the estimator lived through it": estimator_alive,
        "the fixture started over, counted as a fault": faults >= 1,
        "the route then completed": outcome == "success",
    }
    return FaultResult.checked(
        "sim-restart",
        checks,
        round(reaction_ms, 2),
        limit_ms,
        "the attempt in progress (started over, counted as a fault); nothing else",
        supervisor_outcome=outcome,
        faults=faults,
        sim_reports=reports,
        supervisor_log=sup_log,
    )


def recorder_kill() -> FaultResult:
    """The recorder SIGKILLed after 3 s of a running cell: the record reads back to within its sync."""
    limit_ms = SYNC_PERIOD_S * 1e3
    with tempfile.TemporaryDirectory(prefix="clipfix-faults-") as tmp, fault_cell() as cell:
        path = Path(tmp) / "run.cfxrec"
        argv = python_module(
            "services.recorder", "--connect", cell.endpoint, "--cell", FAULT_CELL, "--out", str(path)
        )
        recorder = spawn("recorder", argv, echo=None)
        try:
            if not cell.bus.wait_alive(cell.keys.alive(Role.RECORDER, Role.RECORDER), START_TIMEOUT_S):
                raise RuntimeError("the recorder never came up:\n" + "\n".join(recorder.lines[-20:]))
            wait_sim(cell.seen, 3.0, "3 s of the cell")
            kill_ns = time.monotonic_ns()  # the clock the recorder stamps recv_ns with
            recorder.signal_group(signal.SIGKILL)
            recorder.popen.wait(START_TIMEOUT_S)
        finally:
            recorder.stop()
        reader = RecordReader(path)
        last_ns, count = 0, 0
        for r in reader:  # a record the kill cut in two is ignored
            decode(r.payload)
            last_ns, count = r.recv_ns, count + 1
    missing_ms = (kill_ns - last_ns) * 1e-6 if count else math.inf
    checks = {
        "the record reads back": count > 0,
        "at most the sync period is missing": missing_ms <= limit_ms,
    }
    return FaultResult.checked(
        "recorder-kill",
        checks,
        round(missing_ms, 1),
        limit_ms,
        f"the last {missing_ms:.0f} ms of samples (wall time), a cut record's {reader.truncated_bytes} bytes",
        records=count,
    )


def lossy_bus(trials: int = 1, drop: float = 0.05) -> FaultResult:
    """Table I live, once over a clean bus and once with ``drop`` of the arms' states lost.

    The success counts must stay within ``LOSSY_MAX_POINTS`` of each other; the
    estimator reports the gaps it saw (``estimator_counted``).
    """
    rates: dict[str, float] = {}
    gaps = 0
    with tempfile.TemporaryDirectory(prefix="clipfix-lossy-") as tmp:
        for name, extra in (("clean", []), ("lossy", ["--fault-drop", str(drop), "--fault-seed", "1"])):
            out = Path(tmp) / name
            argv = ["table1", "--live", "--trials", str(trials), "--out", str(out), *extra]
            done = subprocess.run(
                python_module("services.tools.experiment.cli", *argv),
                capture_output=True,
                text=True,
                timeout=LOSSY_TIMEOUT_S,
            )
            if done.returncode != 0:
                raise RuntimeError(f"table1 --live ({name}) exited {done.returncode}: {done.stderr[-800:]}")
            report = json.loads((out / "table1_live.json").read_text())
            ok = report["summary"]["successes"]["live"]["cci"]["strict"]
            rates[name] = 100.0 * ok / max(1, len(report["trials"]))
            if name == "lossy":
                gaps = sum(int(t.get("estimator_counted", {}).get("gaps", 0)) for t in report["trials"])
    points = abs(rates["clean"] - rates["lossy"])
    checks = {
        f"strict success within {LOSSY_MAX_POINTS:g} points of the clean run": points <= LOSSY_MAX_POINTS,
        "the estimator reported the gaps": gaps > 0,
    }
    return FaultResult.checked(
        "lossy-bus",
        checks,
        None,
        0.0,
        f"{points:.0f} points of detection success (clean {rates['clean']:.0f} %, {drop:.0%} lost "
        f"{rates['lossy']:.0f} %); the estimator counted {gaps} gaps",
        success_pct=rates,
        gaps=gaps,
    )
