"""POVNet+ as an :class:`adlstate.Encoder`: windows and whole clips in, embeddings out."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from adlstate import motion_embedding, skeleton
from adlstate.errors import ParameterError, ShapeError
from adlstate.nonconformity import ClassifierHead
from adlstate.validation import as_float_array, check_finite
from adlstate_models.config import POVNetConfig
from adlstate_models.detect import Detection, Detector, centroids
from adlstate_models.ensemble import Ensemble
from adlstate_models.povnet import POVNet
from adlstate_models.sampler import Window
from adlstate_models.x3d import X3D

__all__ = ["MIN_CLIP_FRAMES", "POVNetEncoder"]

#: The shortest clip :meth:`POVNetEncoder.encode_clip` takes.
MIN_CLIP_FRAMES = 4


class POVNetEncoder:
    """Runs a POVNet+ model (or an :class:`~adlstate_models.ensemble.Ensemble`) in eval mode.

    With ``channels_last`` (default) the video backbone is put in the
    channels_last_3d memory format (in place) and so is each clip; the
    embedding is the same up to float rounding.

    ``embedding_dim`` is the model config's ``output_dim``; ``labels`` the
    names of the classifier head's classes, when known (pretrained models
    have them). Joints are prepared here, as the model was trained
    (:func:`adlstate.skeleton.prepare` with the config's ``centring``), and
    the motion vector M_u is that of the prepared joints, in body units.
    """

    def __init__(
        self,
        model: POVNet | Ensemble,
        *,
        detector: Detector | None = None,
        channels_last: bool = True,
        labels: Sequence[str] | None = None,
    ) -> None:
        if not isinstance(model, (POVNet, Ensemble)):
            raise ParameterError(
                f"The 'model' parameter must be a POVNet or an Ensemble; got "
                f"{type(model).__name__}.",
                model,
            )
        self.model = model.eval()
        self.config: POVNetConfig = model.config
        self.detector = detector
        self.labels = None if labels is None else tuple(labels)
        self.embedding_dim = self.config.output_dim
        # channels_last_3d ran the video backbone about twice as fast on x86
        # CPUs (benchmarks/bench_models.py); it changes the model in place.
        backbones = [module for module in model.modules() if isinstance(module, X3D)]
        self.channels_last = channels_last and bool(backbones)
        for backbone in backbones if self.channels_last else ():
            # Module.to takes memory_format; torch's stubs do not say so
            backbone.to(memory_format=torch.channels_last_3d)  # type: ignore[call-overload]

    def prepare(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """One window (frames, 19, 3) of converted joints, prepared for this model."""
        points = as_float_array(joints, "joints", ndim=3, finite=False)  # prepare names NaN
        if points.shape != (self.config.frames, self.config.joints, 3):
            raise ShapeError(
                f"The 'joints' must be ({self.config.frames}, {self.config.joints}, 3); got "
                f"{points.shape}.",
                points.shape,
            )
        return skeleton.prepare(points, centring=self.config.centring)

    def inputs(
        self,
        joints: NDArray[np.float64],
        *,
        video: NDArray[np.float32] | None = None,
        image: NDArray[np.uint8] | None = None,
        detections: Sequence[Detection] | None = None,
    ) -> dict[str, torch.Tensor]:
        """The model's input tensors (batch of one) for one window of converted joints.

        ``video`` (the full model's): (3, frames, video_size, video_size)
        floats in [0, 1], numpy or torch; ``detections`` (name, u, v)
        triples, or found by the encoder's detector in ``image``.

        Raises :class:`~adlstate.ShapeError` for joints or a video of another
        shape, a video of other than floats, or a missing video;
        :class:`~adlstate.NonFiniteError` for NaN, infinity or values beyond
        :data:`adlstate.validation.VALUE_MAX` in the video;
        :class:`~adlstate.ParameterError` for detections that are not
        (str, u, v) triples in [0, 1]^2.
        """
        prepared = self.prepare(joints)
        return self._tensors(prepared, video=video, image=image, detections=detections)

    def _tensors(
        self,
        prepared: NDArray[np.float64],
        *,
        video: NDArray[np.float32] | None = None,
        image: NDArray[np.uint8] | None = None,
        detections: Sequence[Detection] | None = None,
    ) -> dict[str, torch.Tensor]:
        tensors = {"joints": torch.from_numpy(prepared[None].astype(np.float32))}
        if self.config.video:
            if video is None:
                raise ShapeError("This model needs the window's video (3, frames, S, S).", None)
            clip = torch.from_numpy(_checked_video(video, self.config)[None])
            if self.channels_last:
                clip = clip.to(memory_format=torch.channels_last_3d)
            tensors["video"] = clip
        if self.config.use_objects:
            if detections is None and self.detector is not None and image is not None:
                detections = self.detector.detect(image)
            # `detections or ()` would ask an empty numpy array for a truth value
            found = () if detections is None else detections
            tensors["objects"] = torch.as_tensor(centroids(found)[None])
        if self.config.include_motion:
            motion = motion_embedding(prepared)
            tensors["motion"] = torch.from_numpy(motion[None].astype(np.float32))
        return tensors

    def encode(self, joints: NDArray[np.float64], **inputs: Any) -> NDArray[np.float32]:
        """The (embedding_dim,) embedding of one window of converted joints (see :meth:`inputs`)."""
        with torch.inference_mode():
            embedding = self.model.embed(self.inputs(joints, **inputs))
        return embedding[0].numpy().astype(np.float32)

    def logits(self, embeddings: NDArray[np.float64]) -> NDArray[np.float64]:
        """The classifier head's logits (N, classes) of embeddings (N, output_dim)
        that this encoder made (:meth:`encode`); the motion part of e_o, where the
        config includes it, is not the head's input and is dropped.

        Raises :class:`~adlstate.ShapeError` for embeddings of another shape or
        that are not real numbers, :class:`~adlstate.NonFiniteError` for NaN,
        infinity or values beyond :data:`adlstate.validation.VALUE_MAX`, which
        no encoder makes (the head would give NaN logits)."""
        checked = as_float_array(embeddings, "embeddings", ndim=2)
        if checked.shape[1] != self.embedding_dim:
            raise ShapeError(
                f"The 'embeddings' must be (N, {self.embedding_dim}); got {checked.shape}.",
                checked.shape,
            )
        values = checked.astype(np.float32)
        features = values[:, self.config.joints :] if self.config.include_motion else values
        with torch.inference_mode():
            logits = self.model.forward_head(torch.from_numpy(np.ascontiguousarray(features)))
        return logits.double().numpy()

    def head_rule(
        self,
        kind: str = "max_logit",
        *,
        temperature: float = 1.0,
        labels: Sequence[str] | None = None,
    ) -> ClassifierHead:
        """The head as a decision rule for ``Tracker(rule=...)``
        (:class:`adlstate.nonconformity.ClassifierHead`: ``"max_logit"`` or
        ``"energy"``), its classes named by ``labels`` or the encoder's own.

        Raises :class:`~adlstate.ParameterError` when neither names them, or
        for a count that is not the head's.
        """
        names = tuple(labels) if labels is not None else self.labels
        if names is None or len(names) != self.config.classes:
            raise ParameterError(
                f"The head has {self.config.classes} classes; name them with labels= "
                f"(got {names!r}).",
                names,
            )
        return ClassifierHead(self.logits, names, kind, temperature)

    def motion(self, joints: NDArray[np.float64]) -> NDArray[np.float64]:
        """M_u (19,) of one window of converted joints, prepared as for :meth:`encode`."""
        return motion_embedding(self.prepare(joints))

    def encode_clip(
        self, joints: Any, *, layout: str, mirrored: bool | None = None, **inputs: Any
    ) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
        """``(embedding, motion)`` of one performance of any length, in a sensor's layout.

        The clip is converted (:func:`adlstate.skeleton.convert`, made
        right-handed), resampled **as a whole** to the model's ``frames``
        (16) by linear interpolation in time, whatever its length, as the
        CITI clips the pretrained models learnt from were (one performance
        per clip), then prepared as the model was trained. ``motion`` is
        M_u of the prepared clip: per-joint path lengths in body units over
        its 16 frames, which is what the tracker's gate and the model's
        e_o expect. For a continuous stream, cut windows first
        (:class:`~adlstate_models.monitor.PoseMonitor` does).

        Parameters
        ----------
        joints:
            (T, K, 3), T >= 4 frames of the ``layout``'s K joints.
        layout, mirrored:
            As for :func:`adlstate.skeleton.convert`.
        inputs:
            Video and objects for the full model (see :meth:`inputs`).

        Raises
        ------
        ShapeError
            For fewer than 4 frames or the wrong joint count.
        UnknownLabelError
            For an unknown layout, naming the valid ones.
        """
        array = as_float_array(joints, "joints", ndim=3)
        if array.shape[0] < MIN_CLIP_FRAMES:
            raise ShapeError(
                f"encode_clip needs at least {MIN_CLIP_FRAMES} frames; got {array.shape[0]} "
                f"(shape {array.shape}).",
                array.shape,
            )
        converted = skeleton.convert(array, layout=layout, mirrored=mirrored)
        resampled = skeleton.resample(converted, self.config.frames)
        prepared = skeleton.prepare(resampled, centring=self.config.centring)
        with torch.inference_mode():
            embedding = self.model.embed(self._tensors(prepared, **inputs))
        return embedding[0].numpy().astype(np.float32), motion_embedding(prepared)

    def encode_window(self, window: Window, **inputs: Any) -> NDArray[np.float32]:
        """:meth:`encode` of a sampler :class:`~adlstate_models.sampler.Window`."""
        image = (window.image.transpose(1, 2, 0) * 255).astype(np.uint8)
        return self.encode(window.joints, video=window.video, image=image, **inputs)


def _checked_video(video: Any, config: POVNetConfig) -> NDArray[np.float32]:
    """``video`` as the float32 C-contiguous (3, frames, S, S) array the model
    of ``config`` takes: RGB, its ``frames``, frames of ``video_size`` square,
    floats in [0, 1] (a numpy array, a torch tensor or nested lists).

    Raises :class:`~adlstate.ShapeError` for another shape (a batch, frames
    last, another frame count or size: the backbone would fail deep inside
    or, for another size, run on frames it was not made for) and for an
    array or tensor of another kind than floats (8-bit frames, 0 to 255,
    would be taken as values up to 255), or what is not a real numeric
    array; :class:`~adlstate.NonFiniteError` for NaN, infinity or values
    beyond :data:`adlstate.validation.VALUE_MAX`, which give NaN embeddings
    or ones no tracker takes. Values are not held to [0, 1]. One pass over
    the values; no copy for a float32 C-contiguous array.
    """
    if isinstance(video, torch.Tensor):
        if not video.is_floating_point():
            raise _not_floats(video, video.dtype)
        # numpy reads no tensor that requires grad, lives off the CPU, or is bfloat16
        video = video.detach().cpu()
        if video.dtype not in (torch.float16, torch.float32, torch.float64):
            video = video.float()
        video = video.numpy()
    kind = getattr(video, "dtype", None)  # nested lists have none: numbers are checked
    if isinstance(kind, np.dtype) and kind.kind != "f":
        raise _not_floats(video, kind)
    # checked in its own float dtype: 1e300 is named, not the inf float32 makes of it
    own = kind.type if isinstance(kind, np.dtype) else np.float64
    array = as_float_array(video, "video", ndim=None, dtype=own, finite=False)
    expected = (3, config.frames, config.video_size, config.video_size)
    if array.shape != expected:
        raise ShapeError(
            f"The 'video' must be {expected} (RGB, the model's {config.frames} frames of "
            f"{config.video_size} x {config.video_size}); got {array.shape}.",
            array.shape,
        )
    check_finite(array, "video")
    return np.ascontiguousarray(array, dtype=np.float32)


def _not_floats(video: Any, dtype: Any) -> ShapeError:
    return ShapeError(
        f"The 'video' must hold floats in [0, 1]; got {type(video).__name__} of dtype {dtype} "
        "(divide 8-bit frames by 255).",
        dtype,
    )
