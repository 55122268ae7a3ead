"""Object detections for the object backbone: a protocol, and adapters.

POVNet+ uses the centroids of 38 COCO household objects in the scene
image. Anything with :class:`Detector`'s shape can provide them; detections
computed elsewhere go straight in through :func:`centroids`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import ParameterError
from adlstate.validation import check_in_range, check_path, check_sequence

__all__ = ["HOUSEHOLD_OBJECTS", "Detection", "Detector", "UltralyticsDetector", "centroids"]

#: The 38 COCO classes POVNet+ keeps: objects of daily living.
HOUSEHOLD_OBJECTS: tuple[str, ...] = (
    "chair", "couch", "bed", "dining table", "toilet", "tv", "laptop", "mouse", "remote",
    "keyboard", "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "book",
    "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush", "bottle",
    "wine glass", "cup", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich",
    "orange", "potted plant", "backpack", "umbrella", "handbag",
)  # fmt: skip

#: (class name, u, v): a box centroid in image coordinates scaled to [0, 1].
Detection = tuple[str, float, float]


@runtime_checkable
class Detector(Protocol):
    """Finds household objects in an RGB image (H, W, 3) uint8."""

    def detect(self, image: NDArray[np.uint8]) -> Sequence[Detection]:
        """The detections in ``image``."""
        ...


def centroids(detections: Iterable[Detection]) -> NDArray[np.float32]:
    """(38, 2) centroids, one per class of :data:`HOUSEHOLD_OBJECTS`, NaN if absent.

    Several instances of a class are averaged; classes outside the 38 are
    ignored.

    Raises :class:`~adlstate.ParameterError` for ``detections`` that are
    not a sequence of (name, u, v) triples (a str, or one triple not in a
    list, included), a name that is not a str, a u or v that is not a real
    number, or a centroid outside [0, 1]^2 (NaN included), naming the
    detection.
    """
    rows = check_sequence(detections, "detections")
    sums = np.zeros((len(HOUSEHOLD_OBJECTS), 2))
    counts = np.zeros(len(HOUSEHOLD_OBJECTS))
    for row, detection in enumerate(rows):
        name, u, v = _checked_detection(detection, row)
        if name in HOUSEHOLD_OBJECTS:
            index = HOUSEHOLD_OBJECTS.index(name)
            sums[index] += (u, v)
            counts[index] += 1
    with np.errstate(invalid="ignore"):
        out = sums / counts[:, None]
    out[counts == 0] = np.nan
    return out.astype(np.float32)


def _checked_detection(detection: Any, index: int) -> tuple[str, float, float]:
    """``detection``, the ``index``-th, as (name, u, v), or a :class:`ParameterError`."""
    if not isinstance(detection, (tuple, list)) or len(detection) != 3:
        raise ParameterError(
            f"The 'detections[{index}]' must be a (name, u, v) triple (the 'detections' a "
            f"sequence of them); got {type(detection).__name__} {detection!r}.",
            detection,
        )
    name, u, v = detection
    if not isinstance(name, str):
        raise ParameterError(
            f"The 'detections[{index}]' class name must be a str; got {type(name).__name__} "
            f"{name!r}.",
            name,
        )
    for coordinate in (u, v):
        # a bool would be taken as 0 or 1, a str compared with floats
        if isinstance(coordinate, (bool, np.bool_)) or not isinstance(
            coordinate, (int, float, np.integer, np.floating)
        ):
            raise ParameterError(
                f"Detection {name!r} (detections[{index}]) has a centroid coordinate that is "
                f"not a real number: {type(coordinate).__name__} {coordinate!r}.",
                coordinate,
            )
    if not (0.0 <= u <= 1.0 and 0.0 <= v <= 1.0):  # NaN fails too
        raise ParameterError(f"Detection {name!r} has centroid ({u}, {v}) outside [0, 1]^2.", name)
    return name, float(u), float(v)


class UltralyticsDetector:
    """A :class:`Detector` over an ultralytics YOLO model (optional dependency).

    Parameters
    ----------
    model:
        An ``ultralytics.YOLO`` object, or the path of its weights or of an
        exported model folder, which must already be on disk: YOLO would
        download weights it does not find, and nothing is downloaded here.
    confidence:
        The least confidence of a detection kept, in [0, 1].

    Both are checked before ultralytics is imported.

    Raises
    ------
    ParameterError
        For a path that is not on disk or a confidence outside [0, 1].
    NonFiniteError
        For a NaN or infinite confidence.
    ImportError
        Without ultralytics.
    """

    def __init__(self, model: Any, *, confidence: float = 0.25) -> None:
        if isinstance(model, (str, os.PathLike)):
            model = check_path(model, "model")
            if not os.path.exists(model):
                raise ParameterError(
                    f"The YOLO model {model!r} is not on disk; nothing is downloaded here.",
                    model,
                )
        confidence = check_in_range(confidence, "confidence", 0.0, 1.0, where="UltralyticsDetector")
        try:
            from ultralytics import YOLO
        except ImportError as exc:
            raise ImportError(
                "UltralyticsDetector needs the 'ultralytics' package; pass precomputed detections "
                "to adlstate_models.detect.centroids instead."
            ) from exc
        self.model = YOLO(model) if isinstance(model, str) else model
        self.confidence = confidence

    def detect(self, image: NDArray[np.uint8]) -> list[Detection]:
        """Centroids of the household objects YOLO finds in ``image``."""
        height, width = image.shape[:2]
        result = self.model(image, conf=self.confidence, verbose=False)[0]
        names = result.names
        found = []
        for box, cls in zip(result.boxes.xyxy.tolist(), result.boxes.cls.tolist(), strict=True):
            x0, y0, x1, y1 = box
            found.append((names[int(cls)], (x0 + x1) / 2 / width, (y0 + y1) / 2 / height))
        return found
