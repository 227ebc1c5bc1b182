"""The MjSpec-built models against the MJCF text they replaced: the same compiled MjModel.

``Cell`` builds its world with ``mujoco.MjSpec`` (sim/model.py). Before that it wrote
one MJCF string; ``_reference_xml`` below is that builder, kept here only as the
reference, with the clips' and arms' text from tests/mjcf_text.py. Both must compile
to the same model: every count, every numeric array (exactly), every name. A body or
geom in another order would change the physics, so it fails here too.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import mujoco
import numpy as np
import pytest

from sim import panda, panda_spec
from sim.clips import CLIP_CATALOGUE
from sim.clips_spec import add_clip_body, add_env_default
from sim.model import cell_spec
from sim.physics import Cell
from sim.scene import Scene, load_scene, scene_from_dict
from tests.mjcf_text import arm_actuator_xml, arm_body_xml, clip_body_xml, env_default_xml, standalone_xml
from tests.scenes import ONE_FIXTURE_SCENE


def _reference_xml(cell: Cell) -> str:
    """The cell's MJCF as ``Cell._xml`` wrote it before the MjSpec builder."""
    sc = cell.scene
    b = sc.board
    cab = sc.cable.cable
    arms = {n: a.spec for n, a in cell.arms.items()}
    start = cell.frames[sc.cable.start_fixture]
    side = 1.0 if sc.cable.master == "right" else -1.0
    offset = side * (sc.cable.span_m - sc.cable.length_m) / 2 + sc.cable.grasp_offset_m
    c_pos = (
        start.pos_m
        - start.fixture.dz_m * np.array([0, 0, 1.0])
        + start.rot[:, 1] * (-sc.cable.approach_m)
        + start.rot[:, 0] * offset
    )
    c_quat = np.empty(4)
    mujoco.mju_mat2Quat(c_quat, np.ascontiguousarray(start.rot).reshape(9))
    n = sc.cable.segments
    spacing = sc.cable.spacing_m
    clips = "".join(
        clip_body_xml(fr.fixture.name, fr.fixture.spec, tuple(fr.pos_m), fr.fixture.yaw_rad)
        for fr in cell.frames.values()
    )
    eqs = []
    for name in ("left", "right"):
        for i, v in enumerate(cell._held_vertices(name, cell._start_vertex(name))):
            eqs.append(
                f'<connect name="{name}_grasp_{i}" body1="cable_{v}" body2="{arms[name].grasp_body}" '
                f'anchor="0 0 0" solref="0.002 1"/>'
            )
    bx, by = b.center_xy_m
    hx, hy = b.half_size_xy_m
    board_pos = f"{bx} {by} {b.top_z_m - b.thickness_m / 2}"
    return f"""<mujoco model="clipfix_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{sc.timestep_s}" integrator="discrete" gravity="0 0 -9.81"/>
  <default>{env_default_xml()}</default>
  <worldbody>
    <light name="top" pos="0.5 0 1.5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="2 2 0.1" contype="1" conaffinity="0"/>
    <geom name="board" class="clipfix_env" type="box" size="{hx} {hy} {b.thickness_m / 2}"
          pos="{board_pos}" rgba="0.55 0.45 0.3 1"/>
    {"".join(arm_body_xml(a) for a in arms.values())}
    {clips}
    <flexcomp name="cable" type="grid" dim="1" count="{n + 1} 1 1"
              spacing="{spacing:.6g} {spacing:.6g} {spacing:.6g}"
              pos="{c_pos[0]:.6g} {c_pos[1]:.6g} {c_pos[2]:.6g}"
              quat="{c_quat[0]:.9g} {c_quat[1]:.9g} {c_quat[2]:.9g} {c_quat[3]:.9g}"
              radius="{cab.radius_m}" mass="{cab.mass_per_m_kg * sc.cable.length_m:.6g}"
              rgba="0.9 0.3 0.1 1">
      <contact condim="3" contype="4" conaffinity="1" selfcollide="none"
               friction="0.3" solref="0.004 1"/>
      <edge equality="true" solref="0.002 1" solimp="0.999 0.9999 0.001"/>
      <elasticity young="{cab.young_pa}" poisson="0.3" damping="0.002"/>
    </flexcomp>
  </worldbody>
  <equality>
    {"".join(eqs)}
  </equality>
  <actuator>
    {"".join(arm_actuator_xml(a) for a in arms.values())}
  </actuator>
</mujoco>"""


def model_fields(model: object, prefix: str = "") -> dict[str, np.ndarray]:
    """Every numeric field of an MjModel (opt, vis, stat included) as arrays, and its names."""
    out: dict[str, np.ndarray] = {}
    for k in dir(model):
        if k.startswith("_"):
            continue
        v = getattr(model, k)
        if isinstance(v, np.ndarray):
            out[prefix + k] = v
        elif isinstance(v, bytes):
            out[prefix + k] = np.frombuffer(v, dtype=np.uint8)
        elif isinstance(v, int | float) and not isinstance(v, bool):
            out[prefix + k] = np.array(v)
        elif k in ("opt", "vis", "stat") or (prefix.startswith("vis.") and not callable(v)):
            out.update(model_fields(v, f"{prefix}{k}."))
    return out


def assert_same_model(got: mujoco.MjModel, want: mujoco.MjModel) -> None:
    a, b = model_fields(got), model_fields(want)
    assert sorted(a) == sorted(b)
    assert "names" in a and "body_mass" in a and "opt.timestep" in a and "vis.global_.fovy" in a
    differ = [
        k
        for k in sorted(a)
        if a[k].shape != b[k].shape or not np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")
    ]
    assert not differ, f"{len(differ)} of {len(a)} fields differ: {differ[:20]}"


def _scenes() -> dict[str, Scene]:
    base = Scene()
    left_s = dataclasses.replace(
        base.cable, master="left", variant="S", segments=24, length_m=0.36, grasp_offset_m=0.01
    )
    return {
        "default": base,
        "table3": load_scene("sim/assets/table3.toml"),
        "p4": scene_from_dict(tomllib.loads(ONE_FIXTURE_SCENE), name="p4"),
        "left-master-S-cable": dataclasses.replace(base, cable=left_s),
    }


@pytest.mark.parametrize("name", sorted(_scenes()))
def test_the_cell_model_equals_the_one_its_mjcf_text_compiled_to(name: str) -> None:
    cell = Cell(_scenes()[name])
    want = mujoco.MjModel.from_xml_string(_reference_xml(cell))
    arms = {n: a.spec for n, a in cell.arms.items()}
    grasps = {n: cell._held_vertices(n, cell._start_vertex(n)) for n in ("left", "right")}
    got = cell_spec(cell.scene, cell.frames, arms, grasps).compile()
    assert (got.nbody, got.njnt, got.ngeom, got.nflex, got.neq, got.nu) == (
        want.nbody,
        want.njnt,
        want.ngeom,
        want.nflex,
        want.neq,
        want.nu,
    )
    assert_same_model(got, want)


def test_standalone_arms_from_the_spec_equal_the_mjcf_text() -> None:
    arms = [
        panda.PandaArm("left_", (0.1, -0.35, 0.02), 0.3),
        panda.PandaArm("right_", (0.1, 0.35, 0.02), -2.5),
    ]
    want = mujoco.MjModel.from_xml_string(standalone_xml(arms))
    got = panda_spec.standalone_spec(arms).compile()
    assert_same_model(got, want)


@pytest.mark.parametrize("preload", [0.0, 0.4])
@pytest.mark.parametrize("clip", sorted(CLIP_CATALOGUE))
def test_a_clip_from_the_spec_equals_its_mjcf_text(clip: str, preload: float) -> None:
    spec = dataclasses.replace(CLIP_CATALOGUE[clip], preload_rad=preload, friction=0.27)
    pos, yaw = (0.52, -0.06, 0.08), -math.pi / 2 + 0.1
    want = mujoco.MjModel.from_xml_string(
        '<mujoco><compiler angle="radian" autolimits="true"/>'
        f"<default>{env_default_xml()}</default>"
        f"<worldbody>{clip_body_xml('P1', spec, pos, yaw)}</worldbody></mujoco>"
    )
    ms = mujoco.MjSpec()
    ms.compiler.degree = False
    env = add_env_default(ms)
    add_clip_body(ms.worldbody, env, "P1", spec, pos, yaw)
    assert_same_model(ms.compile(), want)
