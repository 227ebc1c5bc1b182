"""The shape-control supervisor (so far: clip fixing at one fixture, with self-adjustment).

Algorithm 1's inner loop against a running cell: at a fixture, sample the hand
height x_h^z and F_push, run the MPs (stretch, contact until the estimator's
CEI, pause until still, insertion until its CCI reports the detachment, fixed),
read the attempt's contact-state sequence, and after a failure retreat in
front of the clip, move the ranges by the anomaly (``services.core.supervisor``)
and try again, up to an iteration limit. The route across fixtures, vision,
and the launch script are still to come.

    clipfix-supervisor run --fixture P2 --connect tcp/127.0.0.1:7447 [--json]
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from common.bus import BusConfig, ZenohBus, add_bus_arguments
from common.errors import ClipFixError
from common.frames import insertion_axis
from common.keys import Keys
from common.messages import ArmState, ContactEvent, MPContext
from common.primitives import FixtureFrame, SkillParams, object_coords, set_points
from services.core.supervisor import Attempt, Outcome, Ranges, ResampleRule, sample, update
from sim.scene import Scene, load_scene

logger = logging.getLogger("clipfix.supervisor")

COMMANDER = "supervisor"
START_TIMEOUT_S = 60.0
APPROACH_SETTLE_S = 0.4
STRETCH_S = 0.3
CONTACT_TIME_LIMIT_S = 3.0
CONTACT_TRAVEL_LIMIT_M = 0.08  # past the clip: the cable went over it
PAUSE_MIN_S = 0.3
PAUSE_MAX_S = 2.0
STILL_M_S = 0.002
INSERTION_EXTRA_S = 0.5
FIXED_S = 0.3
RETREAT_TIMEOUT_S = 10.0
ARRIVED_M = 0.003
FORCE_RECORD_SAMPLES = 200  # polls (~1 ms each) at the end of the insertion
DEFAULT_RANGES = Ranges(h_lo_m=-0.002, h_hi_m=0.002, F_lo_n=15.0, F_hi_n=20.0)


@dataclass
class Link:
    """What the supervisor hears from the bus (bus threads write, the loop reads)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    states: dict[str, ArmState] = field(default_factory=dict)
    zeta_by_attempt: dict[int, tuple[int, ...]] = field(default_factory=dict)

    def on_state(self, m: ArmState) -> None:
        with self.lock:
            self.states[m.arm] = m

    def on_event(self, m: ContactEvent) -> None:
        if m.detector == "cci":
            with self.lock:
                self.zeta_by_attempt[m.attempt] = tuple(int(z) for z in m.zeta)

    def sim_time(self) -> float:
        with self.lock:
            return min((s.stamp_ns for s in self.states.values()), default=0) * 1e-9

    def zeta(self, attempt: int) -> tuple[int, ...]:
        with self.lock:
            return self.zeta_by_attempt.get(attempt, (0,))

    def hands(self, frame: FixtureFrame) -> dict[str, tuple[float, float, float]]:
        with self.lock:
            return {
                a: tuple(float(v) for v in object_coords(frame, s.O_T_EE[12:15]))  # type: ignore[misc]
                for a, s in self.states.items()
            }

    def vertical_and_insertion(self, frame: FixtureFrame) -> tuple[float, float]:
        """Both arms' O_F_ext_hat_K summed: (f_z world, f_c along the insertion axis)."""
        ay = insertion_axis(frame.quat_wxyz)
        with self.lock:
            fz = sum(float(s.O_F_ext_hat_K[2]) for s in self.states.values())
            fc = sum(float(np.dot(ay, s.O_F_ext_hat_K[:3])) for s in self.states.values())
        return fz, fc

    def speed(self) -> float:
        with self.lock:
            return max((float(np.linalg.norm(s.O_dP_EE[:3])) for s in self.states.values()), default=0.0)


@dataclass
class FixtureResult:
    fixture: str
    clip: str
    attempts: list[Attempt]
    outcome: str

    def to_json(self) -> dict[str, object]:
        return {
            "fixture": self.fixture,
            "clip": self.clip,
            "iterations": len(self.attempts),
            "outcome": self.outcome,
            "attempts": [
                {
                    "height_mm": round(a.height_m * 1e3, 2),
                    "F_push_n": round(a.F_push_n, 2),
                    "zeta": list(a.zeta),
                    "diagnosis": a.outcome.value,
                    "insertion_travel_mm": round(a.insertion_travel_m * 1e3, 2),
                    "vertical_ratio": round(a.vertical_ratio, 4),
                }
                for a in self.attempts
            ],
        }


class FixtureRunner:
    """Clip fixing with self-adjustment at one fixture of a running cell."""

    def __init__(
        self,
        bus: ZenohBus,
        keys: Keys,
        scene: Scene,
        fixture: str,
        *,
        seed: int = 0,
        max_iterations: int = 8,
        ranges: Ranges = DEFAULT_RANGES,
        rule: ResampleRule | None = None,
    ) -> None:
        self.bus = bus
        self.keys = keys
        pos, quat = scene.design_frame(fixture)  # as designed: δz is unknown
        self.frame = FixtureFrame(fixture, pos, quat)
        self.clip = scene.fixture(fixture).clip
        self.base = SkillParams(half_span_m=scene.cable.span_m / 2, approach_m=scene.cable.approach_m)
        self.rng = np.random.default_rng(seed)
        self.max_iterations = max_iterations
        self.ranges = ranges
        self.rule = rule or ResampleRule()
        self.link = Link()
        bus.subscribe(keys.arm_state_all(), self.link.on_state, expect=ArmState)
        bus.subscribe(keys.estimator_events(), self.link.on_event, expect=ContactEvent)
        self._ctx = bus.publisher(keys.supervisor_context(), drop=False)
        self._cmd = {a: bus.publisher(keys.arm_command(a), drop=False) for a in ("left", "right")}
        bus.declare_alive(keys.alive("commander", COMMANDER))
        self.mp_id = 0

    # ------------------------------------------------------------ plumbing
    def _send(self, mp: str, p: SkillParams, attempt: int, **kw: object) -> None:
        self.mp_id += 1
        self._ctx.put(
            MPContext(
                stamp_ns=int(self.link.sim_time() * 1e9),
                seq=self.mp_id,
                commander=COMMANDER,
                mp_id=self.mp_id,
                mp_name=mp,
                attempt=attempt,
                fixture=self.frame.name,
                frame_pos_m=np.array(self.frame.pos_m),
                frame_quat_wxyz=np.array(self.frame.quat_wxyz),
                wall_ns=time.monotonic_ns(),
            )
        )
        for c in set_points(mp, self.frame, p, commander=COMMANDER, mp_id=self.mp_id, **kw):  # type: ignore[arg-type]
            self._cmd[c.arm].put(c)
        logger.info("attempt %d: %s (h=%+.1f mm, F=%.1f N)", attempt, mp, p.height_m * 1e3, p.F_push_n)

    def _until(self, done: Callable[[], bool], sim_s: float) -> bool:
        end = self.link.sim_time() + sim_s
        deadline = time.monotonic() + sim_s * 20 + 30
        while self.link.sim_time() < end:
            if done():
                return True
            if time.monotonic() > deadline:
                raise TimeoutError("the cell stopped publishing state")
            time.sleep(0.001)
        return bool(done())

    def _mean_y(self) -> float:
        h = self.link.hands(self.frame)
        return float(np.mean([v[1] for v in h.values()]))

    # -------------------------------------------------------------- attempt
    def attempt(self, n: int, height_m: float, F_push_n: float) -> Attempt:
        p = SkillParams(
            height_m=height_m,
            F_push_n=F_push_n,
            half_span_m=self.base.half_span_m,
            approach_m=self.base.approach_m,
        )
        self._send("approach", p, n)
        self._until(lambda: False, APPROACH_SETTLE_S)
        self._send("stretch", p, n)
        self._until(lambda: False, STRETCH_S)
        y0 = self._mean_y()
        self._send("contact", p, n)
        established = self._until(
            lambda: self.link.zeta(n) == (0, 1) or self._mean_y() - y0 > CONTACT_TRAVEL_LIMIT_M,
            CONTACT_TIME_LIMIT_S,
        )
        travel = 0.0
        ratio = 0.0
        if established and self.link.zeta(n) == (0, 1):
            self._send("pause", p, n)
            t0 = self.link.sim_time()
            self._until(
                lambda: self.link.sim_time() - t0 >= PAUSE_MIN_S and self.link.speed() < STILL_M_S,
                PAUSE_MAX_S,
            )
            y_ins = self._mean_y()
            self._send("insertion", p, n)
            record: deque[tuple[float, float]] = deque(maxlen=FORCE_RECORD_SAMPLES)

            def detached() -> bool:
                record.append(self.link.vertical_and_insertion(self.frame))
                return len(self.link.zeta(n)) >= 3

            self._until(detached, p.T_push_s + INSERTION_EXTRA_S)
            travel = self._mean_y() - y_ins
            fz = float(np.mean([r[0] for r in record])) if record else 0.0
            fc = float(np.mean([r[1] for r in record])) if record else 0.0
            ratio = fz / fc if abs(fc) > 1e-6 else 0.0
        hold = {a: v[1] for a, v in self.link.hands(self.frame).items()}
        self._send("fixed", p, n, hold_y_m=hold)
        self._until(lambda: False, FIXED_S)
        zeta = self.link.zeta(n)
        a = Attempt(height_m, F_push_n, zeta, insertion_travel_m=travel, vertical_ratio=ratio)
        if a.outcome != Outcome.SUCCESS:
            self._retreat(p, n)
        return a

    def _retreat(self, p: SkillParams, n: int) -> None:
        self._send("retreat", p, n, from_m=self.link.hands(self.frame))
        goal = -p.approach_m
        self._until(lambda: abs(self._mean_y() - goal) < ARRIVED_M, RETREAT_TIMEOUT_S)

    def run(self) -> FixtureResult:
        attempts: list[Attempt] = []
        r = self.ranges
        for n in range(1, self.max_iterations + 1):
            h, f = sample(r, self.rng)
            a = self.attempt(n, h, f)
            attempts.append(a)
            logger.info("attempt %d: zeta %s -> %s", n, list(a.zeta), a.outcome.value)
            if a.outcome == Outcome.SUCCESS:
                return FixtureResult(self.frame.name, self.clip, attempts, "success")
            r = update(r, a, self.rule)
        return FixtureResult(
            self.frame.name, self.clip, attempts, f"failed after {self.max_iterations} iterations"
        )


def table(results: list[FixtureResult]) -> str:
    rows = ["fixture clip  iter  outcome    zeta of each iteration / parameters"]
    for res in results:
        per = "; ".join(
            f"{list(a.zeta)} h={a.height_m * 1e3:+.1f}mm F={a.F_push_n:.1f}N" for a in res.attempts
        )
        rows.append(f"{res.fixture:7s} {res.clip:5s} {len(res.attempts):4d}  {res.outcome:10s} {per}")
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="clipfix-supervisor", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="clip fixing with self-adjustment at one fixture of a running cell")
    r.add_argument("--fixture", required=True)
    r.add_argument("--scene", default=None)
    r.add_argument("--cell", default="cell0")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--max-iterations", type=int, default=8)
    r.add_argument("--json", action="store_true")
    r.add_argument("--log-level", default="INFO")
    add_bus_arguments(r)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        scene = load_scene(args.scene)
        scene.fixture(args.fixture)
        keys = Keys(args.cell)
        config = BusConfig.from_args(args)
    except ClipFixError as exc:
        print(f"clipfix-supervisor: {exc}", file=sys.stderr)
        return 2
    with ZenohBus(config) as bus:
        if not bus.wait_alive(
            [keys.alive("sim", "sim"), keys.alive("estimator", "estimator")], START_TIMEOUT_S
        ):
            print("clipfix-supervisor: no sim and estimator on this cell", file=sys.stderr)
            return 1
        res = FixtureRunner(
            bus, keys, scene, args.fixture, seed=args.seed, max_iterations=args.max_iterations
        ).run()
    print(json.dumps(res.to_json(), indent=2) if args.json else table([res]))
    return 0 if res.outcome == "success" else 1


if __name__ == "__main__":
    sys.exit(main())
