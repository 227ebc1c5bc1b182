"""The view process's node on an in-memory bus: what it draws of each stream, and bad samples
counted and skipped (services.view.node.ViewNode); read back from the .rrd it writes."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import RrdReader

from common.bus import InMemoryBus, InMemoryNetwork
from common.wire.keys import Keys
from common.wire.messages import ContactEvent, encode
from services.core.view import ViewModel
from services.view.node import PLOT_EVERY, ViewNode
from sim.scene import Scene
from tests.unit.test_view import arm_state, indicators

KEYS = Keys("unit")


def event(seq: int, state: int) -> ContactEvent:
    return ContactEvent(
        stamp_ns=seq * 1_000_000, seq=seq, mp_id=3, attempt=1, fixture="P4", detector="cci", state=state,
        zeta=np.array([0.0, 1.0]), zeta_t_s=np.array([0.0, 0.001 * seq]), wall_ns=0,
    )  # fmt: skip


def rows(path: Path, *, static: bool = False) -> Counter[str]:
    """Rows of each entity in an .rrd: on the timelines, or (``static``) the timeless ones."""
    out: Counter[str] = Counter()
    for chunk in RrdReader(path).stream():
        if chunk.is_static == static:
            out[chunk.entity_path] += chunk.num_rows
    return out


def test_a_frame_draws_the_newest_arm_states_one_indicator_in_five_every_event_and_skips_bad_samples(
    tmp_path: Path,
) -> None:
    network = InMemoryNetwork()
    rrd = tmp_path / "view.rrd"
    rec = rr.RecordingStream("clipfix-test", recording_id="unit")
    rec.set_sinks(rr.FileSink(rrd))
    with InMemoryBus(network) as cell, InMemoryBus(network) as view_bus:
        node = ViewNode(view_bus, KEYS, ViewModel(Scene()), rec)
        for arm in ("left", "right", "left"):
            cell.put_raw(KEYS.arm_state(arm), encode(arm_state(arm)))
        cell.put_raw(KEYS.arm_state("left"), b"\x93not an arm state")  # the newest: bad, skipped
        for seq in range(1, 4 * PLOT_EVERY + 1):
            cell.put_raw(KEYS.estimator_indicators(), encode(indicators(seq, valid=True)))
        for seq, state in ((1, 1), (2, 0), (3, 1)):
            cell.put_raw(KEYS.estimator_event("cci"), encode(event(seq, state)))
        cell.put_raw(KEYS.estimator_event("cci"), b"garbage")

        node.frame()
        node.frame()  # nothing new: draws nothing more
        assert node.bad_samples == 2  # the raw arm state here, the event on the bus's decoder
        assert node.model.markers == 3
        assert node.events_dropped == 0
        node.close()
    rec.flush()
    rec.disconnect()

    drawn = rows(rrd)
    assert drawn["/world/arms/right/links"] == 1
    assert drawn["/world/arms/left/links"] == 0  # its newest sample was the bad one
    assert drawn["/plots/forces/f_c"] == 4  # 20 ticks, one in PLOT_EVERY
    assert drawn["/events/zeta"] == 3 and drawn["/plots/markers/zeta/cci"] == 3
    assert rows(rrd, static=True)["/world/clips/P4"] == 1  # the static scene, drawn once at the start
