"""The cell posed from a recorded frame and drawn by MuJoCo's offscreen renderer.

The model is the sim's own (``sim.physics.Cell`` of the run's scene). Each
picture sets both arms' joints from the recorded states and runs
``mj_forward``; the cable is drawn from the recorded true shape as one capsule
per segment added to the renderer's scene. The model's own flex cable lies
where the sim started it, so it is hidden.

Import this module only after :func:`services.tools.render.gl.choose`: importing
``mujoco`` fixes its OpenGL backend.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from common.errors import ConfigError
from services.tools.render.timeline import Frame
from sim.physics import Cell
from sim.scene import Scene

CLIP_CAMERA = "clip"  # a free camera aimed at the active clip
BOARD_CAMERA = "board"  # a free camera over the whole board
# The clip camera looks along the clip's cable axis turned 35 deg away from its
# insertion axis, a little from above: the clip's slot shows nearly in profile
# and the cable is pushed across the picture into it [deg, deg, m].
CLIP_AZIMUTH_DEG = -35.0
CLIP_ELEVATION_DEG = -15.0
CLIP_DISTANCE_M = 0.14
BOARD_AZIMUTH_DEG = 180.0  # from in front of the board, towards the arms' bases
BOARD_ELEVATION_DEG = -50.0
BOARD_DISTANCE_M = 0.9
CABLE_RGBA = np.array([0.9, 0.3, 0.1, 1.0], dtype=np.float32)  # the sim's flexcomp colour
MULTISAMPLES = 4
# The arms' opacity: the hands hang over the clip they work at, and shown solid they
# hide the cable at the clip from every side [-].
ARM_ALPHA = 0.3
HEADLIGHT_AMBIENT = 0.35
HEADLIGHT_DIFFUSE = 0.6
MIN_SIZE, MAX_SIZE = 16, 4096  # picture width and height [px]
CAPTION_HEIGHT_FRACTION = 1 / 28  # caption text height in the picture's height


@dataclass(frozen=True)
class CameraSpec:
    """Where the picture is seen from: a named camera of the model, or a free one.

    ``name`` is :data:`CLIP_CAMERA` (aimed at the active clip),
    :data:`BOARD_CAMERA` or a camera of the model. The angles and distance
    override a free camera's defaults (None: the default); the azimuth of the
    clip camera is counted from the clip's cable axis.
    """

    name: str = CLIP_CAMERA
    azimuth_deg: float | None = None
    elevation_deg: float | None = None
    distance_m: float | None = None


def check_size(width: int, height: int) -> None:
    """Raises ConfigError for a picture size the renderer cannot make."""
    for name, v in (("width", width), ("height", height)):
        if not MIN_SIZE <= v <= MAX_SIZE:
            raise ConfigError(name, v, f"must be within [{MIN_SIZE}, {MAX_SIZE}] px")


class CellPicture:
    """Draws frames of a recorded run of ``scene``.

    Args:
        scene: the scene the run used (its clips, board, arms and cable radius).
        width, height: picture size [px].
        camera: where to look from.

    Raises:
        ConfigError: a bad size or an unknown camera.
        Exception: whatever the OpenGL layer raises when it cannot make a
            context (the caller falls back to another backend).
    """

    def __init__(self, scene: Scene, width: int, height: int, camera: CameraSpec) -> None:
        check_size(width, height)
        self.scene = scene
        self.cell = Cell(scene)
        m = self.model = self.cell.model
        self.data = self.cell.data
        self._named_camera = -1
        if camera.name not in (CLIP_CAMERA, BOARD_CAMERA):
            names = [m.camera(i).name for i in range(m.ncam)]
            if camera.name not in names:
                own = (
                    f"one of the model's cameras {names}" if names else "a camera of the model (it has none)"
                )
                valid = f"must be {CLIP_CAMERA!r}, {BOARD_CAMERA!r} or {own}"
                raise ConfigError("camera", camera.name, valid)
            self._named_camera = m.camera(camera.name).id
        self.camera = camera
        m.vis.global_.offwidth = max(width, m.vis.global_.offwidth)
        m.vis.global_.offheight = max(height, m.vis.global_.offheight)
        m.vis.quality.offsamples = MULTISAMPLES
        # The scene's one top light leaves the clips' sides black: a headlight shows what the camera faces.
        m.vis.headlight.ambient[:] = HEADLIGHT_AMBIENT
        m.vis.headlight.diffuse[:] = HEADLIGHT_DIFFUSE
        self._see_through_arms(ARM_ALPHA)
        self.width, self.height = width, height
        self._radius = scene.cable.cable.radius_m
        self._segments_max = 4 * (scene.cable.segments + 1)  # room for any recorded shape
        self.renderer = mujoco.Renderer(m, height, width, max_geom=m.ngeom + self._segments_max + 100)
        self.option = mujoco.MjvOption()
        self.option.flexgroup[:] = 0  # the model's own cable: not where the recorded one is
        self._free = mujoco.MjvCamera()
        self._free.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._sites = {name: arm.site for name, arm in self.cell.arms.items()}
        font_px = max(9, round(height * CAPTION_HEIGHT_FRACTION))
        self._font = ImageFont.load_default(size=font_px)

    def close(self) -> None:
        self.renderer.close()

    def render(self, frame: Frame, fixture: str | None = None) -> np.ndarray:
        """The picture of ``frame``, (height, width, 3) uint8 RGB, with a caption.

        Args:
            frame: what to show.
            fixture: the clip the clip camera aims at; default the frame's active
                fixture, else the one nearest the hands.
        """
        m, d = self.model, self.data
        for arm, q in frame.q_rad.items():
            d.qpos[self.cell.arms[arm].qpos] = q
        mujoco.mj_forward(m, d)
        target = fixture or frame.fixture or self._nearest_fixture()
        if self._named_camera >= 0:
            self.renderer.update_scene(d, camera=self._named_camera, scene_option=self.option)
        else:
            self._aim(target)
            self.renderer.update_scene(d, camera=self._free, scene_option=self.option)
        # No shadows: the translucent arms would still cast solid ones over the clip,
        # and on a software renderer (llvmpipe) they cost 2-4 times the rest of a picture.
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._add_cable(frame.cable_m)
        picture = self.renderer.render()
        return self._caption(picture, frame, target)

    # -------------------------------------------------------------- private
    def _aim(self, fixture: str) -> None:
        c, spec = self._free, self.camera
        if spec.name == BOARD_CAMERA:
            b = self.scene.board
            c.lookat[:] = (b.center_xy_m[0], b.center_xy_m[1], b.top_z_m)
            az, el, dist = BOARD_AZIMUTH_DEG, BOARD_ELEVATION_DEG, BOARD_DISTANCE_M
            yaw = 0.0
        else:
            f = self.cell.frames[fixture]
            c.lookat[:] = f.pos_m
            az, el, dist = CLIP_AZIMUTH_DEG, CLIP_ELEVATION_DEG, CLIP_DISTANCE_M
            yaw = math.degrees(f.fixture.yaw_rad)
        c.azimuth = yaw + (az if spec.azimuth_deg is None else spec.azimuth_deg)
        c.elevation = el if spec.elevation_deg is None else spec.elevation_deg
        c.distance = dist if spec.distance_m is None else spec.distance_m

    def _see_through_arms(self, alpha: float) -> None:
        """Make the arms' geoms translucent: the hands hang over the clip they work at."""
        m = self.model
        for name in self.cell.arms:
            prefix = f"{name}_"
            for g in range(m.ngeom):
                if m.body(m.geom_bodyid[g]).name.startswith(prefix):
                    m.geom_rgba[g, 3] = min(m.geom_rgba[g, 3], alpha)
                    m.geom_matid[g] = -1  # a material's own alpha would win over the geom's

    def _nearest_fixture(self) -> str:
        """The fixture nearest the middle of the hands (the one a run without MP contexts works at)."""
        hands = np.mean([self.data.site_xpos[s] for s in self._sites.values()], axis=0)
        names = list(self.cell.frames)
        dist = [float(np.linalg.norm(self.cell.frames[n].pos_m[:2] - hands[:2])) for n in names]
        return names[int(np.argmin(dist))]

    def _add_cable(self, points: np.ndarray) -> None:
        scn = self.renderer.scene
        room = scn.maxgeom - scn.ngeom
        if len(points) - 1 > room:
            valid = f"must have at most {room + 1} to be drawn"
            raise ConfigError("cable shape", f"{len(points)} points", valid)
        eye = np.eye(3).reshape(-1)
        zero = np.zeros(3)
        for a, b in zip(points[:-1], points[1:], strict=True):
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, zero, zero, eye, CABLE_RGBA)
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, self._radius, a, b)
            scn.ngeom += 1

    def _caption(self, picture: np.ndarray, frame: Frame, target: str) -> np.ndarray:
        fixture = frame.fixture or target
        clip = self.scene.fixture(fixture).clip if fixture else ""
        parts = [f"t = {frame.t_s:7.3f} s", f"{fixture} ({clip})" if fixture else "", frame.mp]
        if fixture:
            parts.append("cable in the pocket" if fixture in frame.in_pocket else "")
        img = Image.fromarray(picture)
        draw = ImageDraw.Draw(img)
        pad = max(2, self.height // 100)
        draw.text(
            (pad, pad),
            "   ".join(p for p in parts if p),
            fill=(255, 255, 255),
            font=self._font,
            stroke_width=1,
            stroke_fill=(0, 0, 0),
        )
        return np.asarray(img)
