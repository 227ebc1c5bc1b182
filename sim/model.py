"""The cell's MjModel, built with ``mujoco.MjSpec`` (MuJoCo's model-editing API).

One world: the floor, the harness board, two Panda arms (``sim.panda_spec.add_arm``), the
clip fixtures (``sim.clips_spec.add_clip_body``), and a 1D flex cable (``make_flex``, the
spec's ``<flexcomp>``) whose ends are held by ``connect`` equalities. Elements are
added in the order the former MJCF text listed them, so bodies, geoms, joints and
equalities keep their indices, and the numbers the text rounded (the cable's
placement, every clip dimension) are rounded the same way: the compiled model is the
one the text compiled to, array for array (tests/unit/test_mjspec.py, against the
text kept in tests/mjcf_text.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

from sim import panda, panda_spec
from sim.clips import ENV_CONAFFINITY, ENV_CONTYPE
from sim.clips_spec import add_clip_body, add_env_default
from sim.scene import Fixture, Scene

# Collision bits of the cable: it touches environment geoms only.
CABLE_CONTYPE = 4
CABLE_CONAFFINITY = 1


@dataclass(frozen=True)
class FixtureFrame:
    """A fixture's object frame in the world, as built (``dz_m`` included)."""

    fixture: Fixture
    pos_m: np.ndarray  # (3,) throat centre, world
    rot: np.ndarray  # (3, 3) columns x (cable), y (insertion), z (opening)

    @property
    def design_pos_m(self) -> np.ndarray:
        """Where the throat would be on a flat board (δz = 0): what vision sees."""
        return self.pos_m - np.array([0.0, 0.0, self.fixture.dz_m])


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def quat_wxyz(rot: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot).reshape(9))
    return q


def _g(x: float, digits: int = 6) -> float:
    """``x`` as the MJCF text wrote it, with ``digits`` significant digits."""
    return float(f"{x:.{digits}g}")


def cable_pose(scene: Scene, start: FixtureFrame) -> tuple[np.ndarray, np.ndarray]:
    """Centre (3,) and orientation quaternion (4,) of the straight cable at the start.

    The held segment is centred on the start clip; the tail runs on behind the follower.
    """
    c = scene.cable
    side = 1.0 if c.master == "right" else -1.0
    offset = side * (c.span_m - c.length_m) / 2 + c.grasp_offset_m
    pos = (
        start.pos_m
        - start.fixture.dz_m * np.array([0, 0, 1.0])
        + start.rot[:, 1] * (-c.approach_m)
        + start.rot[:, 0] * offset
    )
    return pos, quat_wxyz(start.rot)


def cell_spec(
    scene: Scene,
    frames: Mapping[str, FixtureFrame],
    arms: Mapping[str, panda.PandaArm],
    grasps: Mapping[str, Sequence[int]],
) -> mujoco.MjSpec:
    """The cell as an uncompiled spec.

    Args:
        scene: what to build.
        frames: every fixture's frame, in the scene's order.
        arms: the arms by name ("left", "right").
        grasps: per arm, the cable vertices its hand holds at the start, one
            ``connect`` equality ``<arm>_grasp_<i>`` each.
    """
    sc = scene
    b = sc.board
    spec = mujoco.MjSpec()
    spec.modelname = "clipfix_cell"
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.option.timestep = sc.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    spec.option.gravity = [0.0, 0.0, -9.81]
    env = add_env_default(spec)
    world = spec.worldbody
    world.add_light(name="top", pos=[0.5, 0.0, 1.5], dir=[0.0, 0.0, -1.0])
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[2.0, 2.0, 0.1],
        contype=ENV_CONTYPE,
        conaffinity=ENV_CONAFFINITY,
    )
    (bx, by), (hx, hy) = b.center_xy_m, b.half_size_xy_m
    world.add_geom(
        default=env,
        name="board",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[hx, hy, b.thickness_m / 2],
        pos=[bx, by, b.top_z_m - b.thickness_m / 2],
        rgba=[0.55, 0.45, 0.3, 1.0],
    )
    for arm in arms.values():
        panda_spec.add_arm(world, arm)
    for fr in frames.values():
        f = fr.fixture
        add_clip_body(world, env, f.name, f.spec, (fr.pos_m[0], fr.pos_m[1], fr.pos_m[2]), f.yaw_rad)
    # The grasps are declared before the cable's edge equality (make_flex adds it), the
    # order the MJCF compiled them in; they name the vertex bodies, resolved at compile.
    for name, vertices in grasps.items():
        for i, v in enumerate(vertices):
            eq = spec.add_equality(
                name=f"{name}_grasp_{i}",
                type=mujoco.mjtEq.mjEQ_CONNECT,
                objtype=mujoco.mjtObj.mjOBJ_BODY,
                name1=f"cable_{v}",
                name2=arms[name].grasp_body,
                solref=[0.002, 1.0],
            )
            eq.data[:3] = 0.0  # the anchor, in the vertex body (a spec's default data is not 0)
    _add_cable(spec, sc, frames[sc.cable.start_fixture])
    for arm in arms.values():
        panda_spec.add_actuators(spec, arm)
    return spec


def _add_cable(spec: mujoco.MjSpec, sc: Scene, start: FixtureFrame) -> None:
    """The cable: a 1D flex of ``segments`` edges, straight along the start clip's x."""
    cab = sc.cable.cable
    pos, quat = cable_pose(sc, start)
    spacing = _g(sc.cable.spacing_m)
    # EI = E pi r^4 / 4 comes from young; damping keeps the discrete rod quiet.
    # The edges are near-hard equality constraints (solimp 0.999): MuJoCo's default
    # impedance scales a constraint's stiffness with the light vertices' mass, and the
    # cable stretched by 20-60 % under the 20 N push; with these it stretches ~1.7 %
    # (a jacketed cable, < 1 %).
    # The flexcomp's <contact> and <elasticity> go in as the defaults make_flex builds
    # from: a young modulus there is what gives a 1D flex its twist bodies.
    d = spec.add_default("clipfix_cable", spec.default)
    d.flex.rgba = [0.9, 0.3, 0.1, 1.0]
    d.flex.condim = 3
    d.flex.contype = CABLE_CONTYPE
    d.flex.conaffinity = CABLE_CONAFFINITY
    d.flex.selfcollide = mujoco.mjtFlexSelf.mjFLEXSELF_NONE
    d.flex.friction[0] = 0.3
    d.flex.solref = [0.004, 1.0]
    d.flex.young = cab.young_pa
    d.flex.poisson = 0.3
    d.flex.damping = 0.002
    spec.worldbody.make_flex(
        "cable",
        type="grid",
        dim=1,
        count=[sc.cable.segments + 1, 1, 1],
        spacing=[spacing] * 3,
        radius=cab.radius_m,
        mass=_g(cab.mass_per_m_kg * sc.cable.length_m),
        equality=1,
        pos=[_g(x) for x in pos],
        quat=[_g(x, 9) for x in quat],
        default=d,
    )
    (edges,) = [e for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_FLEX]
    edges.solref = [0.002, 1.0]
    edges.solimp[:3] = [0.999, 0.9999, 0.001]
