"""The clip catalogue, its validation, and the model each clip compiles to (sim.clips_spec)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import mujoco
import numpy as np
import pytest

from common.errors import ConfigError
from sim.clips import CLIP_CATALOGUE, FINGER_CLOSE_RAD, ClipSpec, clip_spec
from sim.clips_spec import add_clip_body, add_env_default
from sim.scene import CABLE_VARIANTS

# A clip placed off the origin and turned, so that a frame bug shows.
CLIP_POS_M = (0.52, -0.06, 0.08)
CLIP_YAW_RAD = -math.pi / 2
# The clip body's pose is written with 6-9 significant digits [m], [-].
FRAME_TOL = 1e-6
# The builder places the finger plates from angles and offsets rounded to 6
# significant digits, and a tilted plate's corner reaches past the throat line
# by a few tens of micrometres; a throat off by more than this is a geometry
# bug [m].
THROAT_GAP_TOL_M = 1e-4

CLIP_NAMES = sorted(CLIP_CATALOGUE)
GEOMS_OF_KIND = {
    "C": {"base", "rear", "roof", "lip", "upper_plate", "upper_flare"},
    "U": {"base", "rear", "roof", "upper_plate", "upper_flare", "lower_plate", "lower_flare"},
}


def tiny_model(
    clips: Mapping[str, str | ClipSpec], weightless: bool = False
) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """Compile clips (fixture name -> catalogue name, or a spec) in an otherwise empty world.

    Built as the cell builds them (sim.clips_spec), in a host that uses radians as
    sim/model.py's does: hinge ranges and plate eulers are in radians. ``weightless``:
    no gravity, MuJoCo 4's discrete integrator (the cell's).
    """
    ms = mujoco.MjSpec()
    ms.compiler.degree = False
    if weightless:
        ms.option.gravity = [0.0, 0.0, 0.0]
        ms.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    env = add_env_default(ms)
    for fixture, c in clips.items():
        add_clip_body(
            ms.worldbody,
            env,
            fixture,
            CLIP_CATALOGUE[c] if isinstance(c, str) else c,
            CLIP_POS_M,
            CLIP_YAW_RAD,
        )
    model = ms.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


# --------------------------------------------------------------------------- model


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_every_catalogue_clip_compiles_in_a_tiny_model(clip: str) -> None:
    model, data = tiny_model({"P1": clip})
    assert model.ngeom == len(GEOMS_OF_KIND[CLIP_CATALOGUE[clip].kind])
    assert np.isfinite(data.geom_xpos).all()


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_every_geom_body_and_joint_of_a_clip_is_named_with_the_fixture_prefix(clip: str) -> None:
    model, _ = tiny_model({"P3": clip})
    geoms = names(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom)
    bodies = names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody)[1:]  # 0 is the world
    joints = names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
    assert geoms and joints
    for name in geoms + joints:
        assert name.startswith("P3_"), name
    for name in bodies:
        assert name == "P3" or name.startswith("P3_"), name


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_a_clip_has_the_geoms_its_docstring_names(clip: str) -> None:
    model, _ = tiny_model({"P2": clip})
    geoms = {n.removeprefix("P2_") for n in names(model, mujoco.mjtObj.mjOBJ_GEOM, model.ngeom)}
    assert geoms == GEOMS_OF_KIND[CLIP_CATALOGUE[clip].kind]


def test_every_catalogue_clip_compiles_beside_the_others_in_one_model() -> None:
    fixtures = {f"P{i}": clip for i, clip in enumerate(CLIP_NAMES, start=1)}
    model, _ = tiny_model(fixtures)
    expected = sum(len(GEOMS_OF_KIND[CLIP_CATALOGUE[c].kind]) for c in CLIP_NAMES)
    assert model.ngeom == expected


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_the_clip_body_sits_at_the_throat_with_the_fixture_yaw(clip: str) -> None:
    model, data = tiny_model({"P1": clip})
    body = data.body("P1")
    c, s = math.cos(CLIP_YAW_RAD), math.sin(CLIP_YAW_RAD)
    np.testing.assert_allclose(body.xpos, CLIP_POS_M, rtol=0, atol=FRAME_TOL)
    np.testing.assert_allclose(
        body.xmat.reshape(3, 3),
        np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
        rtol=0,
        atol=FRAME_TOL,
    )


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_the_compiled_throat_gap_is_the_spec_throat_gap(clip: str) -> None:
    spec = CLIP_CATALOGUE[clip]
    model, data = tiny_model({"P1": clip})
    lower = "P1_lip" if spec.kind == "C" else "P1_lower_plate"
    fromto = np.zeros(6)
    gap = mujoco.mj_geomDistance(
        model, data, model.geom("P1_upper_plate").id, model.geom(lower).id, 0.1, fromto
    )
    assert gap == pytest.approx(spec.throat_gap_m, abs=THROAT_GAP_TOL_M)


def plate_z_extent(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> tuple[float, float]:
    """Lowest and highest z of a box geom's corners, in the clip frame [m]."""
    g = model.geom(geom).id
    half = model.geom_size[g]
    rot = data.geom_xmat[g].reshape(3, 3)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = data.geom_xpos[g] + (signs * half) @ rot.T
    z = corners[:, 2] - CLIP_POS_M[2]
    return float(z.min()), float(z.max())


@pytest.mark.parametrize("clip", CLIP_NAMES)
def test_no_finger_can_fold_past_the_far_side_of_the_throat(clip: str) -> None:
    spec = CLIP_CATALOGUE[clip]
    model, data = tiny_model({"P1": clip})
    sides = ["upper"] if spec.kind == "C" else ["upper", "lower"]
    for side in sides:
        joint = model.joint(f"P1_{side}_hinge")
        for limit in model.jnt_range[joint.id]:
            data.qpos[:] = 0.0
            data.qpos[model.jnt_qposadr[joint.id]] = limit
            mujoco.mj_forward(model, data)
            low, high = plate_z_extent(model, data, f"P1_{side}_plate")
            if side == "upper":
                assert low >= -spec.throat_gap_m / 2, (side, limit, low)
            else:
                assert high <= spec.throat_gap_m / 2, (side, limit, high)


# --------------------------------------------------------------------------- clips vs cables

CLIP_CABLE_PAIRS = [(clip, cable) for clip in CLIP_NAMES for cable in sorted(CABLE_VARIANTS)]


@pytest.mark.parametrize(("clip", "cable"), CLIP_CABLE_PAIRS)
def test_the_throat_is_narrower_than_the_cable(clip: str, cable: str) -> None:
    gap, diameter = CLIP_CATALOGUE[clip].throat_gap_m, 2 * CABLE_VARIANTS[cable].radius_m
    if (clip, cable) == ("U1", "S"):
        # The paper's extreme case: the S cable's size is about U1's opening.
        assert diameter == pytest.approx(gap, abs=0.0005)
    else:
        assert gap < diameter


@pytest.mark.parametrize("clip", CLIP_NAMES)
@pytest.mark.parametrize("cable", sorted(CABLE_VARIANTS))
def test_the_pocket_is_taller_than_the_cable(clip: str, cable: str) -> None:
    assert CLIP_CATALOGUE[clip].pocket_half_height_m > CABLE_VARIANTS[cable].radius_m


# --------------------------------------------------------------------------- validation

GOOD = CLIP_CATALOGUE["C1"]

BAD_SPECS: dict[str, tuple[dict[str, Any], str, str]] = {
    "zero throat gap": ({"throat_gap_m": 0.0}, "throat_gap_m", "must be finite and > 0"),
    "negative throat gap": ({"throat_gap_m": -0.004}, "throat_gap_m", "must be finite and > 0"),
    "nan throat gap": ({"throat_gap_m": math.nan}, "throat_gap_m", "must be finite and > 0"),
    "zero finger length": ({"finger_length_m": 0.0}, "finger_length_m", "must be finite and > 0"),
    "zero half width": ({"half_width_m": 0.0}, "half_width_m", "must be finite and > 0"),
    "zero hinge stiffness": (
        {"hinge_stiffness_nm_rad": 0.0},
        "hinge_stiffness_nm_rad",
        "must be finite and > 0",
    ),
    "pocket exactly half the throat": (
        {"pocket_half_height_m": GOOD.throat_gap_m / 2},
        "pocket_half_height_m",
        f"must be > throat_gap_m / 2 = {GOOD.throat_gap_m / 2}",
    ),
    "pocket lower than half the throat": (
        {"pocket_half_height_m": 0.001},
        "pocket_half_height_m",
        "must be > throat_gap_m / 2",
    ),
    "unknown kind": ({"kind": "Z"}, "kind", "must be one of 'C', 'U'"),
    "negative preload": ({"preload_rad": -0.1}, "preload_rad", "must be within [0, 1.5] rad"),
    "nan preload": ({"preload_rad": math.nan}, "preload_rad", "must be within [0, 1.5] rad"),
    "friction above 2": ({"friction": 2.5}, "friction", "must be within [0, 2]"),
    "opening below the pocket": (
        {"opening_height_m": GOOD.pocket_half_height_m},
        "opening_height_m",
        "must be > pocket_half_height_m + 2 mm",
    ),
}


@pytest.mark.parametrize(("change", "key", "valid"), BAD_SPECS.values(), ids=BAD_SPECS.keys())
def test_clip_spec_rejects_a_bad_value_naming_the_field_and_the_valid_range(
    change: dict[str, Any], key: str, valid: str
) -> None:
    with pytest.raises(ConfigError) as info:
        dataclasses.replace(GOOD, **change)
    assert info.value.name == key
    assert valid in str(info.value)


@pytest.mark.parametrize(
    "change",
    [
        {"pocket_half_height_m": math.nan},
        {"opening_height_m": math.nan},
        {"rear_gap_m": -0.02},
    ],
    ids=["nan pocket", "nan opening height", "negative rear gap"],
)
def test_clip_spec_rejects_a_value_that_slips_past_the_comparisons(change: dict[str, Any]) -> None:
    with pytest.raises(ConfigError):
        dataclasses.replace(GOOD, **change)


def test_every_catalogue_entry_is_filed_under_its_own_name() -> None:
    for name, spec in CLIP_CATALOGUE.items():
        assert spec.name == name
        assert clip_spec(name) is spec


def test_clip_spec_of_an_unknown_name_lists_the_valid_names() -> None:
    with pytest.raises(ConfigError) as info:
        clip_spec("nope")
    assert info.value.name == "clip"
    assert info.value.value == "nope"
    assert "['C1', 'C2', 'C3', 'U1']" in str(info.value)


# --------------------------------------------------------------------- preload, friction
def _rest_angles(spec: ClipSpec) -> np.ndarray:
    """Both finger angles of ``spec`` after a second at rest, weightless [rad]."""
    model, data = tiny_model({"P": spec}, weightless=True)
    for _ in range(1000):
        mujoco.mj_step(model, data)
    return data.qpos.copy()


def test_a_preloaded_finger_rests_on_its_closed_stop_not_far_past_it() -> None:
    spec = dataclasses.replace(CLIP_CATALOGUE["U1"], preload_rad=0.6)
    upper, lower = _rest_angles(spec)
    # The closed stop is FINGER_CLOSE_RAD inwards (upper +, lower -); the stop holds the preload.
    assert upper == pytest.approx(FINGER_CLOSE_RAD, abs=0.005)
    assert lower == pytest.approx(-FINGER_CLOSE_RAD, abs=0.005)


def test_without_preload_a_finger_rests_where_it_was_built() -> None:
    upper, lower = _rest_angles(dataclasses.replace(CLIP_CATALOGUE["U1"], preload_rad=0.0))
    assert upper == pytest.approx(0.0, abs=1e-6) and lower == pytest.approx(0.0, abs=1e-6)


def test_each_clip_geom_carries_the_clip_friction_with_priority_over_the_cable() -> None:
    spec = dataclasses.replace(CLIP_CATALOGUE["C1"], friction=0.55)
    model, _ = tiny_model({"P": spec})
    assert model.ngeom > 0
    np.testing.assert_array_equal(model.geom_priority, 1)
    np.testing.assert_array_equal(model.geom_friction, [[0.55, 0.005, 0.0001]] * model.ngeom)
