"""``clipfix-bench system``: reaction time from a contact event to the MP switch applied in the sim.

What is measured. For every contact event of the estimator's ``cci`` detector
that the skill reacts to -- the establishment (state 1, answered with "pause")
and the detachment (state 0, answered with "fixed") -- on one clock,
``time.monotonic_ns()``, which every process on one machine shares:

- t_event: ``ContactEvent.wall_ns``, when the estimator published the event;
- t_applied: when the sim's loop applied the switch, the ``wall_ns`` of its
  "reflex" ``SimStatus`` (the later arm): from there on the tick's torques
  follow the new set-point. The supervisor arms these switches in the sim
  ahead of the event (``sim.reflex``), so this is one bus hop into the sim's
  next tick;
- t_state: ``ArmState.wall_ns`` of the first state of the next MP to come into
  force after the event, the first a subscriber can see: t_applied plus the
  tick's physics and the publish. Both arms count: the later arm's first such
  state; the earlier one is reported as well.

reaction = t_applied - t_event (the target's measure), reaction_state =
t_state - t_event. A switch counts when it is the next MP to come into force
after the event, is the expected one, and comes within ``MATCH_WINDOW_MS``;
``by_reflex`` counts those the sim made by itself (a switch the supervisor
sent after the event has no t_applied and counts only in reaction_state).
Also reported: detection = t_event - the tick's ``ArmState.wall_ns`` (the
later arm of the tick named in ``ContactEvent.stamp_ns``), the estimator's own
latency, which comes before all of this; and ticks = control ticks from the
tick that showed the transition to the first tick under the new MP (1 would
be a switch in the very next tick, as in a single 1 kHz loop). The target is
reaction p99 <= ``TARGET_REACTION_P99_MS``. Events the skill does not answer
as expected are counted and listed with the reason, never dropped; an
expected reaction that comes after the window is counted as late and fails
the target.

The pieces: ``system_reactions`` (what the bench hears and the pairing of events
with switches), ``system_cell`` (one run on a fresh cell of processes), and here
the statistics over every run and the report.
"""

from __future__ import annotations

import argparse
import os
import signal
from collections.abc import Sequence
from types import FrameType
from typing import Any

import numpy as np

from services.launch.processes import keep_cpu_for_the_sim
from services.tools.bench.system_cell import RUN_TIMEOUT_S, RunResult, run_once
from services.tools.bench.system_reactions import (
    MATCH_WINDOW_MS,
    REACTIONS,
    Collector,
    EventRecord,
    Sample,
    Switch,
    Unmatched,
    match,
    state_fields,
    switches,
)

__all__ = [
    "DEFAULT_FIXTURES",
    "MATCH_WINDOW_MS",
    "REACTIONS",
    "RUN_TIMEOUT_S",
    "TARGET_REACTION_P99_MS",
    "Collector",
    "EventRecord",
    "RunResult",
    "Sample",
    "Switch",
    "Unmatched",
    "match",
    "run",
    "run_once",
    "state_fields",
    "stats_ms",
    "summary",
    "switches",
]


TARGET_REACTION_P99_MS = 2.0
DEFAULT_FIXTURES = ("P4", "P3")  # P4: nominal, one iteration; P3: blocked first, 2-3 iterations


def _ticks(samples: Sequence[Sample]) -> dict[str, int] | None:
    """p50, p99, max of the ticks from event to switch; None when empty."""
    if not samples:
        return None
    a = np.asarray([s.ticks for s in samples])
    return {"p50": int(np.percentile(a, 50)), "p99": int(np.ceil(np.percentile(a, 99))), "max": int(a.max())}


def stats_ms(values_ns: Sequence[int]) -> dict[str, float | int] | None:
    """p50, p90, p99, max [ms] and n of a list of durations [ns]; None when empty."""
    if not values_ns:
        return None
    a = np.asarray(values_ns, dtype=float) / 1e6
    out: dict[str, float | int] = {f"p{q}": round(float(np.percentile(a, q)), 4) for q in (50, 90, 99)}
    out["max"] = round(float(a.max()), 4)
    out["n"] = int(a.size)
    return out


# --------------------------------------------------------------------------- the benchmark


def _raise_interrupt(signum: int, _frame: FrameType | None) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """``clipfix-bench system``: ``args.runs`` runs cycling through ``args.fixture``."""
    fixtures = tuple(args.fixture or DEFAULT_FIXTURES)
    if args.runs < 1:
        raise SystemExit(f"clipfix-bench system: --runs must be >= 1, got {args.runs}")
    # as clipfix-launch does: the sim alone on one CPU, this process and the others on the rest
    sim_cpu = None if args.share_cpus else keep_cpu_for_the_sim()
    # SIGTERM unwinds like Ctrl-C, so the children are stopped either way
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        results = [
            run_once(
                fixtures[i % len(fixtures)],
                i,
                scene=args.scene,
                timeout_s=args.run_timeout_s,
                window_ms=args.match_window_ms,
                sim_cpu=sim_cpu,
                secure=args.secure,
                view=getattr(args, "view", False),
            )
            for i in range(args.runs)
        ]
    except KeyboardInterrupt:
        raise SystemExit("clipfix-bench system: interrupted; the processes it started are stopped") from None
    finally:
        signal.signal(signal.SIGTERM, previous)
    samples = [s for r in results for s in r.samples]
    unmatched = [u for r in results for u in r.unmatched]
    reflex = [s.reaction_ns for s in samples if s.reaction_ns is not None]
    reaction = stats_ms(reflex)
    detection = [s.detection_ns for s in samples if s.detection_ns is not None]
    late = sum(u.late for u in unmatched)
    # a switch the supervisor made itself (no reflex) has no applied time: it fails the target
    all_reflex = len(reflex) == len(samples)
    return {
        "bench": "system",
        "n": len(samples),
        "reaction_ms": reaction,
        # how many reflex reactions took longer than the target: the tail behind the p99
        "above_target": sum(r > TARGET_REACTION_P99_MS * 1e6 for r in reflex),
        "ticks": _ticks(samples),
        "by_reflex": len(reflex),
        "reaction_state_ms": stats_ms([s.state_ns for s in samples]),
        "reaction_state_first_arm_ms": stats_ms([s.state_first_arm_ns for s in samples]),
        "detection_ms": stats_ms(detection),
        "by_reaction": {name: sum(s.reaction == name for s in samples) for name in REACTIONS.values()},
        "unmatched_events": len(unmatched),
        # of those, the expected reaction came but after the window: slow, not absent
        "late_reactions": late,
        "runs": len(results),
        "fixtures": list(fixtures),
        "per_run": [r.to_json() for r in results],
        "cpu_count": os.cpu_count(),
        "sim_cpu": sim_cpu,
        "match_window_ms": args.match_window_ms,
        "secure": args.secure,
        "view": getattr(args, "view", False),
        "target_ms": TARGET_REACTION_P99_MS,
        # a reaction slower than the window is left out of the statistics, so it fails the target here
        "pass": reaction is not None
        and float(reaction["p99"]) <= TARGET_REACTION_P99_MS
        and late == 0
        and all_reflex,
    }


def summary(result: dict[str, Any]) -> str:
    """The human-readable report of :func:`run`'s result."""
    runs = result["per_run"]
    lines = [
        "contact event -> MP switch applied in the sim (real processes, sim real-time clock)",
        f"runs: {result['runs']} ("
        + ", ".join(f"{r['fixture']} {r['supervisor']}" for r in runs)
        + f"); cpu_count {result['cpu_count']}",
        f"reactions: {result['n']} ("
        + ", ".join(f"{k} {v}" for k, v in result["by_reaction"].items())
        + f"; {result['by_reflex']} by the sim's reflex"
        + f"); unmatched cci events: {result['unmatched_events']}"
        + f" ({result['late_reactions']} of them answered after the {result['match_window_ms']} ms window)",
    ]
    for r in runs:
        for u in r["unmatched"]:
            lines.append(
                f"  unmatched at {r['fixture']}: state {u['state']} during {u['during']}: {u['reason']}"
            )
    lines.append(f"{'[ms]':24s} {'p50':>8s} {'p90':>8s} {'p99':>8s} {'max':>8s} {'n':>4s}")
    rows = (
        ("reaction (applied)", "reaction_ms"),
        ("  first state out", "reaction_state_ms"),
        ("  ... first arm", "reaction_state_first_arm_ms"),
        ("detection (before)", "detection_ms"),
    )
    for label, key in rows:
        s = result[key]
        if s is None:
            lines.append(f"{label:24s} {'-':>8s}")
        else:
            lines.append(
                f"{label:24s} {s['p50']:8.3f} {s['p90']:8.3f} {s['p99']:8.3f} {s['max']:8.3f} {s['n']:4d}"
            )
    t = result["ticks"]
    if t is not None:
        lines.append(f"{'ticks, event tick -> switch':24s} {t['p50']:8d} {'':8s} {t['p99']:8d} {t['max']:8d}")
    verdict = "PASS" if result["pass"] else "FAIL"
    p99 = result["reaction_ms"]["p99"] if result["reaction_ms"] else float("nan")
    lines.append(
        f"target: reaction p99 <= {result['target_ms']} ms: {verdict} (p99 {p99:.3f} ms; "
        f"{result['above_target']} of {result['by_reflex']} above {result['target_ms']} ms)"
    )
    if result["n"] < 100:
        lines.append(f"note: with n = {result['n']} the p99 is about the max; more --runs for a real tail")
    return "\n".join(lines)
