"""The probe behind docs/security.md's table: what a zenoh ACL with an interface subject does on loopback.

    python docs/acl_probe.py 23100      # uses ports 23100.. upwards, prints one line per case

Not part of ClipFix; plain zenoh sessions, one process.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from typing import Any

import zenoh

ALL = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]  # fmt: skip
TRIES = 20
TRY_S = 0.1
SETTLE_S = 0.5  # let declarations propagate before the first put [s] (a probe, not a test)


def acl(subject: dict[str, Any], messages: list[str], flows: list[str]) -> dict[str, Any]:
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "r", "messages": messages, "flows": flows, "permission": "allow", "key_exprs": ["**"]}
        ],
        "subjects": [dict(id="s", **subject)],
        "policies": [{"rules": ["r"], "subjects": ["s"]}],
    }


def cfg(d: dict[str, Any]) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(d))


def delivered(hub: dict[str, Any], clients: list[dict[str, Any]], hub_subscribes: bool) -> bool:
    got = threading.Event()
    with zenoh.open(cfg(hub)) as h:
        if hub_subscribes:
            h.declare_subscriber("t/x", lambda s: got.set())
        sessions = [zenoh.open(cfg(c)) for c in clients]
        try:
            if not hub_subscribes:
                sessions[-1].declare_subscriber("t/x", lambda s: got.set())
            time.sleep(SETTLE_S)
            for _ in range(TRIES):
                sessions[0].put("t/x", b"1")
                if got.wait(TRY_S):
                    break
        finally:
            for s in sessions:
                s.close()
    return got.is_set()


def main() -> None:
    port = int(sys.argv[1])
    off = {"multicast": {"enabled": False}}
    for subject in ({}, {"interfaces": ["lo"]}, {"interfaces": ["eth0"]}, {"link_protocols": ["tcp"]}):
        for listen, connect in (("tcp/127.0.0.1:{}", "tcp/127.0.0.1:{}"), ("tcp/[::1]:{}", "tcp/[::1]:{}"),
                                ("tcp/0.0.0.0:{}", "tcp/127.0.0.1:{}")):  # fmt: skip
            port += 1
            hub = {"mode": "router", "listen": {"endpoints": [listen.format(port)]}, "scouting": off,
                   "access_control": acl(subject, ALL, ["ingress", "egress"])}  # fmt: skip
            client = {"mode": "client", "connect": {"endpoints": [connect.format(port)]}, "scouting": off}
            ok = delivered(hub, [client, client], hub_subscribes=False)
            verdict = "delivered" if ok else "DENIED"
            print(f"router  {json.dumps(subject):28s} {listen.format(port):22s} {verdict}")
    for messages, flows in ((ALL, ["ingress", "egress"]), (["put"], ["ingress"]), (ALL, ["ingress"]),
                            (["put", "declare_subscriber"], ["ingress", "egress"])):  # fmt: skip
        for subject in ({}, {"interfaces": ["lo"]}):
            for listen, connect in (("tcp/127.0.0.1:{}", "tcp/127.0.0.1:{}"),
                                    ("tcp/[::]:{}", "tcp/127.0.0.1:{}"),
                                    ("tcp/0.0.0.0:{}", "tcp/localhost:{}")):  # fmt: skip
                port += 1
                hub = {"mode": "peer", "listen": {"endpoints": [listen.format(port)]}, "scouting": off,
                       "access_control": acl(subject, messages, flows)}  # fmt: skip
                peer = {"mode": "peer", "connect": {"endpoints": [connect.format(port)]},
                        "listen": {"endpoints": ["tcp/127.0.0.1:0"]}, "scouting": off}  # fmt: skip
                ok = delivered(hub, [peer], hub_subscribes=True)
                print(f"peer    {json.dumps(subject):28s} {listen.format(port):22s} {messages} {flows} "
                      f"{'delivered' if ok else 'DENIED'}")  # fmt: skip
    port += 1
    hub = {"mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "scouting": off,
           "access_control": acl({}, ALL, ["ingress", "egress"])}  # fmt: skip
    peer = {"mode": "peer", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]},
            "listen": {"endpoints": ["tcp/127.0.0.1:0"]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}  # fmt: skip
    ok = delivered(hub, [peer, peer], hub_subscribes=False)
    print(f"peer hub between two peers, gossip off, subject {{}}: {'delivered' if ok else 'nothing arrives'}")


if __name__ == "__main__":
    zenoh.init_log_from_env_or("error")
    main()
