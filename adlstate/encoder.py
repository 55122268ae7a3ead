"""What the core needs of an encoder: the pluggable side of adlstate.

The core never imports torch. Any object with this shape can feed a
:class:`~adlstate.Tracker`: ``adlstate_models`` ships the POVNet+ encoder,
and a user may bring any other model.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["Encoder"]


@runtime_checkable
class Encoder(Protocol):
    """Maps one window of a performance to its ADL embedding.

    ``embedding_dim`` is the length of what :meth:`encode` returns. The
    motion vector the tracker's gate needs is not the encoder's business:
    it is :func:`adlstate.motion_embedding` of the same joints.
    """

    embedding_dim: int

    def encode(self, joints: NDArray[np.float64], **inputs: Any) -> NDArray[np.float32]:
        """The (embedding_dim,) embedding of joints (T, 19, 3) and other inputs."""
        ...
