"""Sampling: rolling windows of a stream, with RGB-D (:class:`MultimodalSampler`) or not.

:class:`MultimodalSampler` is the paper's Multimodal Sampling Module.
Every ``stride``-th frame (6: 5 samples a second at 30 FPS) is kept; once
``frames`` (16) are kept, every ``hop`` further kept frames emit a
:class:`Window`: the last 16 frames of video resized to 3 x S x S (S = 256),
their 16 x 19 x 3 joints, and the newest RGB image at 3 x 480 x 480.

:class:`PoseSampler` is for the pose-only model: skeletons with timestamps
in, windows of a fixed duration out, resampled evenly in time.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import skeleton
from adlstate.errors import ParameterError, ShapeError
from adlstate.validation import (
    as_float_array,
    check_finite_number,
    check_positive_int,
    check_positive_number,
)

__all__ = [
    "MultimodalSampler",
    "PoseSampler",
    "PoseWindow",
    "Window",
    "resample_in_time",
    "resize",
]


def resize(image: NDArray[Any], size: int) -> NDArray[Any]:
    """Nearest-neighbour resize of an (H, W, C) image to (size, size, C), same dtype."""
    rows = (np.arange(size) * image.shape[0] / size).astype(int)
    cols = (np.arange(size) * image.shape[1] / size).astype(int)
    return image[rows][:, cols]


@dataclass(frozen=True)
class Window:
    """One sample for the ADL classifier module.

    ``video`` (3, frames, S, S) float32 in [0, 1]; ``joints`` (frames, 19, 3)
    float64 as given by the tracker; ``image`` (3, I, I) float32 in [0, 1];
    ``depth`` (frames, S, S) float32 when depth was pushed, else None;
    ``frame`` the index of the newest input frame.
    """

    video: NDArray[np.float32]
    joints: NDArray[np.float64]
    image: NDArray[np.float32]
    depth: NDArray[np.float32] | None
    frame: int


class MultimodalSampler:
    """Streaming sampler; :meth:`push` each input frame, it returns windows when due."""

    def __init__(
        self,
        *,
        stride: int = 6,
        frames: int = 16,
        video_size: int = 256,
        image_size: int = 480,
        hop: int = 4,
    ) -> None:
        self.stride = check_positive_int(stride, "stride")
        self.frames = check_positive_int(frames, "frames", minimum=2)
        self.video_size = check_positive_int(video_size, "video_size")
        self.image_size = check_positive_int(image_size, "image_size")
        self.hop = check_positive_int(hop, "hop")
        self._video: deque[NDArray[np.uint8]] = deque(maxlen=self.frames)
        self._depth: deque[NDArray[np.float32]] = deque(maxlen=self.frames)
        self._joints: deque[NDArray[np.float64]] = deque(maxlen=self.frames)
        self._seen = 0
        self._kept = 0

    def push(
        self,
        rgb: NDArray[np.uint8],
        joints: NDArray[np.float64],
        depth: NDArray[np.float32] | None = None,
    ) -> Window | None:
        """Take one frame: RGB (H, W, 3) uint8, joints (19, 3), optional depth (H, W)."""
        index = self._seen
        self._seen += 1
        if index % self.stride:
            return None
        image = np.asarray(rgb)
        if image.ndim != 3 or image.shape[2] != 3:
            raise ShapeError(f"The 'rgb' frame must be (H, W, 3); got {image.shape}.", image.shape)
        points = as_float_array(joints, "joints", ndim=2)
        if points.shape != (skeleton.N_JOINTS, 3):
            raise ShapeError(f"The 'joints' must be (19, 3); got {points.shape}.", points.shape)
        self._video.append(resize(image.astype(np.uint8), self.video_size))
        self._joints.append(points)
        if depth is not None:
            self._depth.append(
                resize(np.asarray(depth, np.float32)[..., None], self.video_size)[..., 0]
            )
        self._kept += 1
        if len(self._video) < self.frames or (self._kept - self.frames) % self.hop:
            return None
        video = np.stack(self._video).astype(np.float32).transpose(3, 0, 1, 2) / 255.0
        newest = resize(image.astype(np.uint8), self.image_size).astype(np.float32) / 255.0
        return Window(
            video=video,
            joints=np.stack(self._joints),
            image=newest.transpose(2, 0, 1),
            depth=np.stack(self._depth) if len(self._depth) == self.frames else None,
            frame=index,
        )


@dataclass(frozen=True)
class PoseWindow:
    """A window of a pose-only stream.

    ``joints`` (frames, K, 3) float64 in the sensor's layout, resampled to
    ``frames`` instants evenly spaced from ``start`` to ``end`` (so dropped
    or unevenly timed frames do not bend time); ``count`` the frames that
    arrived in the window.
    """

    joints: NDArray[np.float64]
    start: float
    end: float
    count: int


def resample_in_time(
    joints: NDArray[np.float64], timestamps: NDArray[np.float64], frames: int
) -> NDArray[np.float64]:
    """(n, K, 3) joints at increasing ``timestamps`` -> (frames, K, 3) at evenly spaced times."""
    times = np.linspace(timestamps[0], timestamps[-1], frames)
    after = np.clip(np.searchsorted(timestamps, times, side="right"), 1, len(timestamps) - 1)
    before = after - 1
    span = timestamps[after] - timestamps[before]
    weight = np.clip((times - timestamps[before]) / span, 0.0, 1.0)[:, None, None]
    result: NDArray[np.float64] = joints[before] * (1 - weight) + joints[after] * weight
    return result


class PoseSampler:
    """Rolling windows of a skeleton stream, no RGB needed.

    :meth:`push` each frame's joints with its timestamp (seconds, strictly
    increasing); once the frames span ``window`` seconds, every ``hop``
    seconds it returns a :class:`PoseWindow` of the last ``window`` seconds.

    Parameters
    ----------
    window, hop:
        Seconds, > 0: the window's span and the time between windows.
    frames:
        Instants each window is resampled to (>= 4).
    """

    def __init__(self, *, window: float = 3.0, hop: float = 1.0, frames: int = 16) -> None:
        self.window = check_positive_number(window, "window", unit=" seconds")
        self.hop = check_positive_number(hop, "hop", unit=" seconds")
        self.frames = check_positive_int(frames, "frames", minimum=4)
        self._times: deque[float] = deque()
        self._joints: deque[NDArray[np.float64]] = deque()
        self._first: float | None = None
        self._last_window: float | None = None

    def push(self, joints: Any, timestamp: float) -> PoseWindow | None:
        """Take one frame: joints (K, 3) of the sensor's layout, timestamp in seconds."""
        points = as_float_array(joints, "joints", ndim=2)
        if points.shape[1] != 3 or (self._joints and points.shape != self._joints[0].shape):
            expected = self._joints[0].shape if self._joints else "(K, 3)"
            raise ShapeError(
                f"The 'joints' of a frame must be {expected}; got {points.shape}.", points.shape
            )
        now = check_finite_number(timestamp, "timestamp")
        if self._times and not now > self._times[-1]:
            raise ParameterError(
                f"Timestamps must increase; got {now!r} after {self._times[-1]!r}.", timestamp
            )
        if self._first is None:
            self._first = now
        self._times.append(now)
        self._joints.append(points)
        while self._times[0] < now - self.window:
            self._times.popleft()
            self._joints.popleft()
        due = self._last_window is None or now - self._last_window >= self.hop
        if now - self._first < self.window or not due or len(self._times) < 2:
            return None
        self._last_window = now
        times = np.fromiter(self._times, dtype=np.float64)
        return PoseWindow(
            joints=resample_in_time(np.stack(self._joints), times, self.frames),
            start=float(times[0]),
            end=now,
            count=len(times),
        )
