"""Comparing two clipfix-launch result documents (the JSON of ``--json``), as the e2e tests do."""

from __future__ import annotations

import math
from typing import Any

# What may differ between two runs of one seed: wall-clock fields. The result has none today
# (no duration, no time stamp: sim time alone); one added to it belongs here.
WALL_CLOCK_FIELDS: frozenset[str] = frozenset()
FLOAT_ABS_TOL = 1e-9  # the JSON's floats are rounded (to 0.01 mm, 0.01 N): equal runs print equal ones


def same_apart_from_wall_clock(a: Any, b: Any, path: str = "") -> list[str]:
    """Where two result documents differ (floats within FLOAT_ABS_TOL), wall-clock fields left out."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = (set(a) | set(b)) - WALL_CLOCK_FIELDS
        return [
            d for k in sorted(keys) for d in same_apart_from_wall_clock(a.get(k), b.get(k), f"{path}.{k}")
        ]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items against {len(b)}"]
        return [
            d
            for i, (x, y) in enumerate(zip(a, b, strict=True))
            for d in same_apart_from_wall_clock(x, y, f"{path}[{i}]")
        ]
    if isinstance(a, float) and isinstance(b, float):
        return [] if math.isclose(a, b, rel_tol=0.0, abs_tol=FLOAT_ABS_TOL) else [f"{path}: {a} against {b}"]
    return [] if a == b and type(a) is type(b) else [f"{path}: {a!r} against {b!r}"]
