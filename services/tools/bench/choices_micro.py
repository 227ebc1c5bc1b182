"""Measurements of ``clipfix-bench choices``: see :mod:`services.tools.bench.measurements`.

In-process microbenchmarks of the messages' and the reflexes' defaults, each
timed hot: the code runs a warm-up first, then ``repeats`` timed batches, and a
figure is the microseconds of one operation (the best and the median batch, or
the median and p99 of operations timed one by one where each needs a fresh
setup). The garbage collector is off while they are timed, as ``timeit`` has
it, so that a collection does not land in one variant and not the other.

Where the alternative no longer exists in the code, a small stand-in here
reproduces it with today's code; its docstring says what it stands for.
"""

from __future__ import annotations

import gc
import math
import statistics
import time
import timeit
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np

from common.errors import MessageError
from common.primitives import ARMS
from common.setpoints import armed, mp_command
from common.wire.messages import (
    SCHEMA_VERSION,
    SKILL_DETECTOR,
    ArmState,
    ClipTruth,
    ContactEvent,
    Indicators,
    Message,
    MPCommand,
    decode,
    encode,
)
from services.core.estimator import DETECTORS, ContactEstimator, EstimatorConfig
from services.core.estimator_config import Phase
from services.estimator.node import contact_event_of, indicators_of, step
from services.estimator.ticks import Tick
from services.sim.publish import TRUTH_HZ
from services.supervisor.config import DEFAULT_CONFIG
from services.tools.bench.measurements import Measurement
from sim.physics import Cell
from sim.reflex import Reflexes, fires
from sim.robot import Prepared, check_command
from sim.runner import CellRunner
from sim.safety import SafetyLimits, SafetyMonitor
from sim.scene import load_scene

M = TypeVar("M", bound=Message)

# The skill's reflexes wait on a sequence like this one (services/supervisor/commander.py).
TRIGGER_ZETA = (0, 1)
TRIGGER_ATTEMPT = 1
WARMUP_TICKS = 50  # ticks run before a snapshot is taken, so the arrays hold moving values


# --------------------------------------------------------------------------- timing


@contextmanager
def _no_gc() -> Iterator[None]:
    """The collector off for the timed region (as ``timeit`` does), back as it was after."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _plan(quick: bool, number: int, repeats: int) -> tuple[int, int]:
    """Operations per batch and batches: ``quick`` is 100 x 10, about a thousand operations."""
    return (100, 10) if quick else (number, repeats)


def _batched_us(fn: Callable[[], object], number: int, repeats: int) -> dict[str, Any]:
    """``fn`` timed hot in ``repeats`` batches of ``number`` calls: µs per call."""
    timer = timeit.Timer(fn)  # which turns the collector off while it times
    timer.timeit(number)  # warm-up
    per_op = [t / number * 1e6 for t in timer.repeat(repeats, number)]
    return {
        "best_us": round(min(per_op), 3),
        "median_us": round(statistics.median(per_op), 3),
        "repeats": repeats,
        "calls_per_repeat": number,
    }


def _one_by_one_us(setup: Callable[[], None], op: Callable[[], object], n: int) -> dict[str, Any]:
    """``op`` timed alone ``n`` times, each after an untimed ``setup``: median and p99 [µs]."""
    for _ in range(max(10, n // 10)):  # warm-up
        setup()
        op()
    us = np.empty(n)
    with _no_gc():
        for i in range(n):
            setup()
            t0 = time.perf_counter_ns()
            op()
            us[i] = (time.perf_counter_ns() - t0) * 1e-3
    return {
        "p50_us": round(float(np.percentile(us, 50)), 2),
        "p99_us": round(float(np.percentile(us, 99)), 2),
        "repeats": n,
    }


def _ratio(a: float, b: float) -> float:
    return round(a / b, 2) if b > 0 else math.inf


def _runner(ticks: int = WARMUP_TICKS) -> CellRunner:
    """The default scene's cell, run ``ticks`` ticks so that its state moves."""
    runner = CellRunner(Cell(load_scene(None)))
    for _ in range(ticks):
        runner.tick()
    return runner


# --------------------------------------------------------------------------- reflex-match


def fires_array_equal(cmd: MPCommand, event: ContactEvent) -> bool:
    """Stand-in: ``sim.reflex.fires`` comparing the ζ sequences with ``np.array_equal``.

    The alternative the comment in ``fires`` names; everything else is the same test.
    """
    return (
        bool(cmd.trigger_detector)
        and event.detector == cmd.trigger_detector
        and event.attempt == cmd.trigger_attempt
        and bool(np.array_equal(event.zeta, cmd.trigger_zeta))
    )


def _hold_command(runner: CellRunner, arm: str, mp_id: int) -> MPCommand:
    """A pause-like set-point for ``arm``: hold where the hand is now (within every limit)."""
    pos, _ = runner.cell.ee_pose(arm)
    return mp_command(
        arm=arm, commander="bench", mp_id=mp_id, mp_name="pause", frame_pos_m=pos.tolist(),
        frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0), target_pos_m=(0.0, 0.0, 0.0),
    )  # fmt: skip


def _skill_event(zeta: tuple[int, ...] = TRIGGER_ZETA) -> ContactEvent:
    """The estimator's skill event that fires a reflex armed on ``zeta``."""
    return ContactEvent(
        stamp_ns=1_000_000, seq=1, mp_id=1, attempt=TRIGGER_ATTEMPT, fixture="P1", detector=SKILL_DETECTOR,
        state=zeta[-1], zeta=np.array(zeta, dtype=float), zeta_t_s=np.linspace(0.0, 0.5, len(zeta)),
        wall_ns=time.monotonic_ns(),
    )  # fmt: skip


def run_reflex_match(quick: bool) -> dict[str, Any]:
    """``fires`` on the event that fires it (ζ compared in full) against the ``np.array_equal`` stand-in."""
    cmd = armed(
        mp_command(
            arm="left", commander="bench", mp_id=7, mp_name="pause", frame_pos_m=(0.5, 0.0, 0.1),
            frame_quat_wxyz=(1.0, 0.0, 0.0, 0.0), target_pos_m=(0.0, 0.0, 0.0),
        ),
        SKILL_DETECTOR, TRIGGER_ATTEMPT, TRIGGER_ZETA,
    )  # fmt: skip
    event = _skill_event()
    number, repeats = _plan(quick, 20_000, 25)
    lists = _batched_us(lambda: fires(cmd, event), number, repeats)
    equal = _batched_us(lambda: fires_array_equal(cmd, event), number, repeats)
    return {
        "variants": {"lists": lists, "np_array_equal": equal},
        "default": "lists",
        "both_fire": fires(cmd, event) and fires_array_equal(cmd, event),
        "zeta_length": len(TRIGGER_ZETA),
        "ratio_np_array_equal_to_lists": _ratio(equal["best_us"], lists["best_us"]),
    }


# --------------------------------------------------------------------------- arm-state-finite


def from_arrays_numpy_sum(cls: type[M], **fields: Any) -> M:
    """Stand-in: ``Message.from_arrays`` proving finiteness with numpy's ``value.sum()``.

    Line for line today's ``from_arrays`` (``common/wire/messages/schema.py``),
    wire form included, but for the sum of each float array, which is numpy's
    instead of Python's ``sum`` over the list the wire form already holds.
    """
    if cls._DEFAULTS and len(fields) != len(cls._FIELDS):
        fields = {**cls._DEFAULTS, **fields}
    msg = object.__new__(cls)
    total = 0.0
    wire: dict[str, Any] = {"v": SCHEMA_VERSION, "kind": cls.KIND}
    for name, is_array in cls._FIELDS:
        value = fields[name]
        if is_array:
            wire[name] = value.tolist()
            if value.dtype.kind == "f":
                total += float(value.sum())
        else:
            wire[name] = value
            if isinstance(value, float):
                total += value
        object.__setattr__(msg, name, value)
    if not math.isfinite(total):
        for name, is_array in cls._FIELDS:
            value = fields[name]
            if (is_array and value.dtype.kind == "f" and not np.isfinite(value).all()) or (
                isinstance(value, float) and not math.isfinite(value)
            ):
                raise MessageError(cls.KIND, name, "non-finite value")
    object.__setattr__(msg, "_wire", wire)
    return msg


def _arm_state_fields(runner: CellRunner, arm: str = "left") -> dict[str, Any]:
    """The fields the sim's publisher gives ``ArmState.from_arrays`` after one more tick
    (``services/sim/publish.py``)."""
    s = runner.tick()[arm]
    return {
        "stamp_ns": int(round(runner.time_s * 1e9)), "seq": runner.tick_count, "arm": arm,
        "q_rad": s.q_rad, "dq_rad_s": s.dq_rad_s, "tau_J_Nm": s.tau_J_Nm,
        "O_T_EE": s.O_T_EE.reshape(16, order="F"), "O_dP_EE": s.O_dP_EE,
        "O_F_ext_hat_K": s.O_F_ext_hat_K, "O_F_ff_K": s.O_F_ff_K,
        "control_command_success_rate": s.control_command_success_rate, "mp_id": s.mp_id,
        "grasping": s.grasping, "epoch": 1, "wall_ns": time.monotonic_ns(),
    }  # fmt: skip


def run_arm_state_finite(quick: bool) -> dict[str, Any]:
    """One ``ArmState`` built by ``from_arrays`` as it is against the numpy-sum stand-in."""
    fields = _arm_state_fields(_runner())
    same = encode(ArmState.from_arrays(**fields)) == encode(from_arrays_numpy_sum(ArmState, **fields))
    number, repeats = _plan(quick, 5_000, 25)
    python_sum = _batched_us(lambda: ArmState.from_arrays(**fields), number, repeats)
    numpy_sum = _batched_us(lambda: from_arrays_numpy_sum(ArmState, **fields), number, repeats)
    return {
        "variants": {"python_sum": python_sum, "numpy_sum": numpy_sum},
        "default": "python_sum",
        "same_wire_bytes": same,
        "per": "ArmState",
        "ratio_numpy_to_python_sum": _ratio(numpy_sum["best_us"], python_sum["best_us"]),
    }


# --------------------------------------------------------------------------- reflex-prepare


class _ReflexPath:
    """The sim's reflex path on a real cell: arm on arrival, fire and switch in the tick.

    ``fire_prepared`` is what ``SimServer._fire_events`` and ``_switch`` do
    (``services/sim/loop.py``): the safety's jump check and the switch to the
    set-point prepared on arrival. ``fire_unprepared`` stands in for the path
    before reflexes were prepared on arrival (commit 7bffbc2): the commands
    were armed as they came and the tick checked and resolved them when the
    event fired (``CellRunner.prepare``), then switched.
    """

    def __init__(self) -> None:
        self.runner = _runner()
        self.arms = tuple(self.runner.controllers)
        self.safety = SafetyMonitor(self.arms, SafetyLimits(), self.runner.cell.scene.control_period_s)
        self.cmds = [
            armed(_hold_command(self.runner, arm, 10 + i), SKILL_DETECTOR, TRIGGER_ATTEMPT, TRIGGER_ZETA)
            for i, arm in enumerate(self.arms)
        ]
        self.events = [_skill_event()]
        self.prepared: Reflexes[Prepared] = Reflexes()
        self.unprepared: Reflexes[MPCommand] = Reflexes()
        self.switched = 0

    def arm_prepared(self) -> None:
        """On arrival, as the sim does now: check and resolve each command, then arm it."""
        for cmd in self.cmds:
            ready, problems = self.runner.prepare(cmd)
            if ready is None:
                raise RuntimeError(f"the bench's reflex was refused: {problems}")
            self.prepared.arm(cmd, ready)

    def arm_unprepared(self) -> None:
        """On arrival, before: the check alone (its answer reported at once), the command armed as is."""
        for cmd in self.cmds:
            if problems := check_command(cmd, self.runner.controllers[cmd.arm].base_pos_m):
                raise RuntimeError(f"the bench's reflex was refused: {problems}")
            self.unprepared.arm(cmd, cmd)

    def _switch(self, ready: Prepared) -> None:
        arm = ready.cmd.arm
        pos, _ = self.runner.cell.ee_pose(arm)
        jump = self.runner.controllers[arm].target_jump_m(ready, pos)
        if self.safety.switched(arm, jump, self.runner.time_s) is None:
            self.runner.switch(ready)
            self.switched += 1

    def fire_prepared(self) -> None:
        for ready in self.prepared.fire(self.events):
            self._switch(ready)

    def fire_unprepared(self) -> None:
        for cmd in self.unprepared.fire(self.events):
            ready, problems = self.runner.prepare(cmd)
            if ready is not None:
                self._switch(ready)


def run_reflex_prepare(quick: bool) -> dict[str, Any]:
    """In-the-tick cost of one skill event firing both arms' reflexes, prepared on arrival or not."""
    path = _ReflexPath()
    n = 250 if quick else 20_000  # per timing: four of them
    on_arrival = _one_by_one_us(lambda: None, path.arm_prepared, n)
    path.prepared = Reflexes()
    prepared = _one_by_one_us(path.arm_prepared, path.fire_prepared, n)
    unprepared_arrival = _one_by_one_us(lambda: None, path.arm_unprepared, n)
    path.unprepared = Reflexes()
    unprepared = _one_by_one_us(path.arm_unprepared, path.fire_unprepared, n)
    fired_each = path.switched / (2 * (n + max(10, n // 10)))
    return {
        "variants": {
            "prepared_on_arrival": {"in_tick": prepared, "on_arrival": on_arrival},
            "in_the_tick": {"in_tick": unprepared, "on_arrival": unprepared_arrival},
        },
        "default": "prepared_on_arrival",
        "per": "one skill event firing both arms' reflexes",
        "arms_switched_per_event": round(fired_each, 3),
        "in_tick_p50_saved_us": round(unprepared["p50_us"] - prepared["p50_us"], 2),
        "ratio_in_tick_p50": _ratio(unprepared["p50_us"], prepared["p50_us"]),
    }


# --------------------------------------------------------------------------- event-build


def _tick(seq: int = 1500, mp_id: int = 3) -> Tick:
    return Tick(
        seq=seq, stamp_ns=seq * 1_000_000, f_c_raw=1.5, f_push=4.0, phase=Phase.CONTACT, mp_id=mp_id,
        attempt=TRIGGER_ATTEMPT, fixture="P1", source_wall_ns=time.monotonic_ns(),
    )  # fmt: skip


def _core_after_contact(t: Tick) -> ContactEstimator:
    """An estimator core whose skill detector has just reported contact: its ζ is (0, 1)."""
    core = ContactEstimator(EstimatorConfig())
    step(core, t)
    core.seqs[DETECTORS.index(SKILL_DETECTOR)].append(1, t.stamp_ns)
    return core


def run_event_build(quick: bool) -> dict[str, Any]:
    """The estimator's ``ContactEvent`` built by the dataclass constructor against ``from_arrays``."""
    t = _tick()
    core = _core_after_contact(t)
    d = DETECTORS.index(SKILL_DETECTOR)
    same = encode(contact_event_of(core, t, d, 1, 1, 0)) == encode(
        contact_event_of(core, t, d, 1, 1, 0, build=ContactEvent.from_arrays)
    )
    number, repeats = _plan(quick, 5_000, 25)
    ctor = _batched_us(lambda: contact_event_of(core, t, d, 1, 1, 0), number, repeats)
    from_arrays = ContactEvent.from_arrays
    fast = _batched_us(lambda: contact_event_of(core, t, d, 1, 1, 0, build=from_arrays), number, repeats)
    return {
        "variants": {"constructor": ctor, "from_arrays": fast},
        "default": "constructor",
        "same_wire_bytes": same,
        "zeta": list(core.zeta(SKILL_DETECTOR)),
        "ratio_constructor_to_from_arrays": _ratio(ctor["best_us"], fast["best_us"]),
    }


# --------------------------------------------------------------------------- arm-state-decode


def _wire_messages() -> dict[str, tuple[bytes, type[Message]]]:
    """One of each 1 kHz kind as the cell sends it, encoded: an arm's state, the truth, indicators."""
    runner = _runner()
    state = ArmState.from_arrays(**_arm_state_fields(runner))
    cell = runner.cell
    contacts = cell.clip_contacts().with_pocket(cell.in_pocket())
    truth = ClipTruth.from_arrays(
        stamp_ns=1, seq=runner.tick_count, clips=cell.clip_names,
        touching_opening=contacts.touching_opening, touching_base=contacts.touching_base,
        in_pocket=contacts.in_pocket, at_rear_wall=contacts.at_rear_wall,
        force_n=contacts.force_n, resist_y_n=contacts.resist_y_n,
    )  # fmt: skip
    t = _tick()
    core = ContactEstimator(EstimatorConfig())
    indicators = indicators_of(t, step(core, t), time.monotonic_ns())
    return {
        "arm_state": (encode(state), ArmState),
        "clip_truth": (encode(truth), ClipTruth),
        "indicators": (encode(indicators), Indicators),
    }


def _decoder(data: bytes, cls: type[Message]) -> Callable[[], Message]:
    return lambda: decode(data, cls)


def _core_share(rates_hz: dict[str, float], decode_us: dict[str, float]) -> dict[str, Any]:
    per_s = sum(rates_hz.values())
    share = sum(rate * decode_us[kind] for kind, rate in rates_hz.items()) * 1e-6
    return {
        "decoded_per_s": {k: round(v, 1) for k, v in rates_hz.items()},
        "messages_per_s": round(per_s, 1),
        "decode_share_of_one_core_percent": round(100.0 * share, 2),
    }


def run_arm_state_decode(quick: bool) -> dict[str, Any]:
    """``decode`` of each 1 kHz kind, and the share of a core the supervisor's intake of them takes."""
    number, repeats = _plan(quick, 3_000, 25)
    per_message: dict[str, dict[str, Any]] = {}
    for kind, (data, cls) in _wire_messages().items():
        per_message[kind] = {**_batched_us(_decoder(data, cls), number, repeats), "bytes": len(data)}
    # The best batch: the decode itself, least disturbed by whatever else the machine runs.
    us = {kind: f["best_us"] for kind, f in per_message.items()}
    arms = float(len(ARMS))
    poll_hz = 1.0 / DEFAULT_CONFIG.poll_s
    return {
        "variants": {
            # services/supervisor/commander.py + link.py: each arm's latest state read at each poll
            # (at most one a poll), the truth samples drained (the sim sends them at TRUTH_HZ).
            "pulled": _core_share({"arm_state": arms * poll_hz, "clip_truth": TRUTH_HZ}, us),
            # every 1 kHz message decoded in a callback as it comes: both arms' state and the
            # truth of every tick, the 3000 a second of Link's docstring.
            "callbacks": _core_share({"arm_state": arms * 1000.0, "clip_truth": 1000.0}, us),
        },
        "default": "pulled",
        "decode_us": per_message,
        # the lock-step intake (services/supervisor/clock.py) takes both states and the indicators
        # of every tick inline, in callbacks
        "lockstep_callbacks": _core_share({"arm_state": arms * 1000.0, "indicators": 1000.0}, us),
        "poll_s": DEFAULT_CONFIG.poll_s,
    }


MEASUREMENTS: tuple[Measurement, ...] = (
    Measurement(
        "reflex-match",
        "matching a fired event's ζ to an armed reflex: Python lists or np.array_equal",
        "sim/reflex.py, fires",
        run_reflex_match,
    ),
    Measurement(
        "arm-state-finite",
        "from_arrays proving an ArmState's arrays finite: Python's sum over the wire lists or numpy's",
        "common/wire/messages/schema.py, Message.from_arrays",
        run_arm_state_finite,
    ),
    Measurement(
        "reflex-prepare",
        "a reflex's check and set-point maths: prepared when the command arrives or in the tick it fires",
        "services/sim/loop.py, SimServer._fire_events (sim/robot.py, prepare)",
        run_reflex_prepare,
    ),
    Measurement(
        "event-build",
        "the estimator's ContactEvent: the dataclass constructor or from_arrays",
        "services/estimator/node.py, contact_event_of",
        run_event_build,
    ),
    Measurement(
        "arm-state-decode",
        "decoding the 1 kHz messages: µs each, and the supervisor's share of a core pulled or in callbacks",
        "services/supervisor/link.py, Link",
        run_arm_state_decode,
    ),
)
