"""Ground truth of the clips, for evaluation only: what of each clip the cable touches.

``ClipProbe`` reads it off a cell's MjData each tick: which part of a clip (its
compliant opening, its base, its rear wall) the cable touches, the contact force,
and whether the cable's centre line is inside the pocket. ``sim.physics.Cell``
owns one; the vision and the estimator never see it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

from sim.model import FixtureFrame

# The pocket test counts the cable as inside once its centre line has passed
# the throat by this fraction of the radius.
POCKET_ENTRY_FRACTION = 0.5

PART_OPENING, PART_BASE, PART_REAR = 0, 1, 2


class ClipTruth(NamedTuple):
    """Ground truth of every clip at one instant (evaluation only), (clips,) each."""

    touching_opening: np.ndarray  # bool: the cable touches the compliant fingers
    touching_base: np.ndarray  # bool: the cable touches the base (C: its front lip)
    in_pocket: np.ndarray  # bool: the cable's centre line is inside the pocket
    at_rear_wall: np.ndarray  # bool: the cable touches the rear wall
    force_n: np.ndarray  # magnitude of the total cable-clip contact force [N]
    resist_y_n: np.ndarray  # that force on the cable along -y of the clip frame [N]


class ClipContacts(NamedTuple):
    """The contact part of ``ClipTruth`` at one tick, or over a window of ticks."""

    touching_opening: np.ndarray
    touching_base: np.ndarray
    at_rear_wall: np.ndarray
    force_n: np.ndarray
    resist_y_n: np.ndarray

    def then(self, later: ClipContacts) -> ClipContacts:
        """This window and a ``later`` one as one: a contact seen in either
        counts, each clip keeps its largest force."""
        return ClipContacts(
            self.touching_opening | later.touching_opening,
            self.touching_base | later.touching_base,
            self.at_rear_wall | later.at_rear_wall,
            np.maximum(self.force_n, later.force_n),
            np.maximum(self.resist_y_n, later.resist_y_n),
        )

    def with_pocket(self, in_pocket: np.ndarray) -> ClipTruth:
        return ClipTruth(
            self.touching_opening,
            self.touching_base,
            in_pocket,
            self.at_rear_wall,
            self.force_n,
            self.resist_y_n,
        )


class ClipProbe:
    """The clips' ground truth at the cell's current state; index tables resolved by name once.

    Args:
        model, data: the cell's.
        frames: the fixtures' frames, in the scene's order (``clip_names``).
        cable_radius_m: the cable's radius [m], for the pocket test.
        vert_bodies: the cable's vertex bodies, from the left hand.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        frames: Sequence[FixtureFrame],
        cable_radius_m: float,
        vert_bodies: np.ndarray,
    ) -> None:
        m = self.model = model
        self.data = data
        self.vert_bodies = vert_bodies
        self.clip_names = tuple(f.fixture.name for f in frames)
        self.geom_clip = np.full(m.ngeom, -1, dtype=np.int64)
        self.geom_part = np.full(m.ngeom, -1, dtype=np.int64)
        for ci, name in enumerate(self.clip_names):
            for g in range(m.ngeom):
                gname = m.geom(g).name
                if not gname.startswith(name + "_"):
                    continue
                part = gname[len(name) + 1 :]
                self.geom_clip[g] = ci
                # The C clip's rigid lip is the front of the base: a cable
                # stopped there is blocked, not at the opening. The roof counts
                # with the fingers it continues (the clip's top).
                self.geom_part[g] = (
                    PART_REAR if part == "rear" else PART_BASE if part in ("base", "lip") else PART_OPENING
                )
        self.clip_body = np.array([m.body(n).id for n in self.clip_names])
        n = len(self.clip_names)
        none, zero = np.zeros(n, bool), np.zeros(n)
        for a in (none, zero):
            a.setflags(write=False)  # shared by every tick without a cable-clip contact
        self._no_contacts = ClipContacts(none, none, none, zero, zero)
        # Plain-Python copies for clip_contacts, whose few contacts a tick cost more as numpy calls.
        self._geom_clip_list = self.geom_clip.tolist()
        self._geom_part_list = self.geom_part.tolist()
        self._contact_force = np.zeros(6)  # mj_contactForce's output, reused
        r = cable_radius_m
        self._clip_rot = np.array([f.rot for f in frames])  # (clips, 3, 3)
        self._clip_y_list = self._clip_rot[:, :, 1].tolist()  # each clip's insertion axis, world
        self._clip_origin_local = np.array([f.rot.T @ f.pos_m for f in frames])
        self._clip_rot_cols = np.hstack([f.rot for f in frames])  # (3, clips * 3)
        self._clip_origin_flat = self._clip_origin_local.reshape(-1)
        # Per clip: |x| bound, y lower and upper bound, |z| bound of the pocket test.
        self._pocket_box = np.array(
            [
                (
                    f.fixture.spec.half_width_m,
                    POCKET_ENTRY_FRACTION * r,
                    f.fixture.spec.rear_wall_y_m,
                    f.fixture.spec.pocket_half_height_m - POCKET_ENTRY_FRACTION * r,
                )
                for f in frames
            ]
        ).T  # (4, clips)

    def clip_contacts(self) -> ClipContacts:
        """Per clip, this step's cable contacts and their force (see ``ClipTruth``).

        Taken every tick for the truth window, and a tick has a handful of
        contacts: plain Python over them costs a third of numpy calls.
        """
        m, d = self.model, self.data
        ncon = d.ncon
        if not ncon:
            return self._no_contacts
        con = d.contact
        clip_of, part_of = self._geom_clip_list, self._geom_part_list
        n = len(self.clip_names)
        touch, base, rear = [False] * n, [False] * n, [False] * n
        force = [[0.0, 0.0, 0.0] for _ in range(n)]
        f6 = self._contact_force
        frames = None
        pairs = zip(con.geom[:ncon].tolist(), con.flex[:ncon].tolist(), strict=True)
        for k, ((g0, g1), (x0, x1)) in enumerate(pairs):
            # Cable-clip contacts: one side a clip geom, the other the cable flex.
            if g0 >= 0 and clip_of[g0] >= 0 and x1 >= 0:
                g, sign = g0, 1.0  # the contact force acts on the second object along +normal
            elif g1 >= 0 and clip_of[g1] >= 0 and x0 >= 0:
                g, sign = g1, -1.0
            else:
                continue
            mujoco.mj_contactForce(m, d, k, f6)
            if frames is None:
                frames = con.frame[:ncon].tolist()
            r = frames[k]  # rows: normal, tangent 1, tangent 2 (world)
            fn, ft1, ft2 = f6[0] * sign, f6[1] * sign, f6[2] * sign
            acc = force[clip_of[g]]
            acc[0] += fn * r[0] + ft1 * r[3] + ft2 * r[6]
            acc[1] += fn * r[1] + ft1 * r[4] + ft2 * r[7]
            acc[2] += fn * r[2] + ft1 * r[5] + ft2 * r[8]
            part = part_of[g]
            (rear if part == PART_REAR else base if part == PART_BASE else touch)[clip_of[g]] = True
        if frames is None:
            return self._no_contacts
        resist = [
            -(f[0] * y[0] + f[1] * y[1] + f[2] * y[2]) for f, y in zip(force, self._clip_y_list, strict=True)
        ]
        return ClipContacts(
            np.array(touch),
            np.array(base),
            np.array(rear),
            np.array([math.hypot(*f) for f in force]),
            np.array(resist),
        )

    def in_pocket(self) -> np.ndarray:
        """Per clip, whether the cable's centre line is inside its pocket now (bool)."""
        pts = self.data.xpos[self.vert_bodies]
        allp = np.vstack([pts, 0.5 * (pts[1:] + pts[:-1])])
        # Every point in every clip's object frame with one product: (points, clips * 3).
        local = allp @ self._clip_rot_cols - self._clip_origin_flat
        ax = np.abs(local[:, 0::3])
        ly = local[:, 1::3]
        az = np.abs(local[:, 2::3])
        box = self._pocket_box
        return ((ax < box[0]) & (ly > box[1]) & (ly < box[2]) & (az < box[3])).any(axis=0)
