"""The default scene, the TOML scene loader and its rejections, and the design frames."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from common.errors import ConfigError
from sim.clips import CLIP_CATALOGUE
from sim.scene import (
    DEFAULT_SCENE_FILE,
    ArmMount,
    Board,
    CableSetup,
    Fixture,
    Scene,
    SensorModel,
    load_scene,
    scene_from_dict,
    scene_to_toml,
)

# Rotation matrix entries computed two ways (mujoco vs. the expected axes) [-].
ROT_TOL = 1e-12
# Quaternion norm [-].
QUAT_NORM_TOL = 1e-12
# Positions are sums of literals from the same dataclasses [m].
POS_TOL_M = 1e-12

# Table III: pose name -> (clip, dz [m]).
TABLE_III = {
    "P1": ("U1", -0.010),
    "P2": ("C1", 0.005),
    "P3": ("C3", 0.005),
    "P4": ("C3", 0.0),
}


def fixture_toml(name: str, clip: str = "C1", dz_m: float = 0.0, y_m: float = 0.0) -> str:
    return (
        f'[[fixtures]]\nname = "{name}"\nclip = "{clip}"\n'
        f"xy_m = [0.55, {y_m}]\nyaw_deg = -90.0\ndz_m = {dz_m}\n"
    )


def write_scene(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- defaults


def test_the_default_scene_is_the_table_iii_board() -> None:
    scene = Scene()
    got = {f.name: (f.clip, f.dz_m) for f in scene.fixtures}
    assert got == TABLE_III
    assert [f.name for f in scene.fixtures] == ["P1", "P2", "P3", "P4"]


def test_the_default_scene_starts_the_cable_at_p1_with_the_m_cable() -> None:
    scene = Scene()
    assert scene.cable.start_fixture == "P1"
    assert scene.cable.variant == "M"
    assert [a.name for a in scene.arms] == ["left", "right"]


def test_load_scene_of_none_gives_the_default() -> None:
    assert load_scene(None) == Scene()


def test_the_shipped_table3_file_equals_the_defaults_field_by_field() -> None:
    loaded, default = load_scene(DEFAULT_SCENE_FILE), Scene()
    for f in dataclasses.fields(Scene):
        assert getattr(loaded, f.name) == getattr(default, f.name), f.name
    assert loaded == default


def test_the_shipped_table3_file_documents_every_key() -> None:
    raw = tomllib.loads(DEFAULT_SCENE_FILE.read_text())

    def names(cls: type, without: tuple[str, ...] = ()) -> set[str]:
        return {f.name for f in dataclasses.fields(cls)} - set(without)

    assert set(raw) == names(Scene)
    assert set(raw["arms"]) == {"left", "right"}
    for table in raw["arms"].values():
        assert set(table) == names(ArmMount, without=("name",))
    assert set(raw["board"]) == names(Board)
    assert len(raw["fixtures"]) == len(TABLE_III)
    for table in raw["fixtures"]:
        assert set(table) == names(Fixture, without=("spec",))  # a clip is named; its spec comes from [clips]
    assert set(raw["cable"]) == names(CableSetup)
    assert set(raw["sensor"]) == names(SensorModel)


def test_a_partial_file_overrides_only_the_keys_it_names(tmp_path: Path) -> None:
    scene = load_scene(write_scene(tmp_path, '[cable]\nvariant = "S"\n'))
    assert scene.cable == dataclasses.replace(CableSetup(), variant="S")
    assert scene.fixtures == Scene().fixtures
    assert scene.name == "scene"  # the file's stem when the file names none


# --------------------------------------------------------------------------- rejections


def test_a_missing_scene_file_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError) as info:
        load_scene(path)
    assert info.value.name == "scene"
    assert str(path) in str(info.value)
    assert "must be an existing TOML file" in str(info.value)


def test_a_file_that_is_not_toml_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scene(write_scene(tmp_path, "[cable\nvariant = \n"))
    assert info.value.name == "scene"
    assert "must be valid TOML" in str(info.value)


BAD_SCENES = {
    "unknown top-level key": ('colour = "red"\n', "colour", "must be a top-level key among"),
    "unknown key in cable": ('[cable]\ncolour = "red"\n', "cable.colour", "must be a key among"),
    "unknown key in board": ("[board]\nheight_m = 1.0\n", "board.height_m", "must be a key among"),
    "unknown key in an arm": (
        "[arms.left]\nreach_m = 1.0\n",
        "arms.left.reach_m",
        "must be a key among",
    ),
    "unknown key in a fixture": (
        fixture_toml("P1") + 'colour = "red"\n',
        "fixtures[0].colour",
        "must be a key among",
    ),
    "cable variant X": ('[cable]\nvariant = "X"\n', "cable.variant", "['L', 'M', 'S']"),
    "two cable segments": ("[cable]\nsegments = 2\n", "cable.segments", "[4, 80]"),
    "short cable": ("[cable]\nlength_m = 0.01\n", "cable.length_m", "[0.08, 1.0]"),
    "dz of half a metre": (
        fixture_toml("P1", dz_m=0.5),
        "fixtures.P1.dz_m",
        "[-0.03, 0.03]",
    ),
    "duplicate fixture names": (
        fixture_toml("P1") + fixture_toml("P1", y_m=0.1),
        "fixtures",
        "must be unique fixture names",
    ),
    "start fixture not among the fixtures": (
        '[cable]\nstart_fixture = "P9"\n',
        "cable.start_fixture",
        "['P1', 'P2', 'P3', 'P4']",
    ),
    "control period not a multiple of the timestep": (
        "timestep_s = 0.001\ncontrol_period_s = 0.0015\n",
        "control_period_s",
        "whole multiple of timestep_s = 0.001",
    ),
    "timestep out of range": ("timestep_s = 0.01\n", "timestep_s", "[0.0002, 0.002]"),
    "unknown clip name": (
        fixture_toml("P1", clip="C9"),
        "fixtures[0].clip",
        "['C1', 'C2', 'C3', 'U1']",
    ),
    "negative sensor noise": ("[sensor]\nforce_noise_n = -1.0\n", "sensor.force_noise_n", "within [0, 10.0]"),
}


@pytest.mark.parametrize(("text", "key", "valid"), BAD_SCENES.values(), ids=BAD_SCENES.keys())
def test_a_bad_scene_file_raises_a_config_error_naming_the_key_and_the_valid_range(
    tmp_path: Path, text: str, key: str, valid: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_scene(write_scene(tmp_path, text))
    assert info.value.name == key
    message = str(info.value)
    assert message.startswith(f"{key}=")
    assert valid in message


def test_a_fractional_segment_count_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scene(write_scene(tmp_path, "[cable]\nsegments = 12.5\n"))
    assert info.value.name == "cable.segments"


def test_a_timestep_that_is_not_a_number_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_scene(write_scene(tmp_path, 'timestep_s = "fast"\n'))
    assert info.value.name == "timestep_s"


# --------------------------------------------------------------------------- design frames


def quat_to_mat(quat: tuple[float, float, float, float]) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


@pytest.mark.parametrize("name", list(TABLE_III))
def test_the_design_frame_is_the_throat_on_a_flat_board(name: str) -> None:
    scene = Scene()
    fixture = scene.fixture(name)
    assert fixture.dz_m == TABLE_III[name][1]  # the offset the design frame must ignore
    pos, _ = scene.design_frame(name)
    expected = (
        fixture.xy_m[0],
        fixture.xy_m[1],
        scene.board.top_z_m + CLIP_CATALOGUE[fixture.clip].opening_height_m,
    )
    np.testing.assert_allclose(pos, expected, rtol=0, atol=POS_TOL_M)


def test_the_design_frame_does_not_move_with_dz() -> None:
    flat = Scene(fixtures=(Fixture("P1", "U1", (0.52, 0.18), dz_m=0.0),))
    offset = Scene(fixtures=(Fixture("P1", "U1", (0.52, 0.18), dz_m=0.02),))
    assert offset.design_frame("P1") == flat.design_frame("P1")


@pytest.mark.parametrize("yaw_deg", [-90.0, 0.0, 30.0, 180.0])
def test_the_design_frame_quaternion_is_a_unit_quaternion_for_the_fixture_yaw(
    yaw_deg: float,
) -> None:
    scene = Scene(fixtures=(Fixture("P1", "C1", (0.5, 0.0), yaw_deg=yaw_deg),))
    _, quat = scene.design_frame("P1")
    assert math.isclose(float(np.linalg.norm(quat)), 1.0, abs_tol=QUAT_NORM_TOL)
    yaw = math.radians(yaw_deg)
    rot_z = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1.0]])
    np.testing.assert_allclose(quat_to_mat(quat), rot_z, rtol=0, atol=ROT_TOL)


def test_at_yaw_minus_90_the_insertion_axis_is_world_x_and_the_cable_world_minus_y() -> None:
    _, quat = Scene().design_frame("P4")  # P4 sits at yaw -90
    rot = quat_to_mat(quat)
    np.testing.assert_allclose(rot[:, 1], [1.0, 0.0, 0.0], rtol=0, atol=ROT_TOL)
    np.testing.assert_allclose(rot[:, 0], [0.0, -1.0, 0.0], rtol=0, atol=ROT_TOL)


def test_the_design_frame_of_an_unknown_fixture_lists_the_fixtures() -> None:
    with pytest.raises(ConfigError) as info:
        Scene().design_frame("P9")
    assert info.value.name == "fixture"
    assert "['P1', 'P2', 'P3', 'P4']" in str(info.value)


# ============================================================== clips in the scene file
def test_a_scene_file_overrides_a_catalogue_clip_and_adds_its_own() -> None:
    sc = scene_from_dict(
        {
            "clips": {"C1": {"throat_gap_m": 0.0035}, "Wide": {"base": "C2", "hinge_stiffness_nm_rad": 2.0}},
            "fixtures": [
                {"name": "A", "clip": "Wide", "xy_m": [0.52, 0.1]},
                {"name": "B", "clip": "C1", "xy_m": [0.52, -0.1]},
            ],
            "cable": {"start_fixture": "A"},
        }
    )
    a, b = sc.fixtures
    assert a.spec.name == "Wide" and a.spec.kind == "C" and a.spec.hinge_stiffness_nm_rad == 2.0
    assert a.spec.throat_gap_m == CLIP_CATALOGUE["C2"].throat_gap_m
    assert b.spec.throat_gap_m == 0.0035 and b.spec.finger_length_m == CLIP_CATALOGUE["C1"].finger_length_m


def test_a_clip_override_alone_reaches_the_default_board() -> None:
    sc = scene_from_dict({"clips": {"U1": {"friction": 0.5, "preload_rad": 0.1}}})
    u1 = next(f for f in sc.fixtures if f.clip == "U1")
    assert u1.spec.friction == 0.5 and u1.spec.preload_rad == 0.1
    assert CLIP_CATALOGUE["U1"].friction != 0.5  # the catalogue itself is untouched


@pytest.mark.parametrize(
    ("clips", "name", "valid"),
    [
        ({"C1": {"throat_gap_m": -1.0}}, "clips.C1.throat_gap_m", "> 0"),
        ({"C1": {"nope": 1.0}}, "clips.C1.nope", "must be a key among"),
        ({"C1": {"friction": 5.0}}, "clips.C1.friction", "[0, 2]"),
        ({"C1": {"throat_gap_m": "wide"}}, "clips.C1.throat_gap_m", "must be a number"),
        ({"C1": {"base": "zz"}}, "clips.C1.base", "must be one of"),
        ({"New": {"throat_gap_m": 0.004}}, "clips.New", "every key of a new clip"),
    ],
)
def test_a_bad_clip_table_raises_a_config_error_naming_the_key(clips: dict, name: str, valid: str) -> None:
    with pytest.raises(ConfigError) as err:
        scene_from_dict({"clips": clips})
    assert err.value.name == name and valid in err.value.valid


# ============================================================== the writer
def _varied_scene() -> Scene:
    """Every part changed from the defaults: odd floats, a catalogue clip overridden, a new clip."""
    c1 = dataclasses.replace(CLIP_CATALOGUE["C1"], throat_gap_m=0.0035 + 1e-17 * 3, friction=0.1 + 0.2)
    new = dataclasses.replace(CLIP_CATALOGUE["C2"], name="Wide", hinge_stiffness_nm_rad=2.0 / 3.0)
    return Scene(
        name="varied trial",
        arms=(ArmMount("left", (0.01, 0.3 + 1e-9, 0.0), 1.5), ArmMount("right", (0.0, -0.3, 0.002))),
        board=Board(center_xy_m=(0.551, 0.0), top_z_m=0.05 + 1e-4 / 3),
        fixtures=(
            Fixture(
                "T",
                "C1",
                (0.52 + 0.0004321, 0.18 - 1e-5 / 7),
                yaw_deg=-90.0 + 0.37,
                dz_m=-0.0003 / 9,
                spec=c1,
            ),
            Fixture("W", "Wide", (0.6, -0.1), yaw_deg=-100.0, spec=new),
            Fixture("U", "U1", (0.5, 0.1), dz_m=-0.01),
        ),
        cable=CableSetup(
            variant="S",
            length_m=0.12,
            segments=12,
            span_m=0.12,
            start_fixture="T",
            approach_m=0.02 - 0.003 / 7,
            grasp_offset_m=0.0049 / 3,
        ),  # fmt: skip
        sensor=SensorModel(
            force_noise_n=0.2, friction_in_estimate=False, filter_cutoff_hz=0.0, latency_ms=2.0
        ),
        timestep_s=0.0005,
    )


def test_a_written_scene_reads_back_equal_field_by_field(tmp_path: Path) -> None:
    scene = _varied_scene()
    path = write_scene(tmp_path, scene_to_toml(scene))
    back = load_scene(path)
    assert back == scene
    # Equal doubles, not merely close ones: the sim process must build the very same cell.
    assert back.fixtures[0].xy_m == scene.fixtures[0].xy_m and back.fixtures[0].spec == scene.fixtures[0].spec


def test_a_written_default_scene_reads_back_as_the_default() -> None:
    assert scene_from_dict(tomllib.loads(scene_to_toml(Scene())), name="x") == Scene()


def test_only_clips_that_differ_from_the_catalogue_get_a_clips_table() -> None:
    raw = tomllib.loads(scene_to_toml(_varied_scene()))
    assert sorted(raw["clips"]) == ["C1", "Wide"]
    assert "clips" not in tomllib.loads(scene_to_toml(Scene()))


def test_two_fixtures_naming_one_clip_with_different_specs_cannot_be_written() -> None:
    soft = dataclasses.replace(CLIP_CATALOGUE["C1"], hinge_stiffness_nm_rad=0.01)
    scene = Scene(
        fixtures=(Fixture("A", "C1", (0.5, 0.1)), Fixture("B", "C1", (0.5, -0.1), spec=soft)),
        cable=CableSetup(start_fixture="A"),
    )
    with pytest.raises(ConfigError) as err:
        scene_to_toml(scene)
    assert err.value.name == "fixtures.B.spec"
