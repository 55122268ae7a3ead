"""Skeleton normalisation before the pose backbone: scene and scale invariance.

A window of joints (T, 19, 3) in :mod:`adlstate.skeleton` order is

1. centred on the waist (its mean position over the window, so motion
   within the window is kept),
2. scaled by body size (the mean length of the 18 bones over the window),
3. rotated into a body frame: x along the hips (left to right), z along
   the spine (waist to collar) made orthogonal to x, y = z x x.

The result does not depend on where the sensor stands, which way its axes
point (the CITI clips are z-up, raw Kinect is y-up with depth along z), or
the person's size.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from adlstate import skeleton
from adlstate._validation import as_float_array
from adlstate.errors import ShapeError

__all__ = ["body_frame", "normalize_skeleton"]

_WAIST = skeleton.joint_index("waist")
_COLLAR = skeleton.joint_index("collar")
_LEFT_HIP = skeleton.joint_index("left_hip")
_RIGHT_HIP = skeleton.joint_index("right_hip")
_BONES = np.array(skeleton.BONES)


def body_frame(
    joints: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """``(centre (3,), rotation (3, 3), scale)`` of one window (T, 19, 3)."""
    centre = joints[:, _WAIST].mean(axis=0)
    bones = joints[:, _BONES[:, 1]] - joints[:, _BONES[:, 0]]
    scale = float(np.linalg.norm(bones, axis=-1).mean())
    across = (joints[:, _RIGHT_HIP] - joints[:, _LEFT_HIP]).mean(axis=0)
    up = (joints[:, _COLLAR] - joints[:, _WAIST]).mean(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # degenerate: NaN, refused by the caller
        x = across / np.linalg.norm(across)
        z = up - (up @ x) * x
        z /= np.linalg.norm(z)
    y = np.cross(z, x)
    return centre, np.stack([x, y, z]), scale


def normalize_skeleton(joints: object) -> NDArray[np.float64]:
    """The normalised window, same shape: (T, 19, 3) or a batch (N, T, 19, 3).

    Raises :class:`~adlstate.ShapeError` for another shape, and for a
    degenerate skeleton (all joints in one point, or hips on the spine).
    """
    array = np.asarray(joints)
    array = as_float_array(joints, "joints", ndim=4 if array.ndim == 4 else 3)
    if array.shape[-2:] != (skeleton.N_JOINTS, 3):
        raise ShapeError(
            f"The 'joints' parameter must be (T, 19, 3) or (N, T, 19, 3); got {array.shape}.",
            array.shape,
        )
    if array.ndim == 4:
        return np.stack([normalize_skeleton(window) for window in array])
    centre, rotation, scale = body_frame(array)
    if not (scale > 0 and np.isfinite(rotation).all()):
        raise ShapeError(
            "Cannot normalise a degenerate skeleton (no bone length, or hips along the spine).",
            array.shape,
        )
    return ((array - centre) @ rotation.T) / scale
