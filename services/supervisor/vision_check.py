"""The supervisor's check of a detachment by vision: where the cable crosses the clip."""

from __future__ import annotations

import logging

import numpy as np

from common.primitives import object_coords
from common.wire.messages import CableShape
from services.core.supervisor import Seen, cable_y_at_clip, where_seen
from services.core.tracking import PlanError
from services.supervisor.commander import Commander

logger = logging.getLogger("clipfix.supervisor")


class VisionCheck(Commander):
    """What vision says: the newest shape, and where the cable lies at the active clip."""

    def _check_by_vision(self, since_s: float) -> tuple[float | None, Seen | None]:
        """After a detachment, or an MP that ran on: where vision sees the cable cross the
        clip (y), and what that is.

        Takes the frames observed from ``config.vision_settle_s`` after ``since_s``,
        waiting for ``config.vision_min_frames`` of them; (None, None) when vision is
        silent (no fresh shape: a cell run without the vision stub).
        """
        if self._recent_shape() is None:
            logger.info("vision: no recent shape, zeta and the hands decide alone")
            return None, None
        t0 = since_s + self.config.vision_settle_s
        self._until(
            lambda: len(self.link.shapes_since(t0)) >= self.config.vision_min_frames,
            self.config.vision_wait_s,
        )
        ys = [
            y
            for m in self.link.shapes_since(t0)
            if (y := cable_y_at_clip(object_coords(self.frame, m.points))) is not None
        ]
        if len(ys) < self.config.vision_min_frames:
            logger.info(
                "vision: %d frame(s) cross the clip, too few: zeta and the hands decide alone", len(ys)
            )
            return None, None
        y = float(np.median(ys))
        spec = self.scene.fixture(self.frame.name).spec
        seen = where_seen(y, spec.rear_wall_y_m, self.scene.cable.cable.radius_m)
        logger.info(
            "vision: the cable crosses the clip at y = %+.1f mm (median of %d frames): %s%s",
            y * 1e3, len(ys), seen.value, "" if seen == Seen.POCKET else ", not in the pocket",
        )  # fmt: skip
        return y, seen

    def _recent_shape(self) -> CableShape | None:
        """The newest vision frame if it is younger than ``config.shape_max_age_s`` of sim time."""
        s = self.link.shape
        return (
            s
            if s is not None and self.link.sim_time() - s.stamp_ns * 1e-9 < self.config.shape_max_age_s
            else None
        )

    def _fresh_shape(self) -> CableShape:
        if not self._until(lambda: self._recent_shape() is not None, self.config.shape_wait_s):
            raise PlanError("no recent cable shape from vision")
        s = self.link.shape
        assert s is not None
        return s
