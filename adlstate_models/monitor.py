"""A pose-only stream to decisions: sampler, encoder and tracker in one object.

>>> # monitor = PoseMonitor(load_pretrained("citi_pose"), tracker, user="ann",
>>> #                       layout="kinect_v1")
>>> # for joints, t in stream:
>>> #     made = monitor.push(joints, t)      # an Observation when a window completes
"""

from __future__ import annotations

from typing import Any

from adlstate import Observation, Tracker, skeleton
from adlstate.errors import ParameterError, ShapeError
from adlstate.validation import as_float_array, check_bool, check_name
from adlstate_models.encoder import POVNetEncoder
from adlstate_models.sampler import PoseSampler, PoseWindow

__all__ = ["PoseMonitor"]


class PoseMonitor:
    """Feeds each completed window of a skeleton stream to a tracker.

    Each window of ``window`` seconds (every ``hop`` seconds) is encoded with
    :meth:`~adlstate_models.encoder.POVNetEncoder.encode_clip` (converted
    from ``layout``, prepared as the encoder's model was trained) and
    observed for ``user`` through the tracker's public
    :meth:`~adlstate.Tracker.observe`, stamped with the window's end time.
    The tracker must have been seeded with embeddings and motions from the
    same encoder (for instance ``encode_clip`` of training clips).

    Parameters
    ----------
    encoder, tracker:
        The encoder and a seeded tracker.
    user:
        Whose stream this is.
    layout, mirrored:
        The sensor's layout, as for :func:`adlstate.skeleton.convert`.
    window, hop:
        Seconds, as for :class:`~adlstate_models.sampler.PoseSampler`.

    Raises
    ------
    ParameterError
        For an encoder or tracker of another type, a user name the tracker
        would refuse, or a ``mirrored`` that is neither None nor a bool.
    UnknownLabelError
        For an unknown layout, naming the valid ones.

    All are checked here, not when the first window completes, seconds
    into the stream.

    Attributes
    ----------
    last_window:
        The last window the sampler completed, None before the first. It is
        set before the window is encoded and observed, so a window whose
        encoding or observation raised can be inspected.
    """

    def __init__(
        self,
        encoder: POVNetEncoder,
        tracker: Tracker,
        *,
        user: str,
        layout: str,
        mirrored: bool | None = None,
        window: float = 3.0,
        hop: float = 1.0,
    ) -> None:
        parts = ((encoder, POVNetEncoder, "encoder"), (tracker, Tracker, "tracker"))
        for given, kind, name in parts:
            if not isinstance(given, kind):
                raise ParameterError(
                    f"The {name!r} parameter must be a {kind.__name__}; got "
                    f"{type(given).__name__}.",
                    given,
                )
        joints = len(skeleton.layout_named(layout).joints)
        self.encoder = encoder
        self.tracker = tracker
        self.user = check_name(user, "user")
        self.layout = layout
        self.mirrored = None if mirrored is None else check_bool(mirrored, "mirrored")
        self.sampler = PoseSampler(window=window, hop=hop, frames=encoder.config.frames)
        self.last_window: PoseWindow | None = None
        self._frame_shape = (joints, 3)

    def push(self, joints: Any, timestamp: float) -> Observation | None:
        """Take one frame (K, 3) at ``timestamp`` (epoch seconds).

        Returns the tracker's :class:`~adlstate.Observation` when the frame
        completes a window, else None. Raises :class:`~adlstate.ShapeError`
        for a frame that is not (K, 3) with K the layout's joint count: the
        sampler would take it and the window fail to convert, seconds later.
        A refused frame leaves the stream as it was.
        """
        points = as_float_array(joints, "joints", ndim=2)
        if points.shape != self._frame_shape:
            raise ShapeError(
                f"The 'joints' of a {self.layout} frame must be {self._frame_shape}; got "
                f"{points.shape}.",
                points.shape,
            )
        window = self.sampler.push(points, timestamp)
        if window is None:
            return None
        self.last_window = window
        embedding, motion = self.encoder.encode_clip(
            window.joints, layout=self.layout, mirrored=self.mirrored
        )
        return self.tracker.observe(self.user, embedding, motion, timestamp=window.end)
