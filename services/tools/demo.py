"""A short pushing demo: start the cell, push the cable into one clip, say what happened.

It starts the simulator and the contact estimator as their own processes (or
uses a running cell with ``--connect``), commands the clip-fixing primitives
over zenoh as the supervisor would — stretch, contact at a constant 6 N until
the estimator reports the contact (CEI), pause until the hands are still,
insertion rising to F_push until the estimator reports the detachment (CCI),
then forces off — and prints a timeline of the estimator's events next to what
the physics did (ground truth) and the force the arms measured
(``O_F_ext_hat_K``). ``--no-estimation`` runs the primitives on fixed timing
instead, so a cable that snaps in is pushed on into the rear wall: the
overforce the estimator exists to prevent.

    clipfix-demo                      # C3 at P4 (δz = 0), nominal height: zeta [0, 1, 0]
    clipfix-demo --fixture P2         # C1 with δz = +5 mm: entry blockage, zeta [0, 1]
    clipfix-demo --fixture P1         # U1 with δz = -10 mm: missed contact, zeta [0]
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from common.bus import BusConfig, ZenohBus, add_bus_arguments
from common.cli import parser_from_doc
from common.errors import ClipFixError
from common.frames import quat_to_mat
from common.primitives import FixtureFrame, SkillParams, object_coords, set_points
from common.renewal import Renewer
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClipTruth, ContactEvent, MPContext, SimStatus
from common.wire.vocabulary import Role
from services.launch.processes import Child, free_port, python_module, spawn
from sim.scene import load_scene

COMMANDER = "demo"
SIM_START_TIMEOUT_S = 60.0
CONTACT_MAX_S = 3.0
# The contact MP ends once the hands have stopped: slower than this [m/s] ...
SETTLED_SPEED_M_S = 0.002
# ... for this long [s].
SETTLED_FOR_S = 0.1
STRETCH_S = 0.3
PAUSE_S = 0.3  # least pause [s]
NO_CONTACT_N = 1.0  # below this clip force the cable only grazed the clip [N]
# The paper's reading of a contact-state sequence (Chen et al., the clip-fixing diagnosis).
DIAGNOSIS = {
    (0,): "missed contact",
    (0, 1): "entry blockage",
    (0, 1, 0): "inserted and fixed",
    (0, 1, 0, 1): "overforce",
}
PAUSE_MAX_S = 2.0
FIXED_S = 0.5


@dataclass
class Observer:
    """Collects the latest arm states and the truth transitions (bus threads)."""

    frame: FixtureFrame
    clip_index: int = -1
    lock: threading.Lock = field(default_factory=threading.Lock)
    states: dict[str, ArmState] = field(default_factory=dict)
    events: list[tuple[float, str, float]] = field(default_factory=list)
    f_peak_true: float = 0.0
    f_peak_meas: float = 0.0
    # f_c measured as the contact MP starts, before any contact: the arms' estimate's own offset [N].
    f_meas_before_contact: float = 0.0
    _last: tuple[bool, bool, bool, bool] = (False, False, False, False)
    statuses: list[SimStatus] = field(default_factory=list)
    cci: list[ContactEvent] = field(default_factory=list)

    def measured_fc(self) -> float:
        """f_c along the insertion axis: both arms' O_F_ext_hat_K, summed [N]."""
        with self.lock:
            return self._meas_unlocked()

    def sim_time(self) -> float:
        with self.lock:
            return max((s.stamp_ns for s in self.states.values()), default=0) * 1e-9

    def on_state(self, msg: object) -> None:
        assert isinstance(msg, ArmState)
        with self.lock:
            self.states[msg.arm] = msg

    def on_truth(self, msg: object) -> None:
        assert isinstance(msg, ClipTruth)
        i = self.clip_index
        if i < 0:
            i = self.clip_index = msg.clips.index(self.frame.name)
        now = (
            bool(msg.touching_opening[i]),
            bool(msg.touching_base[i]),
            bool(msg.in_pocket[i]),
            bool(msg.at_rear_wall[i]),
        )
        meas = self.measured_fc()
        with self.lock:
            t = msg.stamp_ns * 1e-9
            if not now[2]:
                self.f_peak_true = max(self.f_peak_true, float(msg.force_n[i]))
                self.f_peak_meas = max(self.f_peak_meas, meas)
            names = (
                "touches the opening",
                "touches the base",
                "enters the pocket",
                "presses the rear wall",
            )
            for flag, was, name in zip(now, self._last, names, strict=True):
                if flag and not was:
                    self.events.append((t, f"cable {name}", meas))
            self._last = now

    def on_event(self, msg: ContactEvent) -> None:
        if msg.detector != "cci":
            return
        with self.lock:
            self.cci.append(msg)
            if msg.state == 1 and len(msg.zeta) == 2:
                what = "contact established (CEI)"
            else:
                what = "detachment (CCI)" if msg.state == 0 else "re-establishment (CCI)"
            zeta = [int(z) for z in msg.zeta]
            self.events.append((msg.stamp_ns * 1e-9, f"estimator {what}, zeta {zeta}", self._meas_unlocked()))

    def zeta(self) -> tuple[int, ...]:
        with self.lock:
            return tuple(int(z) for z in self.cci[-1].zeta) if self.cci else (0,)

    def _meas_unlocked(self) -> float:
        y = _axis(self.frame, 1)
        return float(sum(y @ s.O_F_ext_hat_K[:3] for s in self.states.values()))

    def on_status(self, msg: object) -> None:
        assert isinstance(msg, SimStatus)
        if msg.level != "info":
            with self.lock:
                self.statuses.append(msg)


def _axis(frame: FixtureFrame, i: int) -> np.ndarray:
    return quat_to_mat(frame.quat_wxyz)[:, i]


def wait_sim_time(obs: Observer, seconds: float, timeout_s: float = 60.0) -> None:
    """Wait for ``seconds`` of simulated time (works on either clock)."""
    t_end = obs.sim_time() + seconds
    deadline = time.monotonic() + timeout_s
    while obs.sim_time() < t_end:
        if time.monotonic() > deadline:
            raise TimeoutError("the simulator stopped publishing arm state")
        time.sleep(0.002)


def run_demo(
    bus: ZenohBus,
    keys: Keys,
    frame: FixtureFrame,
    p: SkillParams,
    out: list[str],
    *,
    estimate: bool = False,
) -> Observer:
    """Run one clip-fixing attempt as a commander; ``estimate`` follows the estimator.

    With ``estimate`` the contact MP ends when the estimator reports the CEI
    establishment and the insertion MP when the CCI reports the detachment
    (zeta [0, 1, 0]); the forces are then removed at once. Without it the MPs
    run on fixed timing (the prior skill without contact estimation).
    """
    obs = Observer(frame)
    bus.subscribe(keys.arm_state_all(), obs.on_state)
    bus.subscribe(keys.sim_truth(), obs.on_truth)
    bus.subscribe(keys.sim_status(), obs.on_status)
    bus.subscribe(keys.estimator_events(), obs.on_event, expect=ContactEvent)
    pubs = {a: bus.publisher(keys.arm_command(a), drop=False) for a in ("left", "right")}
    ctx = bus.publisher(keys.supervisor_context(), drop=False)
    bus.declare_alive(keys.alive(Role.COMMANDER, COMMANDER))
    # Renewed on wall time from a thread: this script's waits are not a planning loop.
    Renewer(bus, keys, COMMANDER, ("left", "right")).start()
    wait_sim_time(obs, 0.05)
    mp_id = 0

    def send(mp: str, note: str, **kw: object) -> None:
        nonlocal mp_id
        mp_id += 1
        # The context goes first: the estimator reads the arms' forces in it.
        ctx.put(
            MPContext(
                stamp_ns=int(obs.sim_time() * 1e9),
                seq=mp_id,
                commander=COMMANDER,
                mp_id=mp_id,
                mp_name=mp,
                attempt=1,
                fixture=frame.name,
                frame_pos_m=np.array(frame.pos_m),
                frame_quat_wxyz=np.array(frame.quat_wxyz),
                wall_ns=time.monotonic_ns(),
            )
        )
        for cmd in set_points(mp, frame, p, commander=COMMANDER, mp_id=mp_id, **kw):  # type: ignore[arg-type]
            pubs[cmd.arm].put(cmd)
        out.append(f"t={obs.sim_time():7.3f} s  {mp:9s} {note}")

    def hands_speed() -> float:
        with obs.lock:
            return max(float(np.linalg.norm(s.O_dP_EE[:3])) for s in obs.states.values())

    send("stretch", f"stretch ±{p.f_stretch_n:.1f} N along x")
    wait_sim_time(obs, STRETCH_S)
    obs.f_meas_before_contact = obs.measured_fc()
    send(
        "contact",
        f"constant push {p.f_push_contact_n:.1f} N along +y at height {p.height_m * 1e3:+.1f} mm",
    )
    t0 = obs.sim_time()
    moved = False
    settled_since = None
    while obs.sim_time() - t0 < CONTACT_MAX_S:
        wait_sim_time(obs, 0.002)
        if estimate:
            if obs.zeta() == (0, 1):
                break
            continue
        speed = hands_speed()
        moved = moved or speed > 5 * SETTLED_SPEED_M_S
        if moved and speed < SETTLED_SPEED_M_S:
            settled_since = settled_since or obs.sim_time()
            if obs.sim_time() - settled_since > SETTLED_FOR_S:
                break
        else:
            settled_since = None
    if estimate and obs.zeta() == (0,):
        out.append(
            f"t={obs.sim_time():7.3f} s            no contact within {CONTACT_MAX_S:.0f} s: missed contact"
        )
        send("fixed", "forces removed, hold", hold_y_m=_hands_y(obs, frame))
        wait_sim_time(obs, FIXED_S)
        return obs
    cei = obs.measured_fc() / p.f_push_contact_n
    out.append(f"t={obs.sim_time():7.3f} s            CEI f_c/f_push = {cei:.2f}")
    send("pause", "hold the push until the hands are still")
    t0 = obs.sim_time()
    while obs.sim_time() - t0 < PAUSE_MAX_S:
        wait_sim_time(obs, 0.01)
        if obs.sim_time() - t0 >= PAUSE_S and hands_speed() < SETTLED_SPEED_M_S:
            break
    send("insertion", f"push 0 -> {p.F_push_n:.0f} N, {p.profile} over {p.T_push_s:.1f} s")
    t0 = obs.sim_time()
    while obs.sim_time() - t0 < p.T_push_s:
        wait_sim_time(obs, 0.001)
        if estimate and len(obs.zeta()) >= 3:
            break
    send("fixed", "forces removed, hold", hold_y_m=_hands_y(obs, frame))
    wait_sim_time(obs, FIXED_S)
    return obs


def _hands_y(obs: Observer, frame: FixtureFrame) -> dict[str, float]:
    with obs.lock:
        return {a: float(object_coords(frame, s.O_T_EE[12:15])[1]) for a, s in obs.states.items()}


def build_parser() -> argparse.ArgumentParser:
    p = parser_from_doc("clipfix-demo", __doc__)
    p.add_argument("--scene", help="scene TOML file (default: the built-in Table III board)")
    p.add_argument("--fixture", default="P4", help="fixture to push into (default: P4)")
    p.add_argument("--height-mm", type=float, default=0.0, help="hand height x_h^z above the design height")
    p.add_argument("--F-push", dest="F_push", type=float, default=20.0, help="insertion push [N]")
    p.add_argument("--T-push", dest="T_push", type=float, default=3.0, help="insertion rise time [s]")
    p.add_argument("--profile", choices=("linear", "log", "exp"), default="linear")
    p.add_argument("--clock", choices=("realtime", "free"), default="realtime")
    p.add_argument(
        "--no-estimation", action="store_true", help="fixed MP timing without the estimator (the prior skill)"
    )
    p.add_argument("--cell", default="demo")
    add_bus_arguments(p, default_connect=())
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s %(levelname)s %(message)s")
    try:
        scene = load_scene(args.scene)
        pos, quat = scene.design_frame(args.fixture)
        keys = Keys(args.cell)
        params = SkillParams(
            height_m=args.height_mm * 1e-3,
            F_push_n=args.F_push,
            T_push_s=args.T_push,
            profile=args.profile,
            half_span_m=scene.cable.span_m / 2,
            approach_m=scene.cable.approach_m,
        )
    except ClipFixError as exc:
        print(f"clipfix-demo: {exc}", file=sys.stderr)
        return 2
    frame = FixtureFrame(args.fixture, pos, quat)
    fixture = scene.fixture(args.fixture)
    sim: Child | None = None
    est: Child | None = None
    connect = tuple(args.bus_connect)
    if not connect:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = [
            "--listen",
            endpoint,
            "--cell",
            args.cell,
            "--clock",
            args.clock,
            "--start-fixture",
            args.fixture,
            "--log-level",
            "ERROR",
        ]
        if args.scene:
            argv += ["--scene", args.scene]
        sim = spawn("sim", python_module("services.sim", *argv))
        connect = (endpoint,)
        if not args.no_estimation:
            est = spawn(
                "estimator",
                python_module(
                    "services.estimator", "--connect", endpoint, "--cell", args.cell, "--log-level", "ERROR"
                ),
            )
    out: list[str] = []
    try:
        with ZenohBus(BusConfig(connect=connect)) as bus:
            needed = [keys.alive(Role.SIM, Role.SIM)]
            if not args.no_estimation:
                needed.append(keys.alive(Role.ESTIMATOR, Role.ESTIMATOR))
            if not bus.wait_alive(needed, SIM_START_TIMEOUT_S):
                print("clipfix-demo: the simulator or the estimator did not come up", file=sys.stderr)
                return 1
            print(
                f"pushing the {scene.cable.variant} cable into {args.fixture} "
                f"({fixture.clip}, δz = {fixture.dz_m * 1e3:+.0f} mm, unknown to the commander)"
            )
            obs = run_demo(bus, keys, frame, params, out, estimate=not args.no_estimation)
    finally:
        for child in (est, sim):
            if child is not None:
                child.stop()
    for t, what, meas in obs.events:
        source, _, text = what.partition(" ") if what.startswith("estimator") else ("truth", "", what)
        out.append(f"t={t:7.3f} s  {source:9s} {text:26s} (arms measure f_c = {meas:5.2f} N)")
    out.sort(key=lambda line: float(line.split("=")[1].split()[0]))
    print("\n".join(out))
    names = [e[1] for e in obs.events]
    if not args.no_estimation:
        z = obs.zeta()
        diagnosis = DIAGNOSIS.get(z, "unexpected sequence")
        ideal = "  (the ideal)" if z == (0, 1, 0) else ""
        print(f"estimator: zeta = {list(z)}: {diagnosis}{ideal}")
    if "cable enters the pocket" in names:
        outcome = "inserted"
        if "cable presses the rear wall" in names and args.no_estimation:
            outcome += ", then pushed on into the rear wall (overforce: no estimator removed the force)"
        elif not args.no_estimation:
            outcome += ", forces removed at the detachment: fixed"
    elif obs.f_peak_true < NO_CONTACT_N:
        outcome = f"missed contact: the cable passed over the clip (at most {obs.f_peak_true:.2f} N)"
    elif "cable touches the base" in names:
        outcome = "entry blockage: the base stopped the cable below the opening"
    else:
        outcome = "entry blockage: the push could not open the clip"
    print(
        f"peak contact force before insertion: {obs.f_peak_true:.2f} N "
        f"(arms measured {obs.f_peak_meas:.2f} N)"
    )
    for st in obs.statuses:
        print(f"sim {st.level}: {st.code} {st.arm} {st.field} {st.message}")
    print(f"physics: {outcome}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
