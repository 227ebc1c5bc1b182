"""A commander process for the e2e tests: push into a clip, then wait to be killed.

python -m tests.e2e.commander_stub --connect tcp/127.0.0.1:PORT --cell e2e
"""

from __future__ import annotations

import argparse
import threading

from common.bus import BusConfig, ZenohBus, add_bus_arguments
from common.primitives import FixtureFrame, SkillParams, set_points
from common.renewal import Renewer
from common.wire.keys import Keys
from sim.scene import Scene

NAME = "stub"


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--cell", default="e2e")
    p.add_argument("--fixture", default="P4")
    add_bus_arguments(p, default_connect=())
    args = p.parse_args()
    keys = Keys(args.cell)
    scene = Scene()
    pos, quat = scene.design_frame(args.fixture)
    frame = FixtureFrame(args.fixture, pos, quat)
    params = SkillParams(half_span_m=scene.cable.span_m / 2, approach_m=scene.cable.approach_m)
    with ZenohBus(BusConfig.from_args(args)) as bus:
        bus.declare_alive(keys.alive("commander", NAME))
        Renewer(bus, keys, NAME, ("left", "right")).start()  # its push must outlive the deadline
        assert bus.wait_alive(keys.alive("sim", "sim"), 30.0)
        pubs = {a: bus.publisher(keys.arm_command(a), drop=False) for a in ("left", "right")}
        for cmd in set_points("contact", frame, params, commander=NAME, mp_id=41):
            pubs[cmd.arm].put(cmd)
        print("sent", flush=True)
        threading.Event().wait()  # until killed


if __name__ == "__main__":
    main()
