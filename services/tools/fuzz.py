"""clipfix-fuzz: hostile and malformed payloads on every key a ClipFix process reads, into a running cell.

It connects to a cell and puts ``--count`` payloads (default 10,000), spread
round-robin over every key some process subscribes to (``targets``), each
one of these cases:

- ``random``: random bytes; ``truncated``: a valid message of the key's kind,
  cut short; ``wrong_kind``: a valid message of another kind; ``version``: a
  wrong or missing schema version; ``not_a_map``: msgpack that is no map;
  ``missing``/``extra``: a field too few or too many;
- ``nonfinite``: NaN, inf or 1e308 in a float field; ``bad_shape``: an
  array one too long, too short or 2-D; ``huge_array``: a 10 MB array (few of
  them: each is 10 MB on the loopback), ``big_array``: a 300 KB one, over
  every kind's size cap;
- ``quaternion``: a non-unit frame quaternion (contexts, commands);
- ``huge_seq``: a message that is valid but for a seq far in the future
  (2**40 to 2**63-1): arm states with the sim's own epoch (read off the bus
  first) and made-up ones, indicators, clock acks.

What it never sends: a payload that a reader would take as a real message of
the cell. Every case fails the receiver's decode, or is refused by it by rule
(a seq off the stream, a command's operating limits: its commands carry the
commander ``fuzz``, whose commands no lock-step clock counts, with a stiffness
of 1e308 N/m or a non-unit quaternion, which the sim refuses). A well-formed,
in-range command, event, status or shape would legitimately act on the cell:
keeping other sessions from putting those is the bus's access control. It
puts no liveliness tokens and asks no ``abort``.

    clipfix-fuzz --connect tcp/127.0.0.1:7447 --cell cell0 --count 10000 --json
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from common.bus import Bus, BusConfig, ZenohBus, add_bus_arguments
from common.cli import add_log_level, parser_from_doc, refuse, start_logging
from common.errors import ClipFixError, ConfigError
from common.node import add_cell_argument
from common.primitives import ARMS
from common.wire.keys import Keys
from common.wire.messages import (
    CLOCK_ROLES,
    DETECTORS,
    ArmState,
    CableShape,
    ClipTruth,
    ClockAck,
    ContactEvent,
    GripperCommand,
    Indicators,
    Message,
    MPCommand,
    MPContext,
    SetpointRenewal,
    SimStatus,
    SupervisorStatus,
    encode,
)

logger = logging.getLogger("clipfix.fuzz")

COUNT = 10_000
RATE_HZ = 2000.0  # payloads a second; 0: as fast as the bus takes them
HUGE_ARRAY_BYTES = 10 * 1024 * 1024
HUGE_ARRAYS_MAX = 12  # 10 MB payloads in a run: each crosses the loopback to every reader
BIG_ARRAY_BYTES = 300 * 1024  # over every kind's cap (common.wire.messages.MAX_PAYLOAD_BYTES)
BIG_ARRAYS_MAX = 400
EPOCH_WAIT_S = (
    120.0  # how long to wait for the sim's first tick, and its epoch, before forging without it [s]
)
FUZZ_COMMANDER = "fuzz"  # the commander field of its commands: no clock follower's role
HUGE_SEQ_MIN = 2**40

CASES = (
    "random",
    "truncated",
    "wrong_kind",
    "version",
    "not_a_map",
    "missing",
    "extra",
    "nonfinite",
    "bad_shape",
    "big_array",
    "huge_array",
    "quaternion",
    "huge_seq",
)


# --------------------------------------------------------------------------- templates
# One valid message of each kind the cell reads; the cases are made from their wire maps.


def _z(n: int) -> np.ndarray:
    return np.zeros(n)


def _quat() -> np.ndarray:
    return np.array([1.0, 0.0, 0.0, 0.0])


def templates(epoch: int) -> dict[type[Message], Message]:
    """A valid message of every kind the cell's processes subscribe to."""
    t: list[Message] = [
        ArmState(
            stamp_ns=1, seq=1, arm="left", q_rad=_z(7), dq_rad_s=_z(7), tau_J_Nm=_z(7),
            O_T_EE=np.eye(4).reshape(16, order="F"), O_dP_EE=_z(6), O_F_ext_hat_K=_z(6), O_F_ff_K=_z(6),
            control_command_success_rate=1.0, mp_id=0, grasping=False, wall_ns=1, epoch=epoch,
        ),
        MPCommand(
            stamp_ns=1, seq=1, arm="left", commander=FUZZ_COMMANDER, mp_id=1, mp_name="fuzz",
            frame_pos_m=_z(3), frame_quat_wxyz=_quat(), target_pos_m=_z(3), target_quat_wxyz=_quat(),
            stiffness_n_m=np.full(3, 1e308), rot_stiffness_nm_rad=_z(3), damping_ratio=1.0,
            velocity_m_s=_z(3), force_n=_z(3), profile="constant", profile_axis=1, profile_f_max_n=0.0,
            profile_t_rise_s=1.0, trigger_detector="", trigger_attempt=-1, trigger_zeta=_z(0), wall_ns=1,
        ),
        GripperCommand(stamp_ns=1, seq=1, arm="left", commander=FUZZ_COMMANDER, grasp=False),
        SetpointRenewal(stamp_ns=1, seq=1, arm="left", commander=FUZZ_COMMANDER, wall_ns=1),
        ClipTruth(
            stamp_ns=1, seq=1, clips=("C1",), touching_opening=np.array([False]),
            touching_base=np.array([False]), in_pocket=np.array([False]), at_rear_wall=np.array([False]),
            force_n=_z(1), resist_y_n=_z(1),
        ),
        SimStatus(
            stamp_ns=1, seq=1, level="info", code="fuzz", arm="", field="", message="", mp_id=0, wall_ns=1
        ),
        MPContext(
            stamp_ns=1, seq=1, commander=FUZZ_COMMANDER, mp_id=1, mp_name="fuzz", attempt=1, fixture="P1",
            frame_pos_m=_z(3), frame_quat_wxyz=_quat(), wall_ns=1,
        ),
        Indicators(
            stamp_ns=1, seq=1, mp_id=0, attempt=0, phase="other", f_c_raw_n=0.0, f_c_n=0.0, f_push_n=0.0,
            rho_e=0.0, rho_c=0.0, rho_c_valid=False, mu=0.0, sigma=0.0, dfdt_n_s=0.0, state_cci=0,
            state_fc=0, state_dfdt=0, state_cusum=0, source_wall_ns=1, wall_ns=1,
        ),
        ContactEvent(
            stamp_ns=1, seq=1, mp_id=0, attempt=0, fixture="P1", detector="cci", state=1,
            zeta=np.array([0.0, 1.0]), zeta_t_s=np.array([0.0, 0.1]), wall_ns=1,
        ),
        ClockAck(stamp_ns=1, seq=1, role="supervisor", sent=0, wall_ns=1),
        CableShape(stamp_ns=1, seq=1, source="sim", points_m=_z(6), noise_m=0.0, wall_ns=1),
        SupervisorStatus(
            stamp_ns=1, seq=1, state="starting", mode="estimation", fixture="", fixture_index=0,
            fixtures_total=1, mp="", iteration=0, zeta=_z(1), height_m=0.0, F_push_n=0.0, message="",
            wall_ns=1,
        ),
    ]  # fmt: skip
    return {type(m): m for m in t}


@dataclass(frozen=True)
class Target:
    """A key some process subscribes to, and the kind it decodes there."""

    key: str
    kind: type[Message]
    readers: str  # who reads it, for the report


def targets(keys: Keys) -> list[Target]:
    """Every key a ClipFix process subscribes to (``grep subscribe/queue/serve services/``).

    Liveliness keys are watched, not subscribed: a put there reaches no one.
    """
    out: list[Target] = []
    for arm in ARMS:
        out.append(Target(keys.arm_state(arm), ArmState, "estimator, supervisor, commanders"))
        out.append(Target(keys.arm_command(arm), MPCommand, "sim"))
        out.append(Target(keys.gripper_command(arm), GripperCommand, "sim"))
        out.append(Target(keys.arm_renew(arm), SetpointRenewal, "sim"))
    for d in DETECTORS:
        out.append(Target(keys.estimator_event(d), ContactEvent, "supervisor"))
        out.append(Target(keys.estimator_reflex(d), ContactEvent, "sim"))
    for role in CLOCK_ROLES:
        out.append(Target(keys.clock_ack(role), ClockAck, "sim (lock-step), supervisor (vision's)"))
    out += [
        Target(keys.sim_truth(), ClipTruth, "supervisor"),
        Target(keys.sim_shape(), CableShape, "vision, supervisor (lock-step)"),
        Target(keys.sim_status(), SimStatus, "supervisor"),
        Target(keys.estimator_indicators(), Indicators, "sim (lock-step), supervisor (lock-step)"),
        Target(keys.supervisor_context(), MPContext, "estimator"),
        Target(keys.supervisor_status(), SupervisorStatus, "launcher"),
        Target(keys.vision_shape(), CableShape, "supervisor"),
    ]
    return out


# Float fields whose schema bounds them (``array(limit=...)``, ``scalar(bounds=...)``) or
# checks them: 1e308 fails the decode there. Elsewhere 1e308 is a finite float a reader takes.
BOUNDED = {
    *((name, ArmState) for name in ("q_rad", "dq_rad_s", "tau_J_Nm", "O_T_EE", "O_dP_EE",
                                    "O_F_ext_hat_K", "O_F_ff_K", "control_command_success_rate")),
    ("frame_pos_m", MPContext), ("frame_quat_wxyz", MPContext),
    ("force_n", ClipTruth), ("resist_y_n", ClipTruth), ("points_m", CableShape),
}  # fmt: skip

# Kinds a decodable hostile case (huge_seq, a command over its limits) may be sent as:
# their readers refuse it by rule. Every other kind only gets payloads that fail decode.
DECODABLE_OK = (ArmState, Indicators, ClockAck, MPCommand)


# --------------------------------------------------------------------------- cases


class Fuzzer:
    """Makes the payloads (see the module docstring); deterministic for a seed.

    Args:
        keys: the cell.
        epoch: the sim's epoch, for arm states that look like its own (0: unknown).
        rng: the randomness.
    """

    def __init__(self, keys: Keys, epoch: int, rng: np.random.Generator) -> None:
        self.keys = keys
        self.epoch = epoch
        self.rng = rng
        self._wire = {cls: msgpack.unpackb(encode(m)) for cls, m in templates(epoch).items()}
        self._left = {"huge_array": HUGE_ARRAYS_MAX, "big_array": BIG_ARRAYS_MAX}

    def payloads(self, count: int) -> Iterator[tuple[Target, str, bytes]]:
        """``count`` payloads, round-robin over the targets, the case drawn for each."""
        ts = targets(self.keys)
        for i in range(count):
            t = ts[i % len(ts)]
            case = self._case_for(t)
            yield t, case, self.make(t, case)

    def _case_for(self, t: Target) -> str:
        while True:
            case = str(self.rng.choice(CASES))
            if case in self._left:
                if self._left[case] <= 0:
                    continue
                self._left[case] -= 1
            if case == "quaternion" and t.kind not in (MPContext, MPCommand):
                continue
            return case

    def make(self, t: Target, case: str) -> bytes:
        """One payload of ``case`` for ``t``."""
        rng = self.rng
        wire = dict(self._wire[t.kind])
        if t.kind is ClockAck:
            wire["role"] = t.key.rsplit("/", 1)[-1]
        if "arm" in wire and "/arm/" in t.key:
            wire["arm"] = t.key.split("/")[-2]
        if case == "random":
            return rng.bytes(int(rng.integers(0, 4096)))
        if case == "truncated":
            data = msgpack.packb(wire)
            return data[: int(rng.integers(0, len(data)))]
        if case == "wrong_kind":
            others = [k for k in self._wire if k is not t.kind]
            return msgpack.packb(self._wire[others[int(rng.integers(0, len(others)))]])
        if case == "version":
            wire["v"] = [2, 0, "1", None, 1.0][int(rng.integers(0, 5))]
            if wire["v"] is None:
                del wire["v"]
            return msgpack.packb(wire)
        if case == "not_a_map":
            return msgpack.packb([1, "arm_state", None][: int(rng.integers(0, 4))])
        if case == "missing":  # never a field with a default: without it, the message is whole
            defaults = t.kind._DEFAULTS
            name = self._field(wire, lambda v: True, exclude=defaults)
            del wire[name]
            return msgpack.packb(wire)
        if case == "extra":
            wire["fuzz_field"] = 1
            return msgpack.packb(wire)
        if case == "nonfinite":
            name = self._field(wire, lambda v: isinstance(v, float) or _floats(v))
            bad = [float("nan"), float("inf"), float("-inf"), 1e308][int(rng.integers(0, 4))]
            if bad == 1e308 and (name, t.kind) not in BOUNDED:
                bad = float("nan")  # 1e308 fails only where the schema bounds the field
            wire[name] = [bad] * len(wire[name]) if isinstance(wire[name], list) else bad
            return msgpack.packb(wire)
        if case == "bad_shape":
            name = self._field(wire, _floats)
            v = wire[name]
            if not _floats(v):  # a kind without float arrays: an array where none belongs
                wire[name] = [[0.0]]
            elif t.kind is ClipTruth:  # one entry per clip: a longer force list does not fit
                wire[name] = v + [0.0, 0.0]
            elif t.kind is CableShape:
                wire[name] = v + [0.0]  # not x, y, z of whole points
            elif name not in t.kind._FLAT_NAMES:
                wire[name] = [v, v]  # of any length, but 1-D
            else:
                wire[name] = [v + [0.0], v[:-1], [v, v]][int(rng.integers(0, 3))]
            return msgpack.packb(wire)
        if case in ("big_array", "huge_array"):
            size = HUGE_ARRAY_BYTES if case == "huge_array" else BIG_ARRAY_BYTES
            name = self._field(wire, _floats)
            wire[name] = [0.0] * (size // 9)  # 9 bytes a msgpack float64
            return msgpack.packb(wire)
        if case == "quaternion":
            q = [float(x) for x in rng.uniform(-2.0, 2.0, 4)]
            if abs(sum(x * x for x in q) - 1.0) < 0.1:
                q = [2.0, 0.0, 0.0, 0.0]
            key = "frame_quat_wxyz" if t.kind is MPContext or rng.random() < 0.5 else "target_quat_wxyz"
            wire[key] = q
            if t.kind is MPCommand:
                wire["stiffness_n_m"] = [100.0, 100.0, 100.0]  # the quaternion alone is wrong
            return msgpack.packb(wire)
        if case == "huge_seq":
            wire["seq"] = int(rng.integers(HUGE_SEQ_MIN, 2**63 - 1))
            if t.kind is ArmState:
                wire["epoch"] = (
                    self.epoch if rng.random() < 0.5 or not self.epoch else int(rng.integers(1, 2**62))
                )
            if t.kind not in DECODABLE_OK:
                wire["stamp_ns"] = float("nan")  # no decodable forgery where a reader would act on it
            return msgpack.packb(wire)
        raise ConfigError("case", case, f"must be one of {', '.join(CASES)}")

    def _field(self, wire: dict[str, Any], fits: Callable[[Any], bool], exclude: Any = ()) -> str:
        names = [k for k, v in wire.items() if k not in ("v", "kind", *exclude) and fits(v)]
        if not names:
            names = [k for k in wire if k not in ("v", "kind", *exclude)]
        return names[int(self.rng.integers(0, len(names)))]


def _floats(v: Any) -> bool:
    return isinstance(v, list) and all(isinstance(x, float) for x in v) and bool(v)


# --------------------------------------------------------------------------- running


def sim_epoch(bus: Bus, keys: Keys, timeout_s: float) -> int:
    """The running sim's epoch, from its arm states; 0 if none came within ``timeout_s`` [s]."""
    inbox = bus.queue(keys.arm_state_all(), maxlen=4, keep_latest=True, expect=ArmState)
    try:
        m = inbox.recv(timeout_s)
        return m.epoch if m is not None else 0
    finally:
        inbox.undeclare()


def run(
    bus: Bus,
    keys: Keys,
    *,
    count: int = COUNT,
    rate_hz: float = RATE_HZ,
    seed: int = 0,
    epoch_wait_s: float = EPOCH_WAIT_S,
) -> dict[str, Any]:
    """Put ``count`` fuzz payloads into the cell; returns what was sent, by key and case (JSON-able).

    It starts once the sim's first arm state is in (or after ``epoch_wait_s`` [s]): then the
    readers follow the sim's stream, and the forged arm states carry its epoch.
    """
    epoch = sim_epoch(bus, keys, epoch_wait_s)
    if not epoch:
        logger.warning("no arm state within %g s: forging arm states without the sim's epoch", epoch_wait_s)
    fuzzer = Fuzzer(keys, epoch, np.random.default_rng(seed))
    pubs: dict[str, Any] = {}
    by_key: Counter[str] = Counter()
    by_case: Counter[str] = Counter()
    nbytes = 0
    t0 = time.monotonic()
    for i, (target, case, data) in enumerate(fuzzer.payloads(count)):
        pub = pubs.get(target.key)
        if pub is None:
            pub = pubs[target.key] = _RawPublisher(bus, target.key)
        pub.put(data)
        by_key[target.key] += 1
        by_case[case] += 1
        nbytes += len(data)
        if rate_hz > 0:
            ahead = t0 + (i + 1) / rate_hz - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
    # a query on the one queryable whose answer ignores the payload
    bus.query(keys.supervisor_query("status"), payload=fuzzer.rng.bytes(64), timeout_s=0.5)
    return {
        "sent": count,
        "bytes": nbytes,
        "epoch_known": bool(epoch),
        "wall_s": round(time.monotonic() - t0, 2),
        "by_key": dict(sorted(by_key.items())),
        "by_case": dict(sorted(by_case.items())),
    }


class _RawPublisher:
    """Puts bytes on one key, reliably (every payload goes out: the fuzzer may block, the cell not)."""

    def __init__(self, bus: Bus, key: str) -> None:
        self._bus = bus
        self._key = key

    def put(self, data: bytes) -> None:
        self._bus.put_raw(self._key, data)


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-fuzz", __doc__)
    add_cell_argument(p)
    p.add_argument("--count", type=int, default=COUNT, help=f"payloads to send (default {COUNT})")
    p.add_argument(
        "--rate-hz", type=float, default=RATE_HZ, help=f"payloads a second, 0: unpaced (default {RATE_HZ:g})"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the cases (default 0)")
    p.add_argument("--json", action="store_true", help="print what was sent as JSON on stdout")
    add_log_level(p)
    add_bus_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    start_logging(args.log_level)
    try:
        keys = Keys(args.cell)
        config = BusConfig.from_args(args)
        if args.count < 1:
            raise ConfigError("count", args.count, "must be >= 1")
        if not args.rate_hz >= 0:
            raise ConfigError("rate-hz", args.rate_hz, "must be >= 0")
    except ClipFixError as exc:
        return refuse("clipfix-fuzz", exc)
    with ZenohBus(config) as bus:
        report = run(bus, keys, count=args.count, rate_hz=args.rate_hz, seed=args.seed)
    logger.info("sent %d payloads (%d bytes) in %.1f s", report["sent"], report["bytes"], report["wall_s"])
    if args.json:
        print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
