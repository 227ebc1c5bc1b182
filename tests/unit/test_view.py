"""The view's mapping from ClipFix messages to rerun entities, and where the view goes (services.core.view,
services.view.node): no bus, no sink, no viewer."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from common.wire.messages import ArmState, CableShape, ClipTruth, ContactEvent, Indicators, MPContext
from services.core.view import (
    FORCE_ARROW_M_PER_N,
    STATE_STACK,
    Z_BAND,
    Logged,
    Series,
    ViewModel,
    arm_chain,
)
from services.view.node import has_display, sink_plan
from sim import panda
from sim.scene import Scene

POSE_TOL_M = 1e-9  # FK here and the reference FK are the same numbers
FLOAT32_TOL = 1e-6  # rerun keeps positions and vectors as float32 [m]


def values(batch: Any) -> list[Any]:
    """A rerun component batch's values as plain Python."""
    return list(batch.as_arrow_array().to_pylist())


def one(entries: list[Logged], path: str, kind: type) -> Any:
    """The one archetype of ``kind`` logged at ``path``."""
    found = [e.entity for e in entries if e.path == path and isinstance(e.entity, kind)]
    assert len(found) == 1, (path, kind, [e.path for e in entries])
    return found[0]


def arm_state(arm: str = "left", *, q: np.ndarray | None = None, pose: np.ndarray | None = None) -> ArmState:
    z7 = np.zeros(7)
    q_rad = np.array(panda.Q_READY) if q is None else q
    pose = np.eye(4) if pose is None else pose
    return ArmState(
        stamp_ns=1_234_000_000, seq=1234, arm=arm, q_rad=q_rad, dq_rad_s=z7, tau_J_Nm=z7,
        O_T_EE=pose.reshape(16, order="F"), O_dP_EE=np.zeros(6),
        O_F_ext_hat_K=np.array([1.0, -4.0, 2.0, 0.1, 0.2, 0.3]), O_F_ff_K=np.zeros(6),
        control_command_success_rate=1.0, mp_id=3, grasping=True, wall_ns=0,
    )  # fmt: skip


def indicators(
    seq: int, *, valid: bool, mu: float = 0.5, sigma: float = 0.1, state_cci: int = 0
) -> Indicators:
    return Indicators(
        stamp_ns=seq * 1_000_000, seq=seq, mp_id=3, attempt=1, phase="insertion", f_c_raw_n=2.0,
        f_c_n=1.5 + seq, f_push_n=4.0, rho_e=0.3, rho_c=0.9 if valid else 0.0, rho_c_valid=valid,
        mu=mu, sigma=sigma, dfdt_n_s=0.0, state_cci=state_cci, state_fc=1, state_dfdt=0, state_cusum=1,
        source_wall_ns=0, wall_ns=0,
    )  # fmt: skip


def truth(stamp_ns: int, in_pocket: bool, touching: bool = False) -> ClipTruth:
    return ClipTruth(
        stamp_ns=stamp_ns, seq=stamp_ns // 1_000_000, clips=("P1", "P2"),
        touching_opening=np.array([touching, False]), touching_base=np.array([False, False]),
        in_pocket=np.array([in_pocket, False]), at_rear_wall=np.array([False, False]),
        force_n=np.array([7.5, 0.0]), resist_y_n=np.array([0.0, 0.0]),
    )  # fmt: skip


def context(mp_id: int, name: str, stamp_ns: int = 5_000_000) -> MPContext:
    return MPContext(
        stamp_ns=stamp_ns, seq=mp_id, commander="sup", mp_id=mp_id, mp_name=name, attempt=1, fixture="P2",
        frame_pos_m=np.zeros(3), frame_quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), wall_ns=0,
    )  # fmt: skip


# --------------------------------------------------------------------------- the static scene


def test_the_static_scene_has_the_board_every_clip_at_its_true_height_and_each_arm_s_base() -> None:
    import rerun as rr

    scene = Scene()
    entries = ViewModel(scene).static()

    assert all(e.stamp_ns is None for e in entries)
    one(entries, "world/board", rr.Boxes3D)
    for f in scene.fixtures:
        box = one(entries, f"world/clips/{f.name}", rr.Boxes3D)
        (centre,), (half,) = values(box.centers), values(box.half_sizes)
        top = centre[2] + half[2]
        throat_z = scene.board.top_z_m + f.spec.opening_height_m + f.dz_m  # δz included: the truth
        assert top > throat_z > centre[2] - half[2]
        assert math.isclose(centre[2] - half[2], scene.board.top_z_m, abs_tol=FLOAT32_TOL)
        assert f.name in values(box.labels)[0]
    for a in scene.arms:
        one(entries, f"world/arms/{a.name}/base", rr.Points3D)


# --------------------------------------------------------------------------- arms


def test_the_drawn_chain_ends_at_the_tcp_of_the_reference_kinematics_placed_on_the_arm_s_base() -> None:
    q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.8, 0.4])
    base, yaw = (0.1, 0.3, 0.0), 0.5
    chain = arm_chain(base, yaw, q)

    world_base = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    world_base[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    world_base[:3, 3] = base
    assert chain.shape == (10, 3)
    np.testing.assert_allclose(chain[0], base, atol=POSE_TOL_M)
    np.testing.assert_allclose(chain[-1], (world_base @ panda.ee_fk(q))[:3, 3], atol=POSE_TOL_M)


def test_an_arm_state_gives_its_links_its_hand_pose_read_column_major_and_its_force_as_an_arrow() -> None:
    import rerun as rr

    pose = np.eye(4)
    pose[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # not symmetric: the order shows
    pose[:3, 3] = [0.4, 0.1, 0.3]
    m = arm_state("right", pose=pose)
    entries = ViewModel(Scene()).arm(m)

    assert {e.stamp_ns for e in entries} == {m.stamp_ns}
    links = one(entries, "world/arms/right/links", rr.LineStrips3D)
    assert len(values(links.strips)[0]) == 10
    hand = one(entries, "world/arms/right/hand", rr.Transform3D)
    np.testing.assert_allclose(values(hand.translation)[0], [0.4, 0.1, 0.3], atol=FLOAT32_TOL)
    np.testing.assert_allclose(values(hand.mat3x3)[0], pose[:3, :3].flatten(order="F"), atol=FLOAT32_TOL)
    arrow = one(entries, "world/arms/right/force", rr.Arrows3D)
    np.testing.assert_allclose(values(arrow.origins)[0], [0.4, 0.1, 0.3], atol=FLOAT32_TOL)
    expected = np.array([1.0, -4.0, 2.0]) * FORCE_ARROW_M_PER_N
    np.testing.assert_allclose(values(arrow.vectors)[0], expected, atol=FLOAT32_TOL)
    assert values(arrow.labels) == [f"{math.sqrt(21):.1f} N"]


# --------------------------------------------------------------------------- cable


@pytest.mark.parametrize("source", ["sim", "vision"])
def test_each_cable_shape_is_drawn_through_all_its_points_under_its_source(source: str) -> None:
    import rerun as rr

    points = np.arange(12, dtype=float).reshape(4, 3) * 0.01
    m = CableShape(stamp_ns=7, seq=1, source=source, points_m=points.reshape(-1), noise_m=0.002, wall_ns=0)
    entries = ViewModel(Scene()).shape(m)

    line = one(entries, f"world/cable/{source}", rr.LineStrips3D)
    np.testing.assert_allclose(values(line.strips)[0], points, atol=FLOAT32_TOL)
    assert all(e.stamp_ns == 7 for e in entries)


# --------------------------------------------------------------------------- plots


def test_the_plots_carry_each_tick_s_forces_ratios_and_stacked_states_and_a_band_where_rho_c_is_valid() -> (
    None
):
    batch = [indicators(1, valid=False), indicators(2, valid=True, mu=0.5, sigma=0.1, state_cci=1)]
    series = {s.path: s for s in ViewModel(Scene()).indicators(batch)}

    assert all(isinstance(s, Series) for s in series.values())
    np.testing.assert_array_equal(series["plots/forces/f_c"].stamp_ns, [1_000_000, 2_000_000])
    np.testing.assert_allclose(series["plots/forces/f_c"].values, [2.5, 3.5])
    np.testing.assert_allclose(series["plots/forces/f_push"].values, [4.0, 4.0])
    np.testing.assert_allclose(series["plots/rho/rho_e"].values, [0.3, 0.3])
    for path in ("plots/rho/rho_c", "plots/rho/mu", "plots/rho/upper", "plots/rho/lower"):
        np.testing.assert_array_equal(series[path].stamp_ns, [2_000_000], err_msg=path)  # the valid tick only
    assert math.isclose(series["plots/rho/upper"].values[0], 0.5 + 2.807 * 0.1)
    assert math.isclose(series["plots/rho/lower"].values[0], 0.5 - Z_BAND * 0.1)
    np.testing.assert_allclose(series["plots/states/cci"].values, [0.0, 1.0])
    np.testing.assert_allclose(series["plots/states/fc"].values, [1 + STATE_STACK] * 2)
    np.testing.assert_allclose(series["plots/states/cusum"].values, [1 + 3 * STATE_STACK] * 2)


def test_an_empty_batch_draws_nothing() -> None:
    assert ViewModel(Scene()).indicators([]) == []


# --------------------------------------------------------------------------- markers


def test_every_zeta_transition_is_a_text_line_and_a_point_at_the_tick_that_showed_it() -> None:
    import rerun as rr

    m = ContactEvent(
        stamp_ns=42_000_000, seq=1, mp_id=3, attempt=2, fixture="P3", detector="cci", state=0,
        zeta=np.array([0.0, 1.0, 0.0]), zeta_t_s=np.array([0.0, 0.01, 0.042]), wall_ns=0,
    )  # fmt: skip
    model = ViewModel(Scene())
    entries = model.event(m)

    text = values(one(entries, "events/zeta", rr.TextLog).text)[0]
    assert "P3" in text and "detachment" in text and "[0, 1, 0]" in text
    assert values(one(entries, "plots/markers/zeta/cci", rr.Scalars).scalars) == [0.0]
    assert {e.stamp_ns for e in entries} == {42_000_000}
    assert model.markers == 1


def test_an_mp_change_is_marked_once_however_many_set_points_of_that_mp_follow() -> None:
    import rerun as rr

    model = ViewModel(Scene())
    first = model.context(context(5, "contact"))
    again = model.context(context(5, "contact"))
    tracking = model.context(context(6, "contact"))  # a new set-point of the same MP
    second = model.context(context(7, "pause", stamp_ns=9_000_000))

    assert "MP contact" in values(one(first, "events/mp", rr.TextLog).text)[0]
    assert again == [] and tracking == []
    assert "MP pause" in values(one(second, "events/mp", rr.TextLog).text)[0]
    assert one(second, "plots/markers/mp", rr.Scalars) is not None
    assert model.markers == 2


def test_a_true_clip_event_is_marked_when_a_clip_s_truth_changes_and_not_while_it_holds() -> None:
    import rerun as rr

    model = ViewModel(Scene())
    assert model.clip_truth(truth(10_000_000, in_pocket=False)) == []
    touched = model.clip_truth(truth(20_000_000, in_pocket=False, touching=True))
    entered = model.clip_truth(truth(30_000_000, in_pocket=True, touching=True))
    held = model.clip_truth(truth(40_000_000, in_pocket=True, touching=True))

    assert values(one(touched, "events/truth", rr.TextLog).text) == ["P1: cable touches the opening"]
    assert values(one(entered, "events/truth", rr.TextLog).text) == ["P1: cable enters the pocket"]
    assert values(one(entered, "plots/markers/truth", rr.Scalars).scalars) == [7.5]
    assert held == []


def test_update_draws_each_kind_it_knows_and_nothing_of_the_others() -> None:
    model = ViewModel(Scene())
    assert model.update(arm_state())
    assert model.update(context(1, "approach"))
    assert model.update(indicators(1, valid=True)) == []  # plots come in batches, not one by one


# --------------------------------------------------------------------------- purity and sinks


def test_the_view_s_core_imports_none_of_zenoh_msgpack_or_mujoco() -> None:
    forbidden = ("zenoh", "msgpack", "mujoco")
    code = f"import sys, services.core.view; print(','.join(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


@pytest.mark.parametrize(
    ("save", "serve", "display", "spawn", "served"),
    [
        (None, False, True, True, False),  # a desktop: the window
        ("x.rrd", False, True, True, False),  # ... and the file
        ("x.rrd", False, False, False, False),  # headless with a file: the file alone
        (None, False, False, False, True),  # headless, nothing asked: served, to open from elsewhere
        (None, True, True, False, True),  # asked to serve: no window
        ("x.rrd", True, False, False, True),
    ],
)
def test_the_view_goes_to_a_window_with_a_display_and_without_one_to_the_file_or_a_served_viewer(
    save: str | None, serve: bool, display: bool, spawn: bool, served: bool
) -> None:
    plan = sink_plan(Path(save) if save else None, serve, display)
    assert (plan.spawn, plan.serve, plan.save) == (spawn, served, Path(save) if save else None)


def test_a_display_is_an_x_or_wayland_one_on_linux_and_always_there_on_macos_and_windows() -> None:
    assert not has_display({}, "linux")
    assert has_display({"DISPLAY": ":0"}, "linux")
    assert has_display({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert has_display({}, "darwin") and has_display({}, "win32")
