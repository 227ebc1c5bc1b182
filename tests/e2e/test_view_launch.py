"""clipfix-launch --view on real processes: the route's result is the one without the view, and the
saved .rrd holds the whole view (arms, cable, clips, force arrows, plots, every event)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from services.launch.processes import free_port, python_module
from tests.results import same_apart_from_wall_clock
from tests.scenes import ONE_FIXTURE_SCENE

pytestmark = pytest.mark.e2e

CELL = "e2e-view"
ROUTE_TIMEOUT_S = 600.0  # generous: a shared machine runs the lock-step clock slower
LAUNCHER_EXIT_TIMEOUT_S = 60.0
# The static scene, drawn once at the start.
STATIC = ("/world/board", "/world/clips/P4", "/world/arms/left/base", "/world/arms/right/base")
# What the view must have drawn on the sim_time timeline, each at least once (a plot's name and
# colour are static rows of its own: not counted); the plots at 200 Hz of sim time give many rows.
DRAWN_ONCE = (
    "/world/arms/left/links",
    "/world/arms/right/links",
    "/world/arms/left/joints",
    "/world/arms/left/hand",
    "/world/arms/right/hand",
    "/world/arms/left/force",
    "/world/arms/right/force",
    "/world/cable/sim",
    "/world/cable/vision",
    "/plots/rho/rho_c",
    "/plots/rho/upper",
    "/plots/rho/lower",
    "/plots/states/cusum",
    "/events/zeta",
    "/events/mp",
    "/events/truth",
    "/plots/markers/mp",
    "/plots/markers/truth",
)
PLOTTED = ("/plots/forces/f_c", "/plots/forces/f_push", "/plots/rho/rho_e", "/plots/states/cci")
# At 200 Hz a plot has a row per 5 ms of sim time: a fixing lasts seconds.
LEAST_PLOT_ROWS = 500
# The drawn chain's TCP (the view's FK of q_rad) against the sim's O_T_EE: the same kinematics,
# in float32 (measured: 0.07 mm) [m].
TCP_TOL_M = 1e-3


def headless_env() -> dict[str, str]:
    """This environment without a display: the view writes its file alone, on any machine."""
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}


def launch(*args: str) -> tuple[int, dict[str, Any], str]:
    """``clipfix-launch --fast --json`` with ``args``; returns (exit code, the JSON result, stderr)."""
    argv = python_module(
        "services.launch", "--fast", "--json", "--listen", f"tcp/127.0.0.1:{free_port()}", "--cell", CELL
    )
    proc = subprocess.Popen(
        [*argv, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=headless_env(),
    )
    try:
        out, err = proc.communicate(timeout=ROUTE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGTERM)  # the launcher stops its children on SIGTERM
        out, err = proc.communicate(timeout=LAUNCHER_EXIT_TIMEOUT_S)
        pytest.fail(f"the route took more than {ROUTE_TIMEOUT_S} s:\n{err[-5000:]}")
    return proc.returncode, json.loads(out), err


def rows_by_entity(path: Path, *, static: bool = False) -> Counter[str]:
    """Rows of each entity in an .rrd, read back with rerun's own reader: on the timelines, or
    (``static``) the timeless ones."""
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    for chunk in RrdReader(path).stream():
        if chunk.is_static == static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def values_by_time(path: Path, entity: str, column: str) -> dict[int, Any]:
    """The values of one component of one entity in an .rrd, by sim time."""
    from rerun.chunk import RrdReader

    out: dict[int, Any] = {}
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity:
            continue
        batch = chunk.to_record_batch()
        if column not in batch.schema.names:
            continue
        times = batch.column("sim_time").cast("int64").to_pylist()
        for t, v in zip(times, batch.column(column).to_pylist(), strict=True):
            if v is not None:
                out[t] = v
    return out


def cci_transitions(result: dict[str, Any]) -> int:
    """The skill detector's transitions in a route: each iteration's ζ, less its first state."""
    return sum(len(a["zeta"]) - 1 for f in result["fixtures"] for a in f["attempts"] if a["zeta"])


def test_a_fast_launch_with_the_view_gives_the_result_without_it_and_a_file_with_the_whole_view(
    tmp_path: Path,
) -> None:
    scene = tmp_path / "p4.toml"
    scene.write_text(ONE_FIXTURE_SCENE)
    rrd = tmp_path / "run.rrd"

    code, viewed, err = launch("--scene", str(scene), "--view", "--save", str(rrd))
    plain_code, plain, plain_err = launch("--scene", str(scene))

    assert "mode" in viewed, f"no result: {viewed}\n{err[-5000:]}"
    assert "mode" in plain, f"no result: {plain}\n{plain_err[-5000:]}"
    assert viewed.pop("processes") == {"sim": 0, "estimator": 0, "vision": 0, "view": 0, "supervisor": 0}, (
        err[-5000:]
    )
    plain.pop("processes")
    assert same_apart_from_wall_clock(viewed, plain) == []
    assert code == plain_code
    assert [f["outcome"] for f in viewed["fixtures"]] == ["success"], viewed

    from rerun.chunk import RrdReader

    assert len(RrdReader(rrd).store()) > 0  # store() needs the footer: the view closed its file
    static = rows_by_entity(rrd, static=True)
    assert [e for e in STATIC if static[e] != 1] == [], static
    rows = rows_by_entity(rrd)
    missing = [e for e in DRAWN_ONCE if rows[e] < 1]
    assert missing == [], sorted(rows)
    thin = {e: rows[e] for e in PLOTTED if rows[e] < LEAST_PLOT_ROWS}
    assert thin == {}, thin
    # every ζ transition of the skill's detector in the result is in the file (events are never
    # dropped); the estimator may report more than the attempts keep (one more on the default route)
    assert rows["/plots/markers/zeta/cci"] >= cci_transitions(viewed) > 0
    assert "writing the view to" in err and "no display" in err, err[-5000:]
    for arm in ("left", "right"):
        chain = values_by_time(rrd, f"/world/arms/{arm}/links", "LineStrips3D:strips")
        hand = values_by_time(rrd, f"/world/arms/{arm}/hand", "Transform3D:translation")
        both = sorted(set(chain) & set(hand))
        assert both, arm
        off = max(math.dist(chain[t][0][-1], hand[t][0]) for t in both)
        assert off < TCP_TOL_M, (arm, off)
