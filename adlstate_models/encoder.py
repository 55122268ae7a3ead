"""POVNet+ as an :class:`adlstate.Encoder`: windows in, embeddings out."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from adlstate import motion_embedding
from adlstate.errors import ShapeError
from adlstate_models.detect import Detection, Detector, centroids
from adlstate_models.normalize import normalize_skeleton
from adlstate_models.povnet import POVNet
from adlstate_models.sampler import Window

__all__ = ["POVNetEncoder"]


class POVNetEncoder:
    """Runs a POVNet+ model in eval mode on single windows.

    With ``channels_last`` (default) the video backbone is put in the
    channels_last_3d memory format (in place) and so is each clip; the
    embedding is the same up to float rounding.

    ``embedding_dim`` is the model config's ``output_dim``. Joints are
    normalised here (:func:`~adlstate_models.normalize.normalize_skeleton`);
    M_u, when the config hands it to the core, is the core's
    :func:`adlstate.motion_embedding` of the raw joints.
    """

    def __init__(
        self, model: POVNet, *, detector: Detector | None = None, channels_last: bool = True
    ) -> None:
        self.model = model.eval()
        self.config = model.config
        self.detector = detector
        self.embedding_dim = self.config.output_dim
        # channels_last_3d ran the video backbone about twice as fast on x86
        # CPUs (benchmarks/bench_models.py); it changes the model in place.
        self.channels_last = channels_last and model.video is not None
        if self.channels_last:
            assert model.video is not None
            # Module.to takes memory_format; torch's stubs do not say so
            model.video.to(memory_format=torch.channels_last_3d)  # type: ignore[call-overload]

    def inputs(
        self,
        joints: NDArray[np.float64],
        *,
        video: NDArray[np.float32] | None = None,
        image: NDArray[np.uint8] | None = None,
        detections: Sequence[Detection] | None = None,
    ) -> dict[str, torch.Tensor]:
        """The model's input tensors (batch of one) for one window."""
        points = np.asarray(joints, dtype=np.float64)
        if points.shape != (self.config.frames, self.config.joints, 3):
            raise ShapeError(
                f"The 'joints' must be ({self.config.frames}, {self.config.joints}, 3); got "
                f"{points.shape}.",
                points.shape,
            )
        tensors = {"joints": torch.tensor(normalize_skeleton(points)[None], dtype=torch.float32)}
        if self.config.video:
            if video is None:
                raise ShapeError("This model needs the window's video (3, frames, S, S).", None)
            clip = torch.as_tensor(np.asarray(video, np.float32)[None])
            if self.channels_last:
                clip = clip.to(memory_format=torch.channels_last_3d)
            tensors["video"] = clip
        if self.config.use_objects:
            if detections is None and self.detector is not None and image is not None:
                detections = self.detector.detect(image)
            tensors["objects"] = torch.as_tensor(centroids(detections or ())[None])
        if self.config.include_motion:
            tensors["motion"] = torch.tensor(motion_embedding(points)[None], dtype=torch.float32)
        return tensors

    def encode(self, joints: NDArray[np.float64], **inputs: Any) -> NDArray[np.float32]:
        """The (embedding_dim,) embedding of one window (see :meth:`inputs`)."""
        with torch.no_grad():
            embedding = self.model.embed(self.inputs(joints, **inputs))
        return embedding[0].numpy().astype(np.float32)

    def encode_window(self, window: Window, **inputs: Any) -> NDArray[np.float32]:
        """:meth:`encode` of a sampler :class:`~adlstate_models.sampler.Window`."""
        image = (window.image.transpose(1, 2, 0) * 255).astype(np.uint8)
        return self.encode(window.joints, video=window.video, image=image, **inputs)
