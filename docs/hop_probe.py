"""One-way latency of a small sample over the default path (peer to peer) and the secure one
(two clients of a clipfix-router process with the cell's ACL and usrpwd), alternating.

    python docs/hop_probe.py 23700 [rounds]    # ports 23700..23703; prints p50/p90/p99 [us] of each

Both are ClipFix's own ZenohBus sessions with the configurations the launcher uses. A ping
goes out, its echo comes back; half the round trip is the one-way latency. Not a test.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from common.access import Identity, write_credentials
from common.bus import BusConfig, Credentials, ZenohBus
from common.wire.keys import Keys
from services.router.node import router_argv

KEYS = Keys("probe")
WARMUP = 200
PAYLOAD = bytes(400)  # about an ArmState's size on the wire [bytes]


def rtts(a: ZenohBus, b: ZenohBus, rounds: int) -> list[int]:
    ping, pong = KEYS.arm_state("left"), KEYS.estimator_indicators()
    back = threading.Event()
    b.subscribe_raw(ping, lambda _k, data: b.put_raw(pong, data))
    a.subscribe_raw(pong, lambda _k, _d: back.set())
    out: list[int] = []
    for i in range(WARMUP + rounds):
        back.clear()
        t0 = time.perf_counter_ns()
        a.put_raw(ping, PAYLOAD)
        if not back.wait(1.0):
            continue  # lost while the routes settle: counted by len(out)
        if i >= WARMUP:
            out.append(time.perf_counter_ns() - t0)
    return out


def pct(values: list[int], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))] / 2e3  # one way [us]


def main() -> None:
    port = int(sys.argv[1])
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
    zenoh.init_log_from_env_or("error")
    with tempfile.TemporaryDirectory() as tmp:
        creds = write_credentials(Path(tmp) / "c")
        hub = f"tcp/127.0.0.1:{port}"
        router_ep = f"tcp/127.0.0.1:{port + 1}"
        results: dict[str, list[int]] = {"peer (default)": [], "router (secure)": []}
        router = subprocess.Popen(router_argv(router_ep, KEYS.cell, creds.users_file, "WARNING"))
        try:
            for _ in range(4):  # alternate, so that a change of load hits both alike
                with ZenohBus(BusConfig(listen=(hub,))) as a, ZenohBus(BusConfig(connect=(hub,))) as b:
                    time.sleep(0.5)  # a probe: let gossip and declarations settle
                    results["peer (default)"] += rtts(a, b, rounds // 4)
                sim = Credentials.read(creds.file(Identity.SIM))
                est = Credentials.read(creds.file(Identity.ESTIMATOR))
                with (
                    ZenohBus(BusConfig(mode="client", connect=(router_ep,), credentials=sim)) as a,
                    ZenohBus(BusConfig(mode="client", connect=(router_ep,), credentials=est)) as b,
                ):
                    time.sleep(0.5)
                    results["router (secure)"] += rtts(a, b, rounds // 4)
        finally:
            router.terminate()
            router.wait(10)
    for name, values in results.items():
        print(
            f"{name:16s} one-way [us]: p50 {pct(values, 0.5):7.1f}  p90 {pct(values, 0.9):7.1f}  "
            f"p99 {pct(values, 0.99):7.1f}  n {len(values)}"
        )


if __name__ == "__main__":
    main()
