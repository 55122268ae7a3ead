"""The 19-joint skeleton used throughout adlstate, and converters into it.

The layout is Nuitrack's 19 joints, the skeleton the POVNet+ paper tracks
("head, neck, collar, waist, shoulders, elbows, wrists, hands, hips, knees,
and ankles"). Every array of joints in adlstate has its joints in the order
of :data:`JOINT_NAMES`.

Converters map other sensors' layouts onto it by a fixed linear map per frame:
a target joint is either one source joint or the mean of a few (for joints a
sensor lacks, such as Kinect v1's neck). They change which joints there are,
never the axes or the units: orientation and scale are normalised later, by
the encoder (``adlstate_models``).

Example
-------
>>> import numpy as np
>>> from adlstate import skeleton
>>> skeleton.N_JOINTS
19
>>> frames = np.zeros((4, 25, 3))
>>> skeleton.from_kinect_v2(frames).shape
(4, 19, 3)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate._validation import as_float_array
from adlstate.errors import ShapeError, UnknownLabelError

__all__ = [
    "BONES",
    "CITI_JOINTS",
    "JOINT_NAMES",
    "KINECT_V1_JOINTS",
    "KINECT_V2_JOINTS",
    "MEDIAPIPE_JOINTS",
    "N_JOINTS",
    "adjacency",
    "from_citi",
    "from_kinect_v1",
    "from_kinect_v2",
    "from_mediapipe",
    "joint_index",
]

JOINT_NAMES: tuple[str, ...] = (
    "head", "neck", "collar", "torso", "waist",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand",
    "left_hip", "left_knee", "left_ankle",
    "right_hip", "right_knee", "right_ankle",
)  # fmt: skip
N_JOINTS = len(JOINT_NAMES)

_BONE_NAMES = (
    ("head", "neck"), ("neck", "collar"), ("collar", "torso"), ("torso", "waist"),
    ("collar", "left_shoulder"), ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_wrist"), ("left_wrist", "left_hand"),
    ("collar", "right_shoulder"), ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_wrist"), ("right_wrist", "right_hand"),
    ("waist", "left_hip"), ("left_hip", "left_knee"), ("left_knee", "left_ankle"),
    ("waist", "right_hip"), ("right_hip", "right_knee"), ("right_knee", "right_ankle"),
)  # fmt: skip
#: The skeleton's edges as pairs of joint indices: a tree of 18 bones.
BONES: tuple[tuple[int, int], ...] = tuple(
    (JOINT_NAMES.index(a), JOINT_NAMES.index(b)) for a, b in _BONE_NAMES
)

KINECT_V2_JOINTS: tuple[str, ...] = (
    "spine_base", "spine_mid", "neck", "head", "shoulder_left", "elbow_left",
    "wrist_left", "hand_left", "shoulder_right", "elbow_right", "wrist_right",
    "hand_right", "hip_left", "knee_left", "ankle_left", "foot_left", "hip_right",
    "knee_right", "ankle_right", "foot_right", "spine_shoulder", "hand_tip_left",
    "thumb_left", "hand_tip_right", "thumb_right",
)  # fmt: skip
KINECT_V1_JOINTS: tuple[str, ...] = (
    "hip_center", "spine", "shoulder_center", "head", "shoulder_left", "elbow_left",
    "wrist_left", "hand_left", "shoulder_right", "elbow_right", "wrist_right",
    "hand_right", "hip_left", "knee_left", "ankle_left", "foot_left", "hip_right",
    "knee_right", "ankle_right", "foot_right",
)  # fmt: skip
#: CITI-DailyActivities 3D: Kinect v1 without hip_center, which is the origin.
CITI_JOINTS: tuple[str, ...] = (
    "shoulder_left", "shoulder_right", "shoulder_center", "spine", "hip_left",
    "hip_right", "elbow_left", "elbow_right", "wrist_left", "wrist_right",
    "hand_left", "hand_right", "knee_left", "knee_right", "ankle_left",
    "ankle_right", "foot_left", "foot_right", "head",
)  # fmt: skip
MEDIAPIPE_JOINTS: tuple[str, ...] = (
    "nose", "left_eye_inner", "left_eye", "left_eye_outer", "right_eye_inner",
    "right_eye", "right_eye_outer", "left_ear", "right_ear", "mouth_left",
    "mouth_right", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_pinky", "right_pinky", "left_index",
    "right_index", "left_thumb", "right_thumb", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle", "left_heel",
    "right_heel", "left_foot_index", "right_foot_index",
)  # fmt: skip

_SIDES = ("left", "right")
_LIMBS = ("shoulder", "elbow", "wrist", "hand", "hip", "knee", "ankle")

# Kinect v1/v2 name limbs "<limb>_<side>"; Nuitrack "<side>_<limb>".
_KINECT_LIMBS = {f"{s}_{limb}": (f"{limb}_{s}",) for s in _SIDES for limb in _LIMBS}

_FROM_KINECT_V2: dict[str, tuple[str, ...]] = {
    "head": ("head",), "neck": ("neck",), "collar": ("spine_shoulder",),
    "torso": ("spine_mid",), "waist": ("spine_base",), **_KINECT_LIMBS,
}  # fmt: skip
# Kinect v1 has no neck: it is taken halfway between the shoulder centre and the head.
_FROM_KINECT_V1: dict[str, tuple[str, ...]] = {
    "head": ("head",), "neck": ("shoulder_center", "head"), "collar": ("shoulder_center",),
    "torso": ("spine",), "waist": ("hip_center",), **_KINECT_LIMBS,
}  # fmt: skip
# CITI removed hip_center (the origin); neck and collar are both its shoulder centre,
# as in the data set's own loader.
_FROM_CITI: dict[str, tuple[str, ...]] = {
    "head": ("head",), "neck": ("shoulder_center",), "collar": ("shoulder_center",),
    "torso": ("spine",), "waist": (), **_KINECT_LIMBS,
}  # fmt: skip
# MediaPipe has no spine: the collar is the shoulders' midpoint, the waist the hips',
# the torso halfway between them; the head is between the ears, the hand the mean of
# the pinky, index and thumb landmarks.
_FROM_MEDIAPIPE: dict[str, tuple[str, ...]] = {
    "head": ("left_ear", "right_ear"),
    "neck": ("left_ear", "right_ear", "left_shoulder", "right_shoulder"),
    "collar": ("left_shoulder", "right_shoulder"),
    "torso": ("left_shoulder", "right_shoulder", "left_hip", "right_hip"),
    "waist": ("left_hip", "right_hip"),
    **{f"{s}_{limb}": (f"{s}_{limb}",) for s in _SIDES for limb in _LIMBS if limb != "hand"},
    **{f"{s}_hand": (f"{s}_pinky", f"{s}_index", f"{s}_thumb") for s in _SIDES},
}


def _conversion_matrix(
    mapping: Mapping[str, Sequence[str]], source: Sequence[str]
) -> NDArray[np.float64]:
    matrix = np.zeros((N_JOINTS, len(source)))
    for target, parts in mapping.items():
        for part in parts:
            matrix[JOINT_NAMES.index(target), source.index(part)] = 1.0 / len(parts)
    return matrix


_MATRICES = {
    "kinect_v2": (_conversion_matrix(_FROM_KINECT_V2, KINECT_V2_JOINTS), KINECT_V2_JOINTS),
    "kinect_v1": (_conversion_matrix(_FROM_KINECT_V1, KINECT_V1_JOINTS), KINECT_V1_JOINTS),
    "citi": (_conversion_matrix(_FROM_CITI, CITI_JOINTS), CITI_JOINTS),
    "mediapipe": (_conversion_matrix(_FROM_MEDIAPIPE, MEDIAPIPE_JOINTS), MEDIAPIPE_JOINTS),
}


def _convert(joints: Any, layout: str) -> NDArray[np.float64]:
    matrix, names = _MATRICES[layout]
    array = np.asarray(joints)
    ndim = array.ndim if array.ndim in (2, 3) else 3
    array = as_float_array(joints, "joints", ndim=ndim)
    if array.shape[-2:] != (len(names), 3):
        raise ShapeError(
            f"The 'joints' parameter must have shape (T, {len(names)}, 3) or ({len(names)}, 3) "
            f"for the {layout} layout; got {array.shape} instead.",
            array.shape,
        )
    return np.ascontiguousarray(np.einsum("ij,...jd->...id", matrix, array))


def from_kinect_v2(joints: Any) -> NDArray[np.float64]:
    """Kinect v2 / NTU RGB+D joints, shape (T, 25, 3) or (25, 3), to (T, 19, 3)."""
    return _convert(joints, "kinect_v2")


def from_kinect_v1(joints: Any) -> NDArray[np.float64]:
    """Kinect v1 joints, shape (T, 20, 3) or (20, 3), to (T, 19, 3).

    Kinect v1 has no neck joint; it is placed halfway between the shoulder
    centre and the head.
    """
    return _convert(joints, "kinect_v1")


def from_citi(joints: Any) -> NDArray[np.float64]:
    """CITI-DailyActivities 3D joints, shape (T, 19, 3), to the Nuitrack order.

    CITI stores Kinect v1 without its hip centre, which is the origin: the
    waist comes out at (0, 0, 0) and neck equals collar.
    """
    return _convert(joints, "citi")


def from_mediapipe(joints: Any) -> NDArray[np.float64]:
    """MediaPipe Pose world landmarks, shape (T, 33, 3) or (33, 3), to (T, 19, 3).

    Joints MediaPipe lacks are means of landmarks: head between the ears,
    neck between ears and shoulders, collar between the shoulders, waist
    between the hips, torso between shoulders and hips, each hand the mean of
    its pinky, index and thumb.
    """
    return _convert(joints, "mediapipe")


def joint_index(name: str) -> int:
    """Index of the joint called ``name`` in :data:`JOINT_NAMES`."""
    try:
        return JOINT_NAMES.index(name)
    except ValueError:
        raise UnknownLabelError(
            f"Unknown joint {name!r}; valid joints are {', '.join(JOINT_NAMES)}.", name
        ) from None


def adjacency(*, self_loops: bool = True, normalized: bool = True) -> NDArray[np.float64]:
    """The (19, 19) adjacency matrix of :data:`BONES`, for graph convolutions.

    With ``normalized`` it is the symmetric normalisation
    ``D^-1/2 (A + I) D^-1/2`` of Kipf and Welling (with ``I`` only when
    ``self_loops``).
    """
    matrix = np.zeros((N_JOINTS, N_JOINTS))
    for a, b in BONES:
        matrix[a, b] = matrix[b, a] = 1.0
    if self_loops:
        matrix += np.eye(N_JOINTS)
    if normalized:
        inv_sqrt_degree = 1.0 / np.sqrt(matrix.sum(axis=1))
        matrix = inv_sqrt_degree[:, None] * matrix * inv_sqrt_degree[None, :]
    return matrix
