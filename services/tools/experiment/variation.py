"""The trial-to-trial variation of a real cell, drawn from a seeded generator.

Each trial's cell is built with errors the commander does not know, within
these ranges (standard deviations unless said; a real harness board's fixtures
sit on pins, the arms are calibrated, the cable is grasped by hand or by a
camera-guided grasp):

- fixture position, along the cable and the insertion axis: 0.5 mm each
  (clipped to 1.5 mm): dowel-pin placement on a board plus the hand-eye
  calibration's error, which the Panda's own repeatability (0.1 mm, datasheet)
  does not hide;
- fixture height: 0.3 mm, on top of the scene's δz;
- fixture yaw: 0.5 deg;
- grasp offset along the cable: uniform in +-5 mm (the held segment is not
  centred on the clip);
- the cable's start distance in front of the clip: uniform in +-3 mm (its start
  shape after the previous move);
- the sensor-noise seed.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sim.scene import Scene

XY_STD_M = 0.0005
XY_CLIP_M = 0.0015
DZ_STD_M = 0.0003
YAW_STD_DEG = 0.5
GRASP_OFFSET_M = 0.005
APPROACH_M = 0.003


@dataclass(frozen=True)
class Variation:
    """One trial's errors (see the module docstring)."""

    dx_m: float = 0.0
    dy_m: float = 0.0
    dz_m: float = 0.0
    dyaw_deg: float = 0.0
    grasp_offset_m: float = 0.0
    approach_delta_m: float = 0.0
    noise_seed: int = 0

    @staticmethod
    def draw(rng: np.random.Generator) -> Variation:
        dx, dy = np.clip(rng.normal(0.0, XY_STD_M, 2), -XY_CLIP_M, XY_CLIP_M)
        return Variation(
            dx_m=float(dx),
            dy_m=float(dy),
            dz_m=float(rng.normal(0.0, DZ_STD_M)),
            dyaw_deg=float(rng.normal(0.0, YAW_STD_DEG)),
            grasp_offset_m=float(rng.uniform(-GRASP_OFFSET_M, GRASP_OFFSET_M)),
            approach_delta_m=float(rng.uniform(-APPROACH_M, APPROACH_M)),
            noise_seed=int(rng.integers(0, 2**31 - 1)),
        )

    def apply(self, scene: Scene, fixture: str) -> Scene:
        """``scene`` as built: ``fixture`` moved by these errors, the cable grasped off centre."""
        fixtures = []
        for f in scene.fixtures:
            if f.name == fixture:
                yaw = np.radians(f.yaw_deg)
                # dx along the cable (object x), dy along the insertion (object y).
                ex = np.array([np.cos(yaw), np.sin(yaw)])
                ey = np.array([-np.sin(yaw), np.cos(yaw)])
                xy = np.array(f.xy_m) + self.dx_m * ex + self.dy_m * ey
                f = replace(
                    f,
                    xy_m=(float(xy[0]), float(xy[1])),
                    yaw_deg=f.yaw_deg + self.dyaw_deg,
                    dz_m=f.dz_m + self.dz_m,
                )
            fixtures.append(f)
        cable = replace(
            scene.cable,
            grasp_offset_m=self.grasp_offset_m,
            approach_m=max(0.0, scene.cable.approach_m + self.approach_delta_m),
        )
        return replace(scene, fixtures=tuple(fixtures), cable=cable)
