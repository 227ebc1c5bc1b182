"""Deployed = evaluated: whether the estimator process judged a trial as the in-process estimator did.

Both judgements of one trial are put in one form (``Judgement``): every
detector's events over the whole trial as (detector, new state, tick) and the
indicators of every tick. Ticks count as the sim counts them: the first tick
of a trial is 1. The comparison asks for identity, not closeness: the same
samples went into the same deterministic core, so anything else is a bug to
find, not a tolerance to widen.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.wire.messages import ContactEvent, Indicators
from services.core.estimator import DETECTORS, Output
from services.tools.experiment.trials import INSERTION, TrialPlan, result_of
from sim.trials import TrialRecord

Event = tuple[str, int, int]  # (detector, new state, tick)
# The indicators compared per tick: the core's Output field and the Indicators field that carries it.
INDICATORS = (
    ("f_c_raw", "f_c_raw_n"),
    ("f_push", "f_push_n"),
    ("f_c", "f_c_n"),
    ("rho_e", "rho_e"),
    ("rho_c", "rho_c"),
    ("rho_c_valid", "rho_c_valid"),
    ("mu", "mu"),
    ("sigma", "sigma"),
    ("dfdt", "dfdt_n_s"),
)
STATES = tuple(f"state_{d}" for d in DETECTORS)
# What a comparison finds identical or not (``compare``'s ``identical``), headline first.
VERDICTS = ("events", "truth", "verdicts", "indicators")
COLUMNS = tuple(name for name, _ in INDICATORS) + STATES


@dataclass(frozen=True)
class Judgement:
    """One estimator's judgement of one trial.

    Attributes:
        events: every detector's events over the trial, in the order they came.
        indicators: (ticks, len(COLUMNS)), row ``n - 1`` for tick ``n``; NaN
            where a tick's indicators never came.
    """

    events: list[Event]
    indicators: np.ndarray

    @property
    def ticks(self) -> int:
        return len(self.indicators)


def of_outputs(outputs: Iterable[Output]) -> Judgement:
    """The in-process judgement: the core's output at each tick of the trial, in order."""
    events: list[Event] = []
    rows = []
    for i, o in enumerate(outputs):
        events += [(DETECTORS[d], state, i + 1) for d, state in o.events]
        rows.append([float(getattr(o, name)) for name, _ in INDICATORS] + [float(s) for s in o.states])
    return Judgement(events, np.array(rows, dtype=float).reshape(-1, len(COLUMNS)))


def of_messages(
    events: Sequence[ContactEvent],
    indicators: Sequence[Indicators],
    tick_of_stamp: dict[int, int],
    ticks: int,
) -> Judgement:
    """The estimator process's judgement of ticks 1..``ticks``, from what it published.

    Args:
        events: its contact events, in the order they came.
        indicators: its indicators (any order; a tick's last one counts).
        tick_of_stamp: the sim's tick of each arm-state stamp [ns] of ticks 1..``ticks`` (an
            event names its tick by stamp).
        ticks: the trial's length; what came of later ticks is left out.

    Raises:
        ValueError: an event names a stamp within the trial that no tick of it had.
    """
    out: list[Event] = []
    last = max(tick_of_stamp, default=-1)
    for e in events:
        tick = tick_of_stamp.get(e.stamp_ns)
        if tick is None:
            if e.stamp_ns > last:
                continue  # a tick after the trial's last
            raise ValueError(
                f"event {e.seq} ({e.detector}) at stamp {e.stamp_ns} ns names no tick of the sim"
            )
        if tick <= ticks:
            out.append((e.detector, e.state, tick))
    rows = np.full((ticks, len(COLUMNS)), np.nan)
    for m in indicators:
        if 1 <= m.seq <= ticks:
            rows[m.seq - 1] = [float(getattr(m, f)) for _, f in INDICATORS] + [
                float(getattr(m, s)) for s in STATES
            ]
    return Judgement(out, rows)


def scored(plan: TrialPlan, r: TrialRecord, judged: Judgement) -> dict[str, Any]:
    """A trial's result from a judgement of it, scored as an in-process one is (``result_of``).

    The judgement's events in the record's insertion ticks are the detectors' insertion events,
    at the ticks' times; its events over the trial give each detector's state sequence. No F_c
    sweep: an estimator process runs one F_c.
    """
    events: list[list[tuple[float, int]]] = [[] for _ in DETECTORS]
    zeta = [[0] for _ in DETECTORS]
    for name, state, tick in judged.events:
        d = DETECTORS.index(name)
        if state != zeta[d][-1]:
            zeta[d].append(state)
        if r.phase[tick - 1] == INSERTION:
            events[d].append((float(r.t_s[tick - 1]), state))
    return result_of(plan, r, events, zeta, {})


def first_difference(a: Sequence[Event], b: Sequence[Event]) -> str | None:
    """Where two event lists part, in words (None: identical)."""
    for i, (x, y) in enumerate(zip(a, b, strict=False)):
        if x != y:
            return f"event {i}: in-process {x}, live {y}"
    if len(a) != len(b):
        longer, name = (a, "in-process") if len(a) > len(b) else (b, "live")
        return f"event {min(len(a), len(b))}: only {name} has {longer[min(len(a), len(b))]}"
    return None


def compare(
    in_process: Judgement, live: Judgement, in_result: dict[str, Any], live_result: dict[str, Any]
) -> dict[str, Any]:
    """Both judgements of one trial side by side (JSON-able).

    ``identical`` holds the verdicts: the events (detector, state, tick) over
    the whole trial, the headline; the truth the sim reported against the one
    in-process; every detector's verdict under both rules; and the indicators,
    equal doubles at every tick whose indicators came. The estimator publishes
    those on a latest-value topic, which may drop one under load: such ticks
    are counted (``indicators.missing``), not compared. Its events are never dropped.
    """
    n = min(in_process.ticks, live.ticks)
    a, b = in_process.indicators[:n], live.indicators[:n]
    came = ~np.isnan(b).any(axis=1)
    differ = came & ~np.all(a == b, axis=1)
    received = int(came.sum())
    f_c = COLUMNS.index("f_c_raw")
    max_f_c = float(np.max(np.abs(a[came, f_c] - b[came, f_c]))) if received else None

    def verdicts(r: dict[str, Any]) -> dict[str, dict[str, bool]]:
        return {
            d: {rule: bool(v[rule]["success"]) for rule in ("strict", "lenient")}
            for d, v in r["detectors"].items()
        }

    events_same = in_process.events == live.events
    return {
        "identical": {
            "events": events_same,
            "truth": in_result["truth"] == live_result["truth"],
            "verdicts": verdicts(in_result) == verdicts(live_result),
            "indicators": in_process.ticks == live.ticks and received > 0 and not differ.any(),
        },
        "first_difference": first_difference(in_process.events, live.events),
        "ticks": {"in_process": in_process.ticks, "live": live.ticks},
        "events": {
            "in_process": [list(e) for e in in_process.events],
            "live": [list(e) for e in live.events],
        },
        "indicators": {
            "received": received,
            "missing": live.ticks - received,
            "differing_ticks": int(differ.sum()),
            "max_abs_f_c_raw_diff_n": max_f_c,
        },
        "truth": {"in_process": in_result["truth"], "live": live_result["truth"]},
        "verdicts": {"in_process": verdicts(in_result), "live": verdicts(live_result)},
    }


def failed(in_process: Judgement, in_result: dict[str, Any], error: str) -> dict[str, Any]:
    """A trial whose live run failed, in ``compare``'s form: nothing of it is identical."""
    return {
        "identical": dict.fromkeys(VERDICTS, False),
        "first_difference": f"the live run failed: {error}",
        "error": error,
        "ticks": {"in_process": in_process.ticks, "live": 0},
        "events": {"in_process": [list(e) for e in in_process.events], "live": []},
        "indicators": {"received": 0, "missing": 0, "differing_ticks": 0, "max_abs_f_c_raw_diff_n": None},
        "truth": {"in_process": in_result["truth"], "live": None},
        "verdicts": {"in_process": None, "live": None},
    }


def to_markdown(rows: Sequence[dict[str, Any]], header: dict[str, Any]) -> str:
    """The per-trial comparison and its summary as a Markdown page (fixed order and formats)."""
    n = len(rows)
    same = sum(r["identical"]["events"] for r in rows)
    lines = ["# Deployed = evaluated", ""]
    lines += [f"- {k}: {v}" for k, v in header.items()]
    lines += [
        "",
        f"**Events identical (detector, state, tick): {same} / {n} trials.** "
        f"Truth identical: {sum(r['identical']['truth'] for r in rows)} / {n}; "
        f"verdicts identical: {sum(r['identical']['verdicts'] for r in rows)} / {n}; "
        f"indicators identical at every tick they came for: {sum(r['identical']['indicators'] for r in rows)}"
        f" / {n}; ticks whose indicators a latest-value topic dropped: "
        f"{sum(r['indicators']['missing'] for r in rows)} of {sum(r['ticks']['live'] for r in rows)}.",
        "",
        "| setting | trial | ticks | events | identical | truth | verdicts | indicators (came) | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ident = r["identical"]
        yes = {True: "yes", False: "**no**"}
        if "error" in r:
            cells = [
                r["setting"],
                r["trial"],
                "-",
                "-",
                "**failed**",
                "-",
                "-",
                "-",
                f"{r['wall_s']['live']:.1f}",
            ]
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
            continue
        lines.append(
            f"| {r['setting']} | {r['trial']} | {r['ticks']['live']} | {len(r['events']['live'])} "
            f"| {yes[ident['events']]} | {yes[ident['truth']]} | {yes[ident['verdicts']]} "
            f"| {yes[ident['indicators']]} ({r['indicators']['received']}) | {r['wall_s']['live']:.1f} |"
        )
    differing = [r for r in rows if r["first_difference"]]
    if differing:
        lines += ["", "## Where they differ", ""]
        lines += [f"- {r['setting']} trial {r['trial']}: {r['first_difference']}" for r in differing]
    return "\n".join(lines) + "\n"
