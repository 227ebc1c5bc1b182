"""common.access and the bus's credentials: the ACL it generates, the files it writes, and a real
zenoh router that enforces them (allowed writes arrive, denied ones do not, strangers are refused)."""

from __future__ import annotations

import json
import os
import stat
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from common.access import (
    CREDENTIALS_FILE,
    PRIVATE_DIR,
    PRIVATE_FILE,
    CredentialSet,
    Identity,
    acl_config,
    grants,
    read_users,
    router_config,
    write_credentials,
)
from common.bus import BusConfig, Credentials, ZenohBus
from common.errors import ClipFixError, ConfigError
from common.wire.keys import Keys
from common.wire.messages import SimStatus
from services.launch.processes import free_port

KEYS = Keys("acl")
WAIT_S = 10.0  # upper bound for a sample to cross the router on loopback [s]
ROGUE_TIMEOUT_S = 2.0  # how long a refused client retries before its open fails [s]
SYNC_PERIOD_S = 0.2  # how often a sender retries until the router has routed one sample [s]


# --------------------------------------------------------------------------- the rules


def allowed(
    config: dict[str, Any], identity: Identity, message: str, key: str, flow: str = "ingress"
) -> bool:
    """What zenoh decides for one message, by its documented rule (default deny, a rule's key
    expression must include the message's): a slow reference of the generated config."""
    rules = {r["id"]: r for r in config["rules"]}
    for policy in config["policies"]:
        subjects = [s for s in config["subjects"] if s["id"] in policy["subjects"]]
        if not any(str(identity) in s["usernames"] for s in subjects):
            continue
        for rule_id in policy["rules"]:
            r = rules[rule_id]
            applies = message in r["messages"] and flow in r["flows"] and r["permission"] == "allow"
            if applies and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"]):
                return True
    return False


def writers(message: str, key: str) -> set[Identity]:
    config = acl_config(KEYS)
    return {i for i in Identity if allowed(config, i, message, key)}


def test_only_the_supervisor_may_command_an_arm_drive_a_gripper_renew_or_abort() -> None:
    for key in (KEYS.arm_command("left"), KEYS.gripper_command("right"), "clipfix/acl/arm/left/renew"):
        assert writers("put", key) == {Identity.SUPERVISOR}, key
    assert writers("query", KEYS.supervisor_query("abort")) == {Identity.SUPERVISOR}
    assert writers("declare_queryable", KEYS.supervisor_query("abort")) == {Identity.SUPERVISOR}


def test_only_the_estimator_may_report_contacts_and_only_the_sim_may_report_states() -> None:
    for key in (KEYS.estimator_reflex("cci"), KEYS.estimator_event("cci"), KEYS.estimator_indicators()):
        assert writers("put", key) == {Identity.ESTIMATOR}, key
    for key in (KEYS.arm_state("left"), KEYS.sim_status(), KEYS.sim_truth(), KEYS.sim_shape()):
        assert writers("put", key) == {Identity.SIM}, key


def test_each_liveliness_token_belongs_to_one_identity() -> None:
    assert writers("liveliness_token", KEYS.alive("commander", "supervisor")) == {Identity.SUPERVISOR}
    assert writers("liveliness_token", KEYS.alive("commander", "rogue")) == {Identity.SUPERVISOR}
    assert writers("liveliness_token", KEYS.alive("clock", "supervisor")) == {Identity.SUPERVISOR}
    assert writers("liveliness_token", KEYS.alive("clock", "vision")) == {Identity.VISION}
    assert writers("liveliness_token", KEYS.alive("sim", "sim")) == {Identity.SIM}
    assert writers("liveliness_token", KEYS.alive("estimator", "estimator")) == {Identity.ESTIMATOR}


def test_the_recorder_and_the_view_write_nothing_but_everyone_reads_the_cell() -> None:
    config = acl_config(KEYS)
    for identity in (Identity.RECORDER, Identity.VIEW):
        for key in (KEYS.arm_command("left"), KEYS.sim_status(), KEYS.supervisor_status()):
            assert not allowed(config, identity, "put", key)
    for identity in Identity:
        assert allowed(config, identity, "declare_subscriber", KEYS.everything())
        assert allowed(config, identity, "declare_liveliness_subscriber", KEYS.alive_all())
        assert allowed(config, identity, "query", KEYS.supervisor_query("status"))
        assert allowed(config, identity, "put", KEYS.arm_command("left"), flow="egress")


def test_nothing_is_allowed_outside_the_cell_and_nobody_may_delete() -> None:
    config = acl_config(KEYS)
    for identity in Identity:
        for message in ("put", "declare_subscriber", "query", "liveliness_token"):
            assert not allowed(config, identity, message, "clipfix/other/arm/left/command")
            assert not allowed(config, identity, message, "**")
        assert not allowed(config, identity, "delete", KEYS.arm_command("left"))


def test_every_granted_key_lies_in_the_cell_and_the_acl_denies_by_default() -> None:
    config = acl_config(KEYS)
    assert config["enabled"] is True
    assert config["default_permission"] == "deny"
    cell = zenoh.KeyExpr(KEYS.everything())
    for rule in config["rules"]:
        for k in rule["key_exprs"]:
            assert cell.includes(zenoh.KeyExpr(k)), k
    for g in grants(KEYS).values():
        for k in (*g.put, *g.tokens, *g.queries, *g.queryables):
            assert cell.includes(zenoh.KeyExpr(k)), k
    # no interface subjects: see docs/security.md
    assert all(set(s) == {"id", "usernames"} for s in config["subjects"])


def test_the_router_config_listens_only_where_told_and_zenoh_parses_it(tmp_path: Path) -> None:
    config = router_config(("tcp/127.0.0.1:7999",), tmp_path / "users", KEYS)
    zenoh.Config.from_json5(json.dumps(config))
    assert config["mode"] == "router"
    assert config["listen"]["endpoints"] == ["tcp/127.0.0.1:7999"]
    assert config["scouting"]["multicast"]["enabled"] is False
    with pytest.raises(ConfigError, match="listen"):
        router_config((), tmp_path / "users", KEYS)


# --------------------------------------------------------------------------- the files


def mode_of(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_credentials_are_written_readable_by_the_user_alone(tmp_path: Path) -> None:
    old = os.umask(0o022)  # a permissive umask must not loosen them
    try:
        creds = write_credentials(tmp_path / "creds")
    finally:
        os.umask(old)

    assert mode_of(creds.directory) == PRIVATE_DIR
    assert mode_of(creds.users_file) == PRIVATE_FILE
    assert mode_of(creds.users_file.parent) == PRIVATE_DIR
    users = read_users(creds.users_file)
    assert set(users) == {str(i) for i in Identity}
    for identity in Identity:
        path = creds.file(identity)
        assert path.name == CREDENTIALS_FILE
        assert mode_of(path) == PRIVATE_FILE and mode_of(path.parent) == PRIVATE_DIR
        c = Credentials.read(path)
        assert c.user == str(identity) and c.password == users[c.user]
    assert len(set(users.values())) == len(users)  # fresh and distinct


def test_two_runs_get_different_passwords(tmp_path: Path) -> None:
    a = read_users(write_credentials(tmp_path / "a").users_file)
    b = read_users(write_credentials(tmp_path / "b").users_file)
    assert all(a[u] != b[u] for u in a)


def test_credentials_are_never_written_over_or_through_a_file_put_there_first(tmp_path: Path) -> None:
    write_credentials(tmp_path / "creds")
    with pytest.raises(ConfigError, match="already holds"):
        write_credentials(tmp_path / "creds")


def test_a_password_shows_in_no_repr_and_no_logged_config() -> None:
    c = Credentials("sim", "s3cret-password-123")
    config = BusConfig(mode="client", connect=("tcp/127.0.0.1:7447",), credentials=c)
    assert "s3cret" not in repr(c) and "s3cret" not in repr(config)
    assert "s3cret" not in config.to_json5()
    assert json.loads(config.to_json5(secrets=True))["transport"]["auth"]["usrpwd"]["password"] == c.password


@pytest.mark.parametrize(
    ("content", "mode", "reason"),
    [
        (None, 0o600, "readable file"),
        ('{"user": "sim", "password": "longenough"}', 0o644, "owner alone"),
        ("not json", 0o600, "must be JSON"),
        ('["sim", "longenough"]', 0o600, "JSON object"),
        ('{"user": "sim"}', 0o600, "JSON object"),
        ('{"user": "sim", "password": "short"}', 0o600, "bad password"),
        ('{"user": "a b", "password": "longenough"}', 0o600, "bad user"),
        ('{"user": "sim", "password": "longenough", "x": 1}', 0o600, "JSON object"),
    ],
)
def test_a_bad_credentials_file_is_refused_with_the_reason(
    tmp_path: Path, content: str | None, mode: int, reason: str
) -> None:
    path = tmp_path / "c.json"
    if content is not None:
        path.write_text(content)
        path.chmod(mode)
    with pytest.raises(ConfigError, match=reason) as info:
        Credentials.read(path)
    assert str(path) in str(info.value)
    assert "longenough" not in str(info.value)


@pytest.mark.parametrize(
    ("content", "reason"), [("", "at least one"), ("sim\n", "user:password"), ("sim:short\n", "password")]
)
def test_a_bad_users_dictionary_is_refused_with_the_line(tmp_path: Path, content: str, reason: str) -> None:
    path = tmp_path / "users"
    path.write_text(content)
    path.chmod(0o600)
    with pytest.raises(ConfigError, match=reason):
        read_users(path)


# --------------------------------------------------------------------------- a real router


@pytest.fixture
def router(tmp_path: Path) -> Iterator[tuple[str, CredentialSet]]:
    """A zenoh router with the cell's ACL and usrpwd authentication on a free loopback port."""
    creds = write_credentials(tmp_path / "creds")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = router_config((endpoint,), creds.users_file, KEYS)
    with zenoh.open(zenoh.Config.from_json5(json.dumps(config))):
        yield endpoint, creds


def client(endpoint: str, creds: CredentialSet | None, identity: Identity) -> ZenohBus:
    credentials = Credentials.read(creds.file(identity)) if creds is not None else None
    return ZenohBus(
        BusConfig(
            mode="client", connect=(endpoint,), credentials=credentials, connect_timeout_s=ROGUE_TIMEOUT_S
        )
    )


class Seen:
    """Raw samples an observer received, by key; an event per key."""

    def __init__(self) -> None:
        self.keys: list[str] = []
        self._cond = threading.Condition()

    def on_sample(self, key: str, data: bytes) -> None:
        with self._cond:
            self.keys.append(key)
            self._cond.notify_all()

    def wait_for(self, key: str, timeout_s: float = WAIT_S) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: key in self.keys, timeout_s)


def sync(observer_seen: Seen, sender: ZenohBus, key: str) -> None:
    """Put on ``key`` until the observer has one: from then on the router knows its subscription."""
    for _ in range(int(WAIT_S / SYNC_PERIOD_S)):
        sender.put_raw(key, b"sync")
        if observer_seen.wait_for(key, SYNC_PERIOD_S):
            return
    pytest.fail(f"nothing ever arrived on {key}")


def test_the_router_forwards_an_allowed_put_and_drops_a_denied_one(router) -> None:
    endpoint, creds = router
    seen = Seen()
    marker = KEYS.estimator_status()
    with (
        client(endpoint, creds, Identity.VIEW) as observer,
        client(endpoint, creds, Identity.SUPERVISOR) as supervisor,
        client(endpoint, creds, Identity.ESTIMATOR) as estimator,
    ):
        observer.subscribe_raw(KEYS.everything(), seen.on_sample)
        sync(seen, supervisor, KEYS.arm_command("left"))  # allowed: the supervisor's

        estimator.put_raw(KEYS.arm_command("right"), b"forged")  # denied: not the estimator's
        estimator.put_raw(KEYS.gripper_command("right"), b"forged")
        supervisor.put_raw(KEYS.estimator_reflex("cci"), b"forged")  # denied: not the supervisor's
        estimator.put_raw(marker, b"marker")  # allowed, after the forged ones on the same link
        supervisor.put_raw(KEYS.supervisor_status(), b"marker")

        assert seen.wait_for(marker), "the estimator's own key never arrived"
        assert seen.wait_for(KEYS.supervisor_status()), "the supervisor's own key never arrived"
    # each marker came after the forged puts of its session, on the same link and in order:
    # had the router forwarded one, it would be here already
    forged = {KEYS.arm_command("right"), KEYS.gripper_command("right"), KEYS.estimator_reflex("cci")}
    assert forged.isdisjoint(seen.keys), seen.keys


def test_a_denied_liveliness_token_never_shows_and_an_allowed_one_does(router) -> None:
    endpoint, creds = router
    with (
        client(endpoint, creds, Identity.VIEW) as observer,
        client(endpoint, creds, Identity.SUPERVISOR) as supervisor,
        client(endpoint, creds, Identity.ESTIMATOR) as estimator,
    ):
        estimator.declare_alive(KEYS.alive("commander", "rogue"))
        estimator.declare_alive(KEYS.alive("estimator", "estimator"))
        supervisor.declare_alive(KEYS.alive("commander", "supervisor"))
        assert observer.wait_alive(
            [KEYS.alive("commander", "supervisor"), KEYS.alive("estimator", "estimator")], WAIT_S
        )
        # the estimator's own token came after the forged one on the same link
        assert observer.alive_now(KEYS.alive_role("commander")) == {KEYS.alive("commander", "supervisor")}


def test_the_abort_query_of_another_identity_gets_no_answer_but_the_status_query_does(router) -> None:
    endpoint, creds = router
    asked: list[bytes | None] = []

    def answer(payload: bytes | None) -> SimStatus:
        asked.append(payload)
        return SimStatus(
            stamp_ns=0, seq=0, level="info", code="ok", arm="", field="", message="", mp_id=0, wall_ns=0
        )

    with (
        client(endpoint, creds, Identity.SUPERVISOR) as supervisor,
        client(endpoint, creds, Identity.ESTIMATOR) as estimator,
    ):
        supervisor.serve(KEYS.supervisor_query("abort"), answer)
        supervisor.serve(KEYS.supervisor_query("status"), answer)
        for _ in range(int(WAIT_S / SYNC_PERIOD_S)):  # the router learns of the queryables a moment later
            if estimator.query(KEYS.supervisor_query("status"), timeout_s=SYNC_PERIOD_S):
                break
        else:
            pytest.fail("the status query was never answered")

        assert estimator.query(KEYS.supervisor_query("abort"), b"forged", timeout_s=SYNC_PERIOD_S) == []
        assert estimator.query(KEYS.supervisor_query("status"), b"after", timeout_s=WAIT_S)
        # the status query went after the abort on the same link: had the router passed the abort
        # on, the supervisor would have been asked it first
        assert b"after" in asked and b"forged" not in asked, asked
        # its own abort is answered
        assert supervisor.query(KEYS.supervisor_query("abort"), b"own", timeout_s=WAIT_S)


@pytest.mark.parametrize("who", ["no credentials", "a wrong password", "an unknown user"])
def test_the_router_refuses_a_session_that_cannot_log_in(router, tmp_path: Path, who: str) -> None:
    endpoint, creds = router
    credentials = {
        "no credentials": None,
        "a wrong password": Credentials("supervisor", "not-the-password"),
        "an unknown user": Credentials("mallory", "whatever-password"),
    }[who]
    config = BusConfig(
        mode="client", connect=(endpoint,), credentials=credentials, connect_timeout_s=ROGUE_TIMEOUT_S
    )
    with pytest.raises(ClipFixError, match="could not open a zenoh client session"):
        ZenohBus(config)
