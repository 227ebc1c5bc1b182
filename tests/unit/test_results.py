"""tests/results.py: two launch results told apart anywhere but in a float's last bits."""

from __future__ import annotations

import json

from tests.results import same_apart_from_wall_clock


def test_results_that_differ_anywhere_but_in_a_float_s_last_bits_are_told_apart() -> None:
    doc = {"fixtures": [{"outcome": "success", "attempts": [{"height_mm": 0.55, "zeta": [0, 1]}]}]}
    assert same_apart_from_wall_clock(doc, json.loads(json.dumps(doc))) == []
    other = json.loads(json.dumps(doc))
    other["fixtures"][0]["attempts"][0]["height_mm"] = 0.56
    assert same_apart_from_wall_clock(doc, other) == [".fixtures[0].attempts[0].height_mm: 0.55 against 0.56"]
    other["fixtures"][0]["attempts"][0]["zeta"] = [0, 1, 0]
    assert len(same_apart_from_wall_clock(doc, other)) == 2
