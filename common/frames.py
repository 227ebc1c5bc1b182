"""Object frames: unit quaternions (w, x, y, z) to rotations, and forces read along an axis, in one place."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def quat_to_mat(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion [w, x, y, z] (normalised here)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def insertion_axis(quat_wxyz: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """World direction of an object frame's y axis (the rotation's second column).

    Plain floats, no numpy: the estimator's tick assembler calls it per context
    and projects forces with it on every tick. Expects a unit quaternion.
    """
    w, x, y, z = (float(v) for v in quat_wxyz)
    return (2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x))


def along(axis: tuple[float, float, float], v: Sequence[float]) -> float:
    """The component of ``v`` (its first three entries) along ``axis``, in plain floats.

    The estimator's tick assembler reads every force with it; whoever must get
    the very same numbers (the experiments' in-process trials) reads them with
    it too: another order of the sum, or a numpy dot product, can differ in
    the last bit.
    """
    ax, ay, az = axis
    return ax * v[0] + ay * v[1] + az * v[2]
