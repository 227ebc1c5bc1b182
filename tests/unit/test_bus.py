"""common.bus: the in-memory bus, the zenoh bus on loopback, configuration and Shutdown."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from common.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    BusConfig,
    InMemoryBus,
    InMemoryNetwork,
    Shutdown,
    ZenohBus,
    add_bus_arguments,
)
from common.errors import ClipFixError, ConfigError, MessageError, QueryError
from common.wire.keys import Keys
from common.wire.messages import ArmState, GripperCommand, Message, SimStatus, decode, encode

SEED = 7
WAIT_S = 5.0  # upper bound for anything to cross loopback zenoh [s]
SHORT_S = 0.05  # a wait that is expected to time out [s]
KEYS = Keys("test")


def arm_state(seq: int, arm: str = "left") -> ArmState:
    rng = np.random.default_rng(SEED + seq)
    return ArmState(
        stamp_ns=seq * 1_000_000,
        seq=seq,
        arm=arm,
        q_rad=rng.normal(size=7),
        dq_rad_s=rng.normal(size=7),
        tau_J_Nm=rng.normal(size=7),
        O_T_EE=np.eye(4).reshape(-1, order="F"),
        O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=rng.normal(size=6),
        O_F_ff_K=np.zeros(6),
        control_command_success_rate=1.0,
        mp_id=0,
        grasping=False,
        wall_ns=time.monotonic_ns(),
    )


def status(code: str) -> SimStatus:
    return SimStatus(
        stamp_ns=0, seq=0, level="info", code=code, arm="", field="", message="", mp_id=0, wall_ns=0
    )


POLL_S = 0.002  # how often a wait re-checks its condition [s]


def wait_until(predicate: Callable[[], object], timeout_s: float = WAIT_S) -> bool:
    """Poll ``predicate`` until it is truthy or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(POLL_S)
    return True


class Errors:
    """An on_error hook that records what it is given."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, Exception]] = []

    def __call__(self, key: str, exc: Exception) -> None:
        self.seen.append((key, exc))


@pytest.fixture
def network() -> Iterator[tuple[InMemoryBus, InMemoryBus, Errors]]:
    """Two in-memory "processes" on one network; the second records its errors."""
    shared = InMemoryNetwork()
    errors = Errors()
    with InMemoryBus(shared) as sender, InMemoryBus(shared, on_error=errors) as receiver:
        yield sender, receiver, errors


# --------------------------------------------------------------------------- in-memory pub/sub


def test_a_message_published_on_one_bus_arrives_decoded_on_another(network) -> None:
    sender, receiver, _ = network
    got: list[ArmState] = []
    receiver.subscribe(KEYS.arm_state("left"), got.append, expect=ArmState)

    sent = arm_state(1)

    sender.publisher(KEYS.arm_state("left")).put(sent)

    assert got == [sent]
    assert got[0] is not sent and not got[0].q_rad.flags.writeable  # it went through the codec


def test_a_wildcard_subscription_hears_every_arm_and_nothing_else(network) -> None:
    sender, receiver, _ = network
    got: list[Message] = []
    receiver.subscribe(KEYS.arm_state_all(), got.append)

    sender.publisher(KEYS.arm_state("left")).put(arm_state(1, "left"))
    sender.publisher(KEYS.arm_state("right")).put(arm_state(2, "right"))
    sender.publisher(KEYS.sim_status()).put(status("holding"))
    sender.publisher(Keys("other").arm_state("left")).put(arm_state(3))

    assert [(m.seq, m.arm) for m in got if isinstance(m, ArmState)] == [(1, "left"), (2, "right")]
    assert len(got) == 2


def test_a_payload_that_fails_to_decode_is_counted_reported_and_skipped(network) -> None:
    sender, receiver, errors = network
    got: list[Message] = []
    receiver.subscribe(KEYS.arm_state("left"), got.append)

    sender.put_raw(KEYS.arm_state("left"), b"\x00 not a message")
    sender.publisher(KEYS.arm_state("left")).put(arm_state(2))

    assert receiver.decode_errors == 1
    assert [m.seq for m in got] == [2]
    [(key, exc)] = errors.seen
    assert key == KEYS.arm_state("left") and isinstance(exc, MessageError)


def test_a_message_of_another_kind_than_expected_counts_as_a_decode_error(network) -> None:
    sender, receiver, errors = network
    got: list[ArmState] = []
    receiver.subscribe(KEYS.arm_state("left"), got.append, expect=ArmState)

    sender.publisher(KEYS.arm_state("left")).put(status("oops"))

    assert got == [] and receiver.decode_errors == 1
    assert "expected kind 'arm_state'" in str(errors.seen[0][1])


def test_a_callback_that_raises_is_logged_and_later_messages_still_arrive(network, caplog) -> None:
    sender, receiver, _ = network
    got: list[int] = []

    def fragile(msg: ArmState) -> None:
        if msg.seq == 1:
            raise RuntimeError("callback bug")
        got.append(msg.seq)

    receiver.subscribe(KEYS.arm_state("left"), fragile, expect=ArmState)
    publisher = sender.publisher(KEYS.arm_state("left"))
    publisher.put(arm_state(1))
    publisher.put(arm_state(2))

    assert got == [2] and receiver.callback_errors == 1
    assert "callback bug" in caplog.text


def test_subscribe_raw_hands_over_the_key_and_the_bytes(network) -> None:
    sender, receiver, _ = network
    got: list[tuple[str, bytes]] = []
    receiver.subscribe_raw(KEYS.everything(), lambda key, data: got.append((key, data)))

    sender.put_raw(KEYS.sim_status(), b"anything")

    assert got == [(KEYS.sim_status(), b"anything")]
    assert receiver.decode_errors == 0


def test_an_undeclared_subscription_hears_nothing_more(network) -> None:
    sender, receiver, _ = network
    got: list[Message] = []
    subscription = receiver.subscribe(KEYS.sim_status(), got.append)
    publisher = sender.publisher(KEYS.sim_status())
    publisher.put(status("a"))

    subscription.undeclare()
    publisher.put(status("b"))

    assert [m.code for m in got if isinstance(m, SimStatus)] == ["a"]
    assert not publisher.matching


def test_publisher_matching_tells_whether_anyone_listens(network) -> None:
    sender, receiver, _ = network
    publisher = sender.publisher(KEYS.arm_state("left"))
    assert not publisher.matching

    receiver.subscribe(KEYS.arm_state_all(), lambda msg: None)

    assert publisher.matching


def test_a_closed_bus_refuses_to_publish() -> None:
    bus = InMemoryBus()
    publisher = bus.publisher(KEYS.sim_status())
    bus.close()

    with pytest.raises(ClipFixError, match="closed"):
        publisher.put(status("late"))
    with pytest.raises(ClipFixError, match="closed"):
        bus.subscribe(KEYS.sim_status(), lambda msg: None)
    bus.close()  # idempotent


# --------------------------------------------------------------------------- in-memory queues


def test_a_keep_latest_queue_drops_the_oldest_when_full(network) -> None:
    sender, receiver, _ = network
    inbox = receiver.queue(KEYS.arm_state("left"), maxlen=3, keep_latest=True, expect=ArmState)
    publisher = sender.publisher(KEYS.arm_state("left"))

    for seq in range(10):
        publisher.put(arm_state(seq))

    assert [m.seq for m in inbox.drain()] == [7, 8, 9]
    assert inbox.try_recv() is None


def test_a_fifo_queue_delivers_everything_in_order_by_holding_the_sender_back(network) -> None:
    sender, receiver, _ = network
    inbox = receiver.queue(KEYS.estimator_event("cci"), maxlen=2, keep_latest=False, expect=SimStatus)
    publisher = sender.publisher(KEYS.estimator_event("cci"), drop=False)
    codes = [f"event{i}" for i in range(20)]
    producer = threading.Thread(target=lambda: [publisher.put(status(c)) for c in codes])

    producer.start()
    got: list[str] = []
    while len(got) < len(codes) and (msg := inbox.recv(timeout_s=WAIT_S)) is not None:
        got.append(msg.code)
    producer.join(WAIT_S)

    assert got == codes


def test_a_queue_skips_bad_payloads_and_counts_them(network) -> None:
    sender, receiver, _ = network
    inbox = receiver.queue(KEYS.sim_status(), maxlen=8, keep_latest=False)

    sender.put_raw(KEYS.sim_status(), b"junk")
    sender.put_raw(KEYS.sim_status(), encode(status("good")))

    assert [m.code for m in inbox.drain() if isinstance(m, SimStatus)] == ["good"]
    assert receiver.decode_errors == 1


def test_recv_waits_for_a_message_and_gives_none_on_timeout(network) -> None:
    sender, receiver, _ = network
    inbox = receiver.queue(KEYS.sim_status(), maxlen=1, keep_latest=True)

    started = time.monotonic()
    assert inbox.recv(timeout_s=SHORT_S) is None
    assert time.monotonic() - started >= SHORT_S * 0.9

    timer = threading.Timer(SHORT_S, lambda: sender.publisher(KEYS.sim_status()).put(status("x")))
    timer.start()
    msg = inbox.recv(timeout_s=WAIT_S)
    timer.join()
    assert isinstance(msg, SimStatus) and msg.code == "x"


def test_a_queue_needs_a_positive_maxlen(network) -> None:
    _, receiver, _ = network

    with pytest.raises(ConfigError, match="maxlen=0 is invalid"):
        receiver.queue(KEYS.sim_status(), maxlen=0, keep_latest=True)


def test_a_raw_queue_hands_over_the_payloads_as_sent_and_decodes_nothing(network) -> None:
    sender, receiver, _ = network
    inbox = receiver.queue_raw(KEYS.arm_state_all(), maxlen=2, keep_latest=True)

    sender.put_raw(KEYS.arm_state("left"), b"junk")
    for seq in range(3):
        sender.publisher(KEYS.arm_state("right")).put(arm_state(seq))

    got = inbox.drain()
    assert [key for key, _ in got] == [KEYS.arm_state("right")] * 2
    assert [decode(data).seq for _, data in got] == [1, 2]  # the oldest went first
    assert receiver.decode_errors == 0
    assert inbox.try_recv() is None


def test_a_raw_queue_needs_a_positive_maxlen(network) -> None:
    _, receiver, _ = network

    with pytest.raises(ConfigError, match="maxlen=-1 is invalid"):
        receiver.queue_raw(KEYS.sim_status(), maxlen=-1, keep_latest=False)


# --------------------------------------------------------------------------- in-memory liveliness


def test_a_token_is_seen_while_declared_and_gone_after_undeclare(network) -> None:
    sender, receiver, _ = network
    events: list[tuple[str, bool]] = []
    receiver.watch_alive(KEYS.alive_all(), lambda key, alive: events.append((key, alive)))

    token = sender.declare_alive(KEYS.alive("sim", "sim0"))
    assert receiver.alive_now(KEYS.alive_all()) == {KEYS.alive("sim", "sim0")}
    token.undeclare()

    assert receiver.alive_now(KEYS.alive_all()) == set()
    assert events == [(KEYS.alive("sim", "sim0"), True), (KEYS.alive("sim", "sim0"), False)]


def test_watching_with_history_reports_tokens_already_alive(network) -> None:
    sender, receiver, _ = network
    sender.declare_alive(KEYS.alive("sim", "sim0"))
    with_history: list[tuple[str, bool]] = []
    without: list[tuple[str, bool]] = []

    receiver.watch_alive(KEYS.alive_all(), lambda k, a: with_history.append((k, a)))
    receiver.watch_alive(KEYS.alive_all(), lambda k, a: without.append((k, a)), history=False)

    assert with_history == [(KEYS.alive("sim", "sim0"), True)]
    assert without == []


def test_closing_a_bus_takes_its_tokens_away(network) -> None:
    sender, receiver, _ = network
    events: list[tuple[str, bool]] = []
    receiver.watch_alive(KEYS.alive_all(), lambda key, alive: events.append((key, alive)))
    sender.declare_alive(KEYS.alive("estimator", "est0"))

    sender.close()

    assert events[-1] == (KEYS.alive("estimator", "est0"), False)
    assert receiver.alive_now(KEYS.alive_all()) == set()


def test_wait_alive_returns_once_every_expression_has_a_token(network) -> None:
    sender, receiver, _ = network
    wanted = [KEYS.alive("sim", "sim0"), KEYS.alive_role("estimator")]
    sender.declare_alive(KEYS.alive("sim", "sim0"))
    assert receiver.wait_alive(wanted, timeout_s=SHORT_S) is False

    timer = threading.Timer(SHORT_S, sender.declare_alive, [KEYS.alive("estimator", "est0")])
    timer.start()
    assert receiver.wait_alive(wanted, timeout_s=WAIT_S) is True
    timer.join()
    assert receiver.wait_alive(KEYS.alive("sim", "sim0"), timeout_s=0.0) is True


def test_wait_alive_gives_up_as_soon_as_until_is_true(network) -> None:
    _, receiver, _ = network
    stop = threading.Event()
    threading.Timer(SHORT_S, stop.set).start()
    t0 = time.monotonic()
    assert receiver.wait_alive(KEYS.alive("sim", "sim0"), timeout_s=60.0, until=stop.is_set) is False
    assert time.monotonic() - t0 < WAIT_S  # not the 60 s timeout


# --------------------------------------------------------------------------- in-memory queries


def test_a_queryable_answers_a_query_with_a_message(network) -> None:
    sender, receiver, _ = network
    asked: list[bytes | None] = []

    def answer(payload: bytes | None) -> SimStatus:
        asked.append(payload)
        return status("running")

    sender.serve(KEYS.supervisor_query("status"), answer)

    replies = receiver.query(KEYS.supervisor_query("status"), b"verbose", expect=SimStatus)

    assert [r.code for r in replies] == ["running"]
    assert asked == [b"verbose"]


def test_a_queryable_that_raises_sends_an_error_reply_instead_of_crashing(network) -> None:
    sender, receiver, errors = network

    def broken(payload: bytes | None) -> Message:
        raise ValueError("no status yet")

    sender.serve(KEYS.supervisor_query("status"), broken)

    assert receiver.query(KEYS.supervisor_query("status")) == []
    [(_, exc)] = errors.seen
    assert isinstance(exc, QueryError) and "ValueError: no status yet" in str(exc)
    # the queryable still answers afterwards
    assert receiver.query(KEYS.supervisor_query("status")) == []
    assert len(errors.seen) == 2


def test_a_query_nobody_serves_gets_no_replies(network) -> None:
    _, receiver, errors = network

    assert receiver.query(KEYS.supervisor_query("abort")) == []
    assert errors.seen == []


# --------------------------------------------------------------------------- configuration


def test_the_default_config_listens_on_loopback_only_and_does_not_scout() -> None:
    config = json.loads(BusConfig(connect=(DEFAULT_ENDPOINT,)).to_json5())

    assert config["mode"] == "peer"
    assert config["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    assert config["connect"]["endpoints"] == [DEFAULT_ENDPOINT]
    assert config["scouting"]["multicast"]["enabled"] is False


def test_explicit_endpoints_and_scouting_reach_the_zenoh_config() -> None:
    config = BusConfig(listen=("tcp/127.0.0.1:7000",), multicast_scouting=True)

    parsed = json.loads(config.to_json5())
    config.to_zenoh_config()  # zenoh accepts it

    assert parsed["listen"]["endpoints"] == ["tcp/127.0.0.1:7000"]
    assert parsed["scouting"]["multicast"]["enabled"] is True


@pytest.mark.parametrize("endpoint", ["127.0.0.1:7447", "tcp/127.0.0.1", "tcp//:7447", "tcp/host:99999", ""])
def test_an_endpoint_that_is_not_proto_host_port_is_rejected(endpoint: str) -> None:
    with pytest.raises(ConfigError, match="connect=.* must look like proto/host:port"):
        BusConfig(connect=(endpoint,))


def test_ipv6_and_hostname_endpoints_are_accepted() -> None:
    BusConfig(connect=("tcp/[::1]:7447", "tcp/localhost:7447", "udp/10.0.0.2:7447"))


def test_a_client_needs_something_to_connect_to_and_cannot_listen() -> None:
    with pytest.raises(ConfigError, match="connect=\\(\\) is invalid"):
        BusConfig(mode="client")
    with pytest.raises(ConfigError, match="listen="):
        BusConfig(mode="client", connect=(DEFAULT_ENDPOINT,), listen=("tcp/127.0.0.1:1",))
    with pytest.raises(ConfigError, match="mode='router'"):
        BusConfig(mode="router")  # type: ignore[arg-type]


def test_bus_flags_default_to_connecting_to_the_hub() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)

    config = BusConfig.from_args(parser.parse_args([]))

    assert config == BusConfig(connect=(DEFAULT_ENDPOINT,))


def test_repeated_bus_flags_replace_the_defaults_instead_of_adding_to_them() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser, default_listen=("tcp/127.0.0.1:7447",), default_connect=())

    args = ["--listen", "tcp/127.0.0.1:9000", "--listen", "tcp/127.0.0.1:9001", "--scout"]
    config = BusConfig.from_args(parser.parse_args([*args, "--connect", "tcp/10.0.0.1:7447"]))

    assert config.listen == ("tcp/127.0.0.1:9000", "tcp/127.0.0.1:9001")
    assert config.connect == ("tcp/10.0.0.1:7447",)
    assert config.multicast_scouting is True and config.mode == "peer"
    assert BusConfig.from_args(parser.parse_args([])).listen == ("tcp/127.0.0.1:7447",)


# --------------------------------------------------------------------------- Shutdown


def test_shutdown_turns_a_signal_into_a_request_and_restores_the_old_handler() -> None:
    previous_calls: list[int] = []
    old = signal.signal(signal.SIGUSR1, lambda signum, frame: previous_calls.append(signum))
    try:
        shutdown = Shutdown(signals=(signal.SIGUSR1,))
        assert not shutdown.requested

        os.kill(os.getpid(), signal.SIGUSR1)

        assert shutdown.wait(WAIT_S) and shutdown.requested
        assert previous_calls == []
        shutdown.restore()
        os.kill(os.getpid(), signal.SIGUSR1)
        assert wait_until(lambda: previous_calls == [signal.SIGUSR1])
    finally:
        signal.signal(signal.SIGUSR1, old)


def test_a_second_signal_falls_through_to_the_previous_handler() -> None:
    previous_calls: list[int] = []
    old = signal.signal(signal.SIGUSR1, lambda signum, frame: previous_calls.append(signum))
    try:
        shutdown = Shutdown(signals=(signal.SIGUSR1,))
        os.kill(os.getpid(), signal.SIGUSR1)
        assert shutdown.wait(WAIT_S)

        os.kill(os.getpid(), signal.SIGUSR1)

        assert wait_until(lambda: previous_calls == [signal.SIGUSR1])
    finally:
        signal.signal(signal.SIGUSR1, old)


def test_shutdown_made_off_the_main_thread_installs_no_handler() -> None:
    before = signal.getsignal(signal.SIGUSR1)
    made: list[Shutdown] = []
    thread = threading.Thread(target=lambda: made.append(Shutdown(signals=(signal.SIGUSR1,))))
    thread.start()
    thread.join(WAIT_S)

    assert signal.getsignal(signal.SIGUSR1) is before
    made[0].request()
    assert made[0].requested


# --------------------------------------------------------------------------- zenoh on loopback


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture
def zenoh_pair() -> Iterator[tuple[ZenohBus, ZenohBus, Errors]]:
    """A hub listening on a free loopback port and a peer connected to it."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    errors = Errors()
    with (
        ZenohBus(BusConfig(listen=(endpoint,))) as hub,
        ZenohBus(BusConfig(connect=(endpoint,)), on_error=errors) as peer,
    ):
        yield hub, peer, errors


def test_zenoh_carries_an_arm_state_from_one_session_to_another(zenoh_pair) -> None:
    hub, peer, _ = zenoh_pair
    got: list[ArmState] = []
    arrived = threading.Event()

    def on_state(msg: ArmState) -> None:
        got.append(msg)
        arrived.set()

    peer.subscribe(KEYS.arm_state("left"), on_state, expect=ArmState)
    publisher = hub.publisher(KEYS.arm_state("left"), express=True)
    assert wait_until(lambda: publisher.matching)

    sent = arm_state(5)
    publisher.put(sent)

    assert arrived.wait(WAIT_S)
    assert got == [sent]


def _thread_name() -> str:
    with open(f"/proc/self/task/{threading.get_native_id()}/comm") as f:
        return f.read().strip()


@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="thread names from Linux /proc")
def test_an_inline_subscription_runs_on_zenohs_network_thread_and_checks_as_usual(zenoh_pair) -> None:
    hub, peer, errors = zenoh_pair
    inline: list[tuple[ArmState, str]] = []
    handed: list[str] = []
    peer.subscribe(
        KEYS.arm_state("left"), lambda m: inline.append((m, _thread_name())), expect=ArmState, inline=True
    )
    peer.subscribe(KEYS.arm_state("left"), lambda m: handed.append(_thread_name()), expect=ArmState)
    publisher = hub.publisher(KEYS.arm_state("left"), drop=False)
    assert wait_until(lambda: publisher.matching)

    hub.put_raw(KEYS.arm_state("left"), b"\xc1\xc1 garbage")  # still counted and skipped
    sent = arm_state(7)
    publisher.put(sent)

    assert wait_until(lambda: len(inline) == 1 and len(handed) == 1)
    assert inline[0][0] == sent
    assert inline[0][1].startswith("rx-"), inline[0][1]  # zenoh's receive threads are rx-0, rx-1, ...
    assert not handed[0].startswith("rx-"), handed[0]
    assert peer.decode_errors == 2 and len(errors.seen) == 2  # once for each subscription


def test_zenoh_counts_a_malformed_payload_and_still_delivers_the_next_sample(zenoh_pair) -> None:
    hub, peer, errors = zenoh_pair
    got: list[Message] = []
    peer.subscribe(KEYS.arm_state("left"), got.append)
    publisher = hub.publisher(KEYS.arm_state("left"), drop=False)
    assert wait_until(lambda: publisher.matching)

    hub.put_raw(KEYS.arm_state("left"), b"\xc1\xc1 garbage")
    assert wait_until(lambda: peer.decode_errors == 1)
    publisher.put(arm_state(6))

    assert wait_until(lambda: len(got) == 1)
    assert isinstance(got[0], ArmState) and got[0].seq == 6
    assert errors.seen[0][0] == KEYS.arm_state("left")
    assert peer.decode_errors == 1 and peer.callback_errors == 0


def test_a_zenoh_fifo_queue_delivers_every_command_in_order(zenoh_pair) -> None:
    hub, peer, _ = zenoh_pair
    inbox = peer.queue(KEYS.gripper_command("left"), maxlen=16, keep_latest=False)
    publisher = hub.publisher(KEYS.gripper_command("left"), drop=False)
    assert wait_until(lambda: publisher.matching)

    hub.put_raw(KEYS.gripper_command("left"), b"junk")
    for seq in range(5):
        publisher.put(GripperCommand(stamp_ns=seq, seq=seq, arm="left", commander="t", grasp=True))

    got = [inbox.recv(timeout_s=WAIT_S) for _ in range(5)]
    assert [m.seq for m in got if m is not None] == [0, 1, 2, 3, 4]
    assert peer.decode_errors == 1


def test_a_zenoh_raw_queue_hands_over_every_payload_undecoded(zenoh_pair) -> None:
    hub, peer, _ = zenoh_pair
    inbox = peer.queue_raw(KEYS.arm_state_all(), maxlen=16, keep_latest=False)
    publisher = hub.publisher(KEYS.arm_state("left"), drop=False)
    assert wait_until(lambda: publisher.matching)

    hub.put_raw(KEYS.arm_state("left"), b"junk")
    publisher.put(arm_state(4))

    got = [inbox.recv(timeout_s=WAIT_S) for _ in range(2)]
    assert got[0] == (KEYS.arm_state("left"), b"junk")
    assert got[1] is not None and decode(got[1][1]).seq == 4
    assert peer.decode_errors == 0


def test_a_zenoh_token_appears_and_disappears_when_its_session_closes(zenoh_pair) -> None:
    hub, peer, _ = zenoh_pair
    token_key = KEYS.alive("sim", "sim0")
    gone = threading.Event()
    peer.watch_alive(
        KEYS.alive_all(), lambda key, alive: gone.set() if key == token_key and not alive else None
    )

    hub.declare_alive(token_key)

    assert peer.wait_alive(token_key, timeout_s=WAIT_S)
    assert peer.alive_now(KEYS.alive_all()) == {token_key}
    hub.close()
    assert gone.wait(WAIT_S)
    assert peer.alive_now(KEYS.alive_all(), timeout_s=SHORT_S) == set()


def test_a_zenoh_queryable_answers_and_turns_a_handler_error_into_an_error_reply(
    zenoh_pair,
) -> None:
    hub, peer, errors = zenoh_pair

    def answer(payload: bytes | None) -> SimStatus:
        if payload == b"break":
            raise RuntimeError("handler bug")
        return status("running")

    hub.serve(KEYS.supervisor_query("status"), answer)
    key = KEYS.supervisor_query("status")
    replies: list[SimStatus] = []

    def answered() -> bool:  # the queryable's declaration needs a moment to reach the peer
        replies.extend(peer.query(key, expect=SimStatus))
        return bool(replies)

    assert wait_until(answered)

    assert [r.code for r in replies] == ["running"]
    started = time.monotonic()
    assert peer.query(key, b"break", timeout_s=WAIT_S) == []
    # the error reply ends the query; it does not run into the timeout, even though
    # pytest's log capture keeps the handler's traceback alive
    assert time.monotonic() - started < WAIT_S / 2
    assert any(isinstance(exc, QueryError) and "handler bug" in str(exc) for _, exc in errors.seen)


def test_zenoh_bus_satisfies_the_bus_protocol_and_closes_its_session() -> None:
    bus: Bus = ZenohBus(BusConfig())
    with bus:
        bus.declare_alive(KEYS.alive("test", "self"))
        assert bus.alive_now(KEYS.alive_all()) == {KEYS.alive("test", "self")}

    assert isinstance(bus, ZenohBus) and bus._session.is_closed()
    with pytest.raises(ClipFixError, match="closed"):
        bus.put_raw(KEYS.sim_status(), b"")
