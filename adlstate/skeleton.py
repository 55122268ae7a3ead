"""The 19-joint skeleton used throughout adlstate: converters into it and one preparation.

The layout is Nuitrack's 19 joints, the skeleton the POVNet+ paper tracks
("head, neck, collar, waist, shoulders, elbows, wrists, hands, hips, knees,
and ankles"). Every array of joints in adlstate has its joints in the order
of :data:`JOINT_NAMES`.

Two steps take a sensor's joints to what the encoder and the motion gate see:

1. :func:`convert` maps a layout (:data:`LAYOUTS`) onto the 19 joints by a
   fixed linear map per frame and returns a **right-handed** skeleton:
   sources known to be mirrored (CITI) have their x axis negated. The trunk
   follows one convention in every layout, computed from joints every
   sensor measures: ``collar`` is the midpoint of the shoulders, ``waist``
   the midpoint of the hips, ``torso`` halfway between them and ``neck``
   halfway between the collar and the head. Axes and units are left as
   the sensor gave them.
2. :func:`prepare` puts a window of converted joints into the **body
   frame**, in **body units** (see :func:`prepare` for the exact rule): z
   up, x from the left hip to the right hip, y = z x x the way the body
   faces; the origin at the midpoint of the hips; one body unit is the
   mean length of the arm, leg and trunk segments. The result does not
   depend on where the sensor stands, how its axes point or the person's
   size, so motion (eq. 1), the gate's thresholds and embeddings transfer
   across sensors.

Before step 2, :func:`repair` may replace a real recording's corrupted
frames (tracking glitches: spikes, swapped or collapsed limbs, a trunk
twisted beyond what a spine allows), which :func:`outlier_frames` finds
from the window's own robust statistics, by interpolating between the
nearest good frames.

Example
-------
>>> import numpy as np
>>> from adlstate import skeleton
>>> skeleton.N_JOINTS
19
>>> frames = np.zeros((4, 25, 3))
>>> skeleton.convert(frames, layout="kinect_v2").shape
(4, 19, 3)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import median_filter

from adlstate.errors import NonFiniteError, ParameterError, ShapeError, UnknownLabelError
from adlstate.validation import (
    as_float_array,
    check_bool,
    check_finite,
    check_finite_number,
    check_positive_int,
)

__all__ = [
    "BONES",
    "BONE_FLOOR",
    "CENTRINGS",
    "CITI_JOINTS",
    "COCO17_JOINTS",
    "H36M17_JOINTS",
    "JOINT_NAMES",
    "KINECT_V1_JOINTS",
    "KINECT_V2_JOINTS",
    "LAYOUTS",
    "MEDIAPIPE_JOINTS",
    "N_JOINTS",
    "SPIKE_FLOOR",
    "TWIST_FLOOR",
    "Layout",
    "adjacency",
    "body_unit",
    "convert",
    "from_citi",
    "from_kinect_v1",
    "from_kinect_v2",
    "from_mediapipe",
    "joint_index",
    "layout_named",
    "outlier_frames",
    "prepare",
    "repair",
    "resample",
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
#: The 17 COCO keypoints, as RGB pose estimators give them (lifted to 3D).
COCO17_JOINTS: tuple[str, ...] = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)  # fmt: skip
#: Human3.6M's 17 joints in the order of 3D lifters (VideoPose3D, MotionBERT).
H36M17_JOINTS: tuple[str, ...] = (
    "pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee",
    "left_ankle", "spine", "thorax", "neck_nose", "head_top", "left_shoulder",
    "left_elbow", "left_wrist", "right_shoulder", "right_elbow", "right_wrist",
)  # fmt: skip

_SIDES = ("left", "right")
_LIMBS = ("shoulder", "elbow", "wrist", "hand", "hip", "knee", "ankle")
Weights = Mapping[str, float]


def _mean(*names: str) -> dict[str, float]:
    return {name: 1.0 / len(names) for name in names}


def _trunk(head: Weights, shoulders: tuple[str, str], hips: tuple[str, str]) -> dict[str, Weights]:
    """The trunk convention shared by every layout (module docstring)."""
    collar, waist = _mean(*shoulders), _mean(*hips)
    neck = {name: 0.5 * w for name, w in collar.items()}
    for name, w in head.items():
        neck[name] = neck.get(name, 0.0) + 0.5 * w
    torso = {name: 0.5 * w for name, w in {**collar, **waist}.items()}
    return {"head": dict(head), "neck": neck, "collar": collar, "torso": torso, "waist": waist}


def _hand_from_forearm(side: str, wrist: str, elbow: str) -> dict[str, Weights]:
    # Layouts without hands: the hand a third of a forearm beyond the wrist
    # (Kinect's hand joint sits about that far out).
    return {f"{side}_hand": {wrist: 4.0 / 3.0, elbow: -1.0 / 3.0}}


# Kinect v1/v2 and CITI name limbs "<limb>_<side>"; Nuitrack "<side>_<limb>".
_KINECT: dict[str, Weights] = {
    **_trunk({"head": 1.0}, ("shoulder_left", "shoulder_right"), ("hip_left", "hip_right")),
    **{f"{s}_{limb}": {f"{limb}_{s}": 1.0} for s in _SIDES for limb in _LIMBS},
}
_NUITRACK: dict[str, Weights] = {
    **_trunk({"head": 1.0}, ("left_shoulder", "right_shoulder"), ("left_hip", "right_hip")),
    **{f"{s}_{limb}": {f"{s}_{limb}": 1.0} for s in _SIDES for limb in _LIMBS},
}
# MediaPipe: the head between the ears, each hand the mean of its pinky,
# index and thumb landmarks.
_MEDIAPIPE: dict[str, Weights] = {
    **_trunk(_mean("left_ear", "right_ear"), ("left_shoulder", "right_shoulder"),
             ("left_hip", "right_hip")),
    **{f"{s}_{limb}": {f"{s}_{limb}": 1.0} for s in _SIDES for limb in _LIMBS if limb != "hand"},
    **{f"{s}_hand": _mean(f"{s}_pinky", f"{s}_index", f"{s}_thumb") for s in _SIDES},
}  # fmt: skip
_COCO17: dict[str, Weights] = {
    **_trunk(_mean("left_ear", "right_ear"), ("left_shoulder", "right_shoulder"),
             ("left_hip", "right_hip")),
    **{f"{s}_{limb}": {f"{s}_{limb}": 1.0} for s in _SIDES for limb in _LIMBS if limb != "hand"},
    **{k: v for s in _SIDES for k, v in _hand_from_forearm(s, f"{s}_wrist", f"{s}_elbow").items()},
}  # fmt: skip
# Human3.6M: the head centre halfway between its nose/neck and head-top joints.
_H36M17: dict[str, Weights] = {
    **_trunk(_mean("neck_nose", "head_top"), ("left_shoulder", "right_shoulder"),
             ("left_hip", "right_hip")),
    **{f"{s}_{limb}": {f"{s}_{limb}": 1.0} for s in _SIDES for limb in _LIMBS if limb != "hand"},
    **{k: v for s in _SIDES for k, v in _hand_from_forearm(s, f"{s}_wrist", f"{s}_elbow").items()},
}  # fmt: skip


@dataclass(frozen=True)
class Layout:
    """A sensor's joint layout and how :func:`convert` maps it.

    Attributes
    ----------
    name:
        The name :func:`convert` takes.
    joints:
        The source's joint names, in its order.
    mirrored:
        Whether the source's frame is left-handed (a mirror image), so that
        :func:`convert` negates x to make it right-handed.
    up:
        The source's up axis as the sensor documents it (for reading the
        raw data; :func:`prepare` does not need it).
    note:
        Where the layout comes from.
    matrix:
        (19, len(joints)) weights: target joint i is ``matrix[i] @ source``.
    """

    name: str
    joints: tuple[str, ...]
    mirrored: bool
    up: str
    note: str
    matrix: NDArray[np.float64]


def _layout(
    name: str,
    joints: tuple[str, ...],
    mapping: Mapping[str, Weights],
    *,
    mirrored: bool,
    up: str,
    note: str,
) -> Layout:
    matrix = np.zeros((N_JOINTS, len(joints)))
    for target, weights in mapping.items():
        for part, weight in weights.items():
            matrix[JOINT_NAMES.index(target), joints.index(part)] += weight
    return Layout(name, joints, mirrored, up, note, matrix)


#: Every layout :func:`convert` takes, by name.
LAYOUTS: dict[str, Layout] = {
    layout.name: layout
    for layout in (
        _layout("nuitrack", JOINT_NAMES, _NUITRACK, mirrored=False, up="+y",
                note="Nuitrack's 19 joints (OpenNI world frame, mm; right-handed)"),
        _layout("kinect_v1", KINECT_V1_JOINTS, _KINECT, mirrored=False, up="+y",
                note="Kinect v1 skeleton space, 20 joints (m; right-handed)"),
        _layout("kinect_v2", KINECT_V2_JOINTS, _KINECT, mirrored=False, up="+y",
                note="Kinect v2 camera space, 25 joints, as NTU RGB+D and ETRI store it"),
        _layout("ntu", KINECT_V2_JOINTS, _KINECT, mirrored=False, up="+y",
                note="NTU RGB+D: the kinect_v2 layout"),
        _layout("citi", CITI_JOINTS, _KINECT, mirrored=True, up="+z",
                note="CITI-DailyActivities 3D: Kinect v1 less hip_center, stored mirrored"),
        _layout("mediapipe", MEDIAPIPE_JOINTS, _MEDIAPIPE, mirrored=False, up="-y",
                note="MediaPipe Pose world landmarks, 33 (m; x right, y down)"),
        _layout("coco17", COCO17_JOINTS, _COCO17, mirrored=False, up="unknown",
                note="COCO's 17 keypoints lifted to 3D"),
        _layout("h36m17", H36M17_JOINTS, _H36M17, mirrored=False, up="unknown",
                note="Human3.6M's 17 joints in 3D, as lifters output them"),
    )
}  # fmt: skip


def layout_named(layout: Any) -> Layout:
    """The :class:`Layout` of :data:`LAYOUTS` named ``layout``.

    Raises :class:`~adlstate.UnknownLabelError` for any other value, naming
    the valid layouts.

    Example
    -------
    >>> len(layout_named("kinect_v2").joints)
    25
    """
    if not isinstance(layout, str) or layout not in LAYOUTS:
        raise UnknownLabelError(
            f"Unknown skeleton layout {layout!r}; valid layouts are {', '.join(LAYOUTS)}.", layout
        )
    return LAYOUTS[layout]


def convert(joints: Any, *, layout: str, mirrored: bool | None = None) -> NDArray[np.float64]:
    """A sensor's joints in the 19-joint layout, right-handed.

    Parameters
    ----------
    joints:
        Shape (T, K, 3) or (K, 3) with K the layout's joint count, in the
        layout's joint order (:attr:`Layout.joints`), any unit.
    layout:
        One of :data:`LAYOUTS`: ``nuitrack``, ``kinect_v1``, ``kinect_v2``
        (``ntu``), ``citi``, ``mediapipe``, ``coco17``, ``h36m17``.
    mirrored:
        Whether this source is a mirror image (left-handed frame); by
        default the layout's :attr:`Layout.mirrored` (True only for CITI).
        A mirrored source has its x axis negated.

    Returns
    -------
    numpy.ndarray
        (T, 19, 3) or (19, 3), float64, in :data:`JOINT_NAMES` order, same
        axes (x negated when mirrored) and unit as ``joints``.

    Raises
    ------
    UnknownLabelError
        For an unknown layout, naming the valid ones.
    ShapeError, NonFiniteError
        For joints of the wrong shape, or NaN / infinite values.

    Example
    -------
    >>> import numpy as np
    >>> frame = np.zeros((17, 3)); frame[11] = [-0.1, 0.0, 0.0]; frame[12] = [0.1, 0.0, 0.0]
    >>> convert(frame, layout="coco17")[JOINT_NAMES.index("waist")]
    array([0., 0., 0.])
    """
    spec = layout_named(layout)
    if mirrored is not None:
        mirrored = check_bool(mirrored, "mirrored")
    array = as_float_array(joints, "joints", ndim=(2, 3))
    count = len(spec.joints)
    if array.shape[-2:] != (count, 3):
        raise ShapeError(
            f"The 'joints' parameter must have shape (T, {count}, 3) or ({count}, 3) for the "
            f"{spec.name} layout; got {array.shape} instead.",
            array.shape,
        )
    out = np.einsum("ij,...jd->...id", spec.matrix, array)
    if spec.mirrored if mirrored is None else mirrored:
        out[..., 0] *= -1.0
    return np.ascontiguousarray(out)


def from_kinect_v2(joints: Any) -> NDArray[np.float64]:
    """``convert(joints, layout="kinect_v2")``: Kinect v2 / NTU, (T, 25, 3) -> (T, 19, 3)."""
    return convert(joints, layout="kinect_v2")


def from_kinect_v1(joints: Any) -> NDArray[np.float64]:
    """``convert(joints, layout="kinect_v1")``: Kinect v1, (T, 20, 3) -> (T, 19, 3)."""
    return convert(joints, layout="kinect_v1")


def from_citi(joints: Any) -> NDArray[np.float64]:
    """``convert(joints, layout="citi")``: CITI (T, 19, 3), made right-handed.

    CITI stores Kinect v1 without its hip centre (the origin), in a mirrored
    frame: x is negated, so that with z up the subject's right is at -x when
    facing -y, as in any right-handed frame.
    """
    return convert(joints, layout="citi")


def from_mediapipe(joints: Any) -> NDArray[np.float64]:
    """``convert(joints, layout="mediapipe")``: (T, 33, 3) -> (T, 19, 3)."""
    return convert(joints, layout="mediapipe")


def resample(joints: Any, frames: int) -> NDArray[np.float64]:
    """(T, J, 3) -> (frames, J, 3) by linear interpolation in time, T >= 2.

    The first and last frames are kept; the others are evenly spaced
    between them (one frame: the first). Raises :class:`ShapeError` for
    another shape or fewer than 2 frames, :class:`ParameterError` for a
    ``frames`` that is not a positive int. A missing (NaN) position stays
    missing in the frames it touches, for :func:`prepare` to name.
    """
    frames = check_positive_int(frames, "frames")
    joints = as_float_array(joints, "joints", ndim=3, finite=False)
    if joints.shape[-1] != 3:
        raise ShapeError(
            f"The 'joints' parameter must be (T, J, 3); got shape {joints.shape}.", joints.shape
        )
    if joints.shape[0] < 2:
        raise ShapeError(f"Cannot resample a clip of {joints.shape[0]} frame(s).", joints.shape)
    times = np.linspace(0, joints.shape[0] - 1, frames)
    low = np.floor(times).astype(int)
    high = np.minimum(low + 1, joints.shape[0] - 1)
    weight = (times - low)[:, None, None]
    result: NDArray[np.float64] = joints[low] * (1 - weight) + joints[high] * weight
    return result


#: The centring modes of :func:`prepare`.
CENTRINGS = ("frame", "window")

_LEFT_HIP, _RIGHT_HIP = JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")
_LEFT_SHOULDER = JOINT_NAMES.index("left_shoulder")
_RIGHT_SHOULDER = JOINT_NAMES.index("right_shoulder")
# Segments every layout measures directly (no derived joint): upper arms,
# forearms, thighs and shanks.
_SEGMENTS = np.array(
    [
        (JOINT_NAMES.index(f"{s}_{a}"), JOINT_NAMES.index(f"{s}_{b}"))
        for s in _SIDES
        for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"))
    ]
)


def _unit(vectors: NDArray[np.float64]) -> NDArray[np.float64]:
    with np.errstate(invalid="ignore", divide="ignore"):
        result: NDArray[np.float64] = vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
    return result


def body_unit(joints: Any) -> float:
    """One body unit of a window (T, 19, 3): the unit of :func:`prepare`.

    The median over frames of the mean length of nine segments that every
    layout measures: both upper arms, forearms, thighs and shanks, and the
    trunk (mid-hips to mid-shoulders). The median ignores frames where
    tracking failed; 0.0 when no segment has a length.

    Raises
    ------
    ShapeError
        For another shape than (T, 19, 3) with T >= 1.
    NonFiniteError
        For NaN, infinite or huge positions (:func:`adlstate.validation.check_finite`).

    Example
    -------
    >>> import numpy as np
    >>> frame = np.zeros((1, 19, 3)); frame[0, joint_index("left_elbow")] = [0.0, 0.0, 3.0]
    >>> round(body_unit(frame), 4)  # the left upper arm and forearm 3 long, 7 segments 0
    0.6667
    """
    array = as_float_array(joints, "joints", ndim=3)
    if array.shape[1:] != (N_JOINTS, 3) or array.shape[0] < 1:
        raise ShapeError(
            f"The 'joints' parameter of body_unit must be (T, 19, 3) with T >= 1; got "
            f"{array.shape}.",
            array.shape,
        )
    return _body_unit(array)


def _body_unit(joints: NDArray[np.float64]) -> float:
    """:func:`body_unit` of a checked window."""
    segments = joints[:, _SEGMENTS[:, 1]] - joints[:, _SEGMENTS[:, 0]]
    trunk = (joints[:, [_LEFT_SHOULDER, _RIGHT_SHOULDER]] - joints[:, [_LEFT_HIP, _RIGHT_HIP]]).sum(
        axis=1
    ) / 2.0
    lengths = np.concatenate(
        [np.linalg.norm(segments, axis=-1), np.linalg.norm(trunk, axis=-1)[:, None]], axis=1
    )
    return float(np.median(lengths.mean(axis=1)))


def _prepare_window(joints: NDArray[np.float64], centring: str) -> NDArray[np.float64]:
    hips = (joints[:, _LEFT_HIP] + joints[:, _RIGHT_HIP]) / 2.0
    shoulders = (joints[:, _LEFT_SHOULDER] + joints[:, _RIGHT_SHOULDER]) / 2.0
    unit = _body_unit(joints)
    up = _unit(_unit(shoulders - hips).mean(axis=0))
    across = joints[:, _RIGHT_HIP] - joints[:, _LEFT_HIP]
    across = across - (across @ up)[:, None] * up
    mean_across = _unit(across.mean(axis=0))
    if not (unit > 0 and np.isfinite(up).all() and np.isfinite(mean_across).all()):
        collapsed = np.flatnonzero(~(np.linalg.norm(shoulders - hips, axis=1) > 0))
        which = (
            f" Frames {collapsed[:10].tolist()}{' ...' if collapsed.size > 10 else ''} have "
            "their shoulders on their hips (a lost skeleton reported as zeros?); "
            "skeleton.repair replaces such frames from their neighbours."
            if 0 < collapsed.size < joints.shape[0]
            else ""
        )
        raise ShapeError(
            "Cannot prepare a degenerate skeleton (no limb length, the shoulders on the hips, "
            f"or the hips along the trunk).{which}",
            joints.shape,
        )
    if centring == "frame":
        x = _unit(across)
        # a frame whose hips collapse onto the trunk axis keeps the window's heading
        weak = ~(np.linalg.norm(across, axis=1) > 1e-6 * unit)
        x[weak] = mean_across
        origin = hips[:, None, :]
    else:
        x = np.broadcast_to(mean_across, across.shape)
        origin = hips.mean(axis=0)[None, None, :]
    z = np.broadcast_to(up, x.shape)
    rotation = np.stack([x, np.cross(z, x), z], axis=1)  # (T, 3, 3), rows are the axes
    prepared: NDArray[np.float64] = np.einsum("tij,tkj->tki", rotation, joints - origin) / unit
    return prepared


def prepare(joints: Any, *, centring: str = "frame") -> NDArray[np.float64]:
    """A window of converted joints in the body frame, in body units.

    The rule, for a window (T, 19, 3) of right-handed joints (:func:`convert`):

    * **up** (z) is the window's mean trunk direction: the mean over frames
      of the unit vector from the midpoint of the hips to the midpoint of
      the shoulders. It is estimated, not read from the sensor, so any
      rigid motion of the sensor leaves the result unchanged; a bow within
      the window still shows, against the window's mean posture.
    * **across** (x) is the direction from the left hip to the right hip,
      made orthogonal to z; **forward** is y = z x x, the way the body faces
      (seated knees point to +y). Mirrored input would make y point
      backwards: :func:`convert` makes it right-handed first.
    * **centring**: ``"frame"`` centres each frame on its own mid-hips and
      turns each frame to face +y (as CITI's source prepared its clips, and
      as the pretrained encoders were trained), so walking about and turning
      leave no trace; ``"window"`` uses one origin (the window's mean
      mid-hips) and one heading (the mean across direction) for the whole
      window, so translation and turning within the window remain.
    * **scale**: lengths are divided by :func:`body_unit`.

    Parameters
    ----------
    joints:
        (T, 19, 3) with T >= 1, or a batch (N, T, 19, 3).
    centring:
        ``"frame"`` (default) or ``"window"``.

    Returns
    -------
    numpy.ndarray
        Same shape, float64, in body units.

    Raises
    ------
    ShapeError
        For another shape, or a degenerate skeleton (no limb length, the
        shoulders on the hips, the hips along the trunk).
    ParameterError
        For an unknown ``centring``.

    Example
    -------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> window = rng.normal(size=(8, 19, 3))
    >>> turned = window @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]).T
    >>> np.allclose(prepare(window), prepare(3.0 * turned + 5.0))
    True
    """
    if not isinstance(centring, str) or centring not in CENTRINGS:
        raise ParameterError(
            f"The 'centring' parameter of prepare must be one of {', '.join(CENTRINGS)}; got "
            f"{centring!r} instead.",
            centring,
        )
    array = as_float_array(joints, "joints", ndim=(3, 4))
    if array.shape[-2:] != (N_JOINTS, 3) or array.shape[-3] < 1:
        raise ShapeError(
            f"The 'joints' parameter must be (T, 19, 3) or (N, T, 19, 3) with T >= 1; got "
            f"{array.shape}.",
            array.shape,
        )
    if array.ndim == 4:
        if array.shape[0] == 0:
            return array.copy()
        return np.stack([_prepare_window(window, centring) for window in array])
    return _prepare_window(array, centring)


# --- corrupted frames (outlier_frames, repair) ---------------------------------------

#: 1.4826 x the median absolute deviation is the standard deviation of normal data.
_MAD_TO_SD = 1.4826
#: The least change of a bone's length (body units) :func:`outlier_frames` flags.
BONE_FLOOR = 0.25
#: The least turn of the shoulders against the hips (degrees) it flags, beyond the usual.
TWIST_FLOOR = 45.0
#: The least distance (body units) of a joint from its running median it flags.
SPIKE_FLOOR = 1.0


def _robust_spread(deviations: NDArray[np.float64], axis: int = 0) -> NDArray[np.float64]:
    """1.4826 x the median of absolute deviations from a reference, along ``axis``."""
    spread: NDArray[np.float64] = _MAD_TO_SD * np.median(np.abs(deviations), axis=axis)
    return spread


def _twist(joints: NDArray[np.float64]) -> NDArray[np.float64]:
    """(T,) degrees: the shoulder line's heading against the hip line's, about each
    frame's trunk axis (mid-hips to mid-shoulders); NaN where either line or the
    trunk has no length."""
    hips = joints[:, _RIGHT_HIP] - joints[:, _LEFT_HIP]
    shoulders = joints[:, _RIGHT_SHOULDER] - joints[:, _LEFT_SHOULDER]
    up = _unit(
        (joints[:, _LEFT_SHOULDER] + joints[:, _RIGHT_SHOULDER])
        - (joints[:, _LEFT_HIP] + joints[:, _RIGHT_HIP])
    )
    hips = hips - np.sum(hips * up, axis=1, keepdims=True) * up
    shoulders = shoulders - np.sum(shoulders * up, axis=1, keepdims=True) * up
    sine = np.sum(np.cross(hips, shoulders) * up, axis=1)
    cosine = np.sum(hips * shoulders, axis=1)
    with np.errstate(invalid="ignore"):
        twist: NDArray[np.float64] = np.degrees(np.arctan2(sine, cosine))
    return twist


def _outliers(joints: NDArray[np.float64], spread: float, span: int) -> NDArray[np.bool_]:
    """:func:`outlier_frames` of one checked window (T, 19, 3), T >= 3."""
    unit = _body_unit(joints)
    if not unit > 0:  # no limb length: nothing to measure against
        return np.zeros(joints.shape[0], dtype=bool)
    bones = np.array(BONES)
    lengths = np.linalg.norm(joints[:, bones[:, 0]] - joints[:, bones[:, 1]], axis=2) / unit
    stretch = np.abs(lengths - np.median(lengths, axis=0))
    bad: NDArray[np.bool_] = (
        stretch > np.maximum(spread * _robust_spread(stretch), BONE_FLOOR)
    ).any(axis=1)
    twist = _twist(joints)
    known = np.isfinite(twist)
    if known.sum() >= 3:
        # circular difference from the window's median twist, in [0, 180]
        turned = np.abs((twist - np.median(twist[known]) + 180.0) % 360.0 - 180.0)
        limit = max(spread * float(_robust_spread(turned[known])), TWIST_FLOOR)
        bad |= known & (turned > limit)
    trend = median_filter(joints, size=(span, 1, 1), mode="nearest")
    off = np.linalg.norm(joints - trend, axis=2) / unit  # (T, 19)
    bad |= (off > np.maximum(spread * _robust_spread(off), SPIKE_FLOOR)).any(axis=1)
    return bad


def _interpolated(joints: NDArray[np.float64], bad: NDArray[np.bool_]) -> NDArray[np.float64]:
    """``joints`` (T, 19, 3) with its ``bad`` frames linearly interpolated between
    the nearest good frames in time, held at the nearest good frame at the ends."""
    good = np.flatnonzero(~bad)
    if not bad.any() or good.size == 0:
        return joints.copy()
    frames = np.arange(joints.shape[0])
    # the first good frame at or after each frame, and the last good one before it
    # (the same frame past either end of the good frames)
    following = np.searchsorted(good, frames)
    high = good[np.minimum(following, good.size - 1)]
    low = good[np.maximum(following - 1, 0)]
    weight = np.clip((frames - low) / np.maximum(high - low, 1), 0.0, 1.0)[:, None, None]
    repaired: NDArray[np.float64] = joints[low] * (1.0 - weight) + joints[high] * weight
    repaired[~bad] = joints[~bad]
    return repaired


def _fill_missing(window: NDArray[np.float64], index: int | None) -> None:
    """Fill, in place, each joint of ``window`` (T, 19, 3) missing in some frames (a
    NaN or infinite coordinate) by linear interpolation in time between the frames
    that have it, held at the ends; a joint missing in every frame is refused."""
    present = np.logical_and.reduce(np.isfinite(window), axis=2)  # (T, 19)
    frames = np.arange(window.shape[0])
    for joint in np.flatnonzero(~present.all(axis=0)):
        known = np.flatnonzero(present[:, joint])
        if known.size == 0:
            where = "" if index is None else f" of window {index}"
            raise NonFiniteError(
                f"Joint {JOINT_NAMES[joint]!r}{where} is missing (NaN or infinite) in every "
                "frame: there is nothing to fill it from.",
                JOINT_NAMES[joint],
            )
        for axis in range(3):
            window[:, joint, axis] = np.interp(frames, known, window[known, joint, axis])


def _checked_window(
    joints: Any, spread: Any, span: Any, where: str
) -> tuple[NDArray[np.float64], float, int]:
    # a missing joint (NaN or infinite) is filled below, not refused
    array = as_float_array(joints, "joints", ndim=(3, 4), finite=False)
    if array.shape[-2:] != (N_JOINTS, 3):
        raise ShapeError(
            f"The 'joints' parameter of {where} must be (T, 19, 3) or (N, T, 19, 3); got "
            f"{array.shape}.",
            array.shape,
        )
    if not np.isfinite(array).all():
        batch = array.copy() if array.ndim == 4 else array[None].copy()
        for index, window in enumerate(batch):
            _fill_missing(window, index if array.ndim == 4 else None)
        array = batch if array.ndim == 4 else batch[0]
    # finite now, but a value beyond what prepare takes is refused as prepare refuses it
    check_finite(array, "joints")
    threshold = check_finite_number(spread, "spread")
    if not threshold > 0:
        raise ParameterError(
            f"The 'spread' parameter of {where} must be positive; got {spread!r} instead.", spread
        )
    frames = check_positive_int(span, "span", minimum=3)
    if frames % 2 == 0:
        raise ParameterError(
            f"The 'span' parameter of {where} must be odd (a window centred on its frame); got "
            f"{span!r} instead.",
            span,
        )
    length = array.shape[-3]
    # From every frame a running median of 2T - 1 frames reaches across the
    # whole window; a longer one only adds copies of the end frames, and its
    # buffer once took a MemoryError. Windows under 3 frames are not judged.
    if length >= 3 and frames > 2 * length - 1:
        raise ParameterError(
            f"The 'span' parameter of {where} must be at most 2T - 1 = {2 * length - 1} for "
            f"windows of T = {length} frames; got {span!r} instead.",
            span,
        )
    return array, threshold, frames


def outlier_frames(joints: Any, *, spread: float = 5.0, span: int = 5) -> NDArray[np.bool_]:
    """Which frames of a window are implausible: tracking glitches, judged from the
    window's own robust statistics.

    A frame is an outlier when any of three tests fails. Each compares the
    frame with a robust reference of the same window, and its threshold is
    ``spread`` robust spreads (1.4826 x the median absolute deviation from
    the reference over the window: one standard deviation for normal data),
    but never less than a floor, so that a window with almost no variation
    (a still person, or a source that fixes the limbs' lengths, as CITI's
    does) does not have its ordinary noise flagged:

    * **bone length**: a bone of :data:`BONES` longer or shorter than its
      median length over the window by more than the threshold, at least
      :data:`BONE_FLOOR` (0.25) body units (a quarter of a mean limb
      segment, about 9 cm on an adult: bones are rigid; a collapsed or
      misplaced joint stretches its bones);
    * **twist**: the shoulder line turned against the hip line, about the
      trunk, by more than the threshold away from the window's median
      turn, at least :data:`TWIST_FLOOR` (45) degrees (about the axial
      rotation a trunk allows; swapped left and right shoulders turn it by
      180 degrees);
    * **spike**: a joint farther from its running median over ``span``
      frames than the threshold (each joint against its own spread), at
      least :data:`SPIKE_FLOOR` (1.0) body units: a whole segment away
      from where the frames around it put the joint. A running median
      follows any motion that is monotone over the span, and removes
      bursts of up to ``span // 2`` frames; longer runs of bad frames are
      found only by the two tests above. Most spikes stretch a bone and
      fail the first test already; this one adds a leaf joint (head, hand,
      ankle) thrown round its bone. Its floor is high because a fast real
      motion that turns back within the span (a wave, a clap) is off its
      running median too: at 0.5 body units it cost 3 of 120 clean CITI
      clips their activity (``benchmarks/bench_citi_outliers.py``).

    The tests hold when fewer than half of the window's frames are bad
    (the medians are then those of good frames); a window mostly made of
    glitches cannot be told from its own statistics.

    Parameters
    ----------
    joints:
        (T, 19, 3) converted joints (:func:`convert`), any axes and unit (the
        tests are in body units, :func:`body_unit`), or a batch (N, T, 19, 3).
    spread:
        The threshold in robust spreads, > 0 (5: beyond what normal noise
        gives once in a million).
    span:
        The running median's length in frames, odd, >= 3 (5 at 30 Hz is a
        sixth of a second), and at most 2T - 1 for windows of T >= 3 frames
        (from every frame it then reaches across the whole window).

    Returns
    -------
    numpy.ndarray
        Booleans (T,), or (N, T) for a batch: True for an outlier frame.
        Windows of fewer than 3 frames have no statistics to judge by: all
        False.

    Raises
    ------
    ShapeError
        For another shape.
    NonFiniteError
        For a joint missing (NaN or infinite) in every frame of a window. A
        joint missing in some frames (an untracked joint, as MediaPipe's or
        a Kinect's) is first filled from the frames that have it, by
        linear interpolation in time, held at the ends; the tests then
        judge the filled window. Also, as :func:`prepare`, for a position
        beyond :data:`adlstate.validation.VALUE_MAX` in magnitude.
    ParameterError
        For a ``spread`` that is not positive, or a ``span`` that is not an
        odd int >= 3 (and <= 2T - 1 for windows of T >= 3 frames).

    Example
    -------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> window = np.broadcast_to(rng.normal(size=(19, 3)), (20, 19, 3)).copy()
    >>> window += rng.normal(scale=0.01, size=window.shape)
    >>> window[7, joint_index("left_hand")] += 10.0  # a spike
    >>> np.flatnonzero(outlier_frames(window))
    array([7])
    """
    array, threshold, frames = _checked_window(joints, spread, span, "outlier_frames")
    windows = array if array.ndim == 4 else array[None]
    flags = np.zeros(windows.shape[:2], dtype=bool)
    if windows.shape[1] >= 3:
        for i, window in enumerate(windows):
            flags[i] = _outliers(window, threshold, frames)
    return flags if array.ndim == 4 else flags[0]


def repair(joints: Any, *, spread: float = 5.0, span: int = 5) -> NDArray[np.float64]:
    """A window with its :func:`outlier_frames` replaced from the nearest good frames.

    Each outlier frame becomes the linear interpolation in time, joint by
    joint, between the nearest good frames before and after it; before the
    first good frame and after the last, the nearest good frame is held.
    Good frames are left exactly as they were, but for their missing joints
    (NaN or infinite), which are filled first, joint by joint, from the
    frames that have them (see :func:`outlier_frames`). A window with no
    good frame (nothing to interpolate from) or fewer than 3 frames is
    returned so filled, as it is otherwise; ``outlier_frames(joints).all()``
    tells the first case.

    Parameters
    ----------
    joints, spread, span:
        As :func:`outlier_frames`.

    Returns
    -------
    numpy.ndarray
        Same shape as ``joints``, float64, in its axes and unit.

    Raises
    ------
    ShapeError, NonFiniteError, ParameterError
        As :func:`outlier_frames`.

    Example
    -------
    >>> import numpy as np
    >>> t = np.linspace(0.0, 1.0, 9)[:, None, None]
    >>> window = np.broadcast_to(np.random.default_rng(1).normal(size=(19, 3)), (9, 19, 3)) + t
    >>> broken = window.copy(); broken[4, joint_index("head")] += 5.0  # a spike
    >>> np.allclose(repair(broken), window)
    True
    """
    array, threshold, frames = _checked_window(joints, spread, span, "repair")
    windows = array if array.ndim == 4 else array[None]
    repaired = windows.copy()
    if windows.shape[1] >= 3:
        for i, window in enumerate(windows):
            repaired[i] = _interpolated(window, _outliers(window, threshold, frames))
    return repaired if array.ndim == 4 else repaired[0]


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
    self_loops = check_bool(self_loops, "self_loops")
    normalized = check_bool(normalized, "normalized")
    matrix = np.zeros((N_JOINTS, N_JOINTS))
    for a, b in BONES:
        matrix[a, b] = matrix[b, a] = 1.0
    if self_loops:
        matrix += np.eye(N_JOINTS)
    if normalized:
        inv_sqrt_degree = 1.0 / np.sqrt(matrix.sum(axis=1))
        matrix = inv_sqrt_degree[:, None] * matrix * inv_sqrt_degree[None, :]
    return matrix
