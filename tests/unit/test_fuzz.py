"""services.tools.fuzz: every payload it makes is refused by its reader, by decode or by rule, never taken."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from common.errors import MessageError
from common.wire.keys import Keys
from common.wire.messages import ArmState, ClockAck, Indicators, MPCommand, decode, max_payload_bytes
from services.tools.fuzz import CASES, COUNT, DECODABLE_OK, FUZZ_COMMANDER, HUGE_SEQ_MIN, Fuzzer, targets

KEYS = Keys("fuzz")
EPOCH = 1234
PAYLOADS = 3000


def _refused_by_rule(msg: object) -> bool:
    """What a reader refuses by its own rule (``common.streams``, the lock-step clock, the sim's limits)."""
    if isinstance(msg, ArmState | Indicators | ClockAck):
        return msg.seq >= HUGE_SEQ_MIN
    if isinstance(msg, MPCommand):
        unit = all(
            abs(float(np.linalg.norm(q)) - 1.0) < 1e-6 for q in (msg.frame_quat_wxyz, msg.target_quat_wxyz)
        )
        return msg.commander == FUZZ_COMMANDER and (float(msg.stiffness_n_m.max()) >= 1e308 or not unit)
    return False


def test_no_payload_is_a_message_its_reader_would_take() -> None:
    fuzzer = Fuzzer(KEYS, EPOCH, np.random.default_rng(0))
    cases: Counter[str] = Counter()
    decodable: Counter[str] = Counter()
    for target, case, data in fuzzer.payloads(PAYLOADS):
        cases[case] += 1
        if len(data) > max_payload_bytes(target.kind):
            continue  # refused unread
        try:
            msg = decode(data, target.kind)
        except MessageError:
            continue
        decodable[case] += 1
        assert type(msg) in DECODABLE_OK, (target.key, case, msg)
        assert _refused_by_rule(msg), (target.key, case, msg)
    assert set(cases) == set(CASES)  # every case was made
    assert decodable["huge_seq"] > 0  # control: the rule-refused ones do decode


def test_payloads_go_to_every_key_a_process_reads() -> None:
    fuzzer = Fuzzer(KEYS, EPOCH, np.random.default_rng(1))
    keys = Counter(t.key for t, _, _ in fuzzer.payloads(len(targets(KEYS)) * 3))
    assert set(keys) == {t.key for t in targets(KEYS)} and set(keys.values()) == {3}


def test_the_same_seed_makes_the_same_payloads() -> None:
    a = [d for _, _, d in Fuzzer(KEYS, EPOCH, np.random.default_rng(5)).payloads(200)]
    b = [d for _, _, d in Fuzzer(KEYS, EPOCH, np.random.default_rng(5)).payloads(200)]
    assert a == b


def test_the_default_count_is_at_least_ten_thousand() -> None:
    assert COUNT >= 10_000


@pytest.mark.parametrize("kind", [t.kind for t in targets(KEYS)])
def test_a_wrong_kind_on_a_key_is_never_of_the_key_s_own_kind(kind: type) -> None:
    fuzzer = Fuzzer(KEYS, EPOCH, np.random.default_rng(2))
    t = next(t for t in targets(KEYS) if t.kind is kind)
    for _ in range(20):
        with pytest.raises(MessageError):
            decode(fuzzer.make(t, "wrong_kind"), kind)
