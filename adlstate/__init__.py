"""adlstate: is a person doing a known activity of daily living normally,
atypically, something new, or no ADL at all?

The light core of the POVNet+ user state estimation method: motion
embedding and gate (eq. 1-4), the ADL embedding space with its per-class
statistics and scores (eq. 5-8). numpy in, numpy out; torch is never
imported here (the encoder lives in ``adlstate_models``).
"""

from __future__ import annotations

from adlstate import skeleton
from adlstate.errors import (
    AdlStateError,
    DimensionMismatchError,
    EmptySpaceError,
    NonFiniteError,
    NotSeededError,
    ParameterError,
    SchemaError,
    ShapeError,
    StoreError,
    UnknownLabelError,
    UnknownUserError,
)
from adlstate.motion import GateExplanation, MotionGate, mean_motion, motion_embedding
from adlstate.scoring import (
    ClassStatistics,
    MahalanobisScore,
    PaperScore,
    RatioScore,
    ScoringRule,
)
from adlstate.space import EmbeddingSpace, Score, Scores

__version__ = "0.1.0"

__all__ = [
    "AdlStateError",
    "ClassStatistics",
    "DimensionMismatchError",
    "EmbeddingSpace",
    "EmptySpaceError",
    "GateExplanation",
    "MahalanobisScore",
    "MotionGate",
    "NonFiniteError",
    "NotSeededError",
    "PaperScore",
    "ParameterError",
    "RatioScore",
    "SchemaError",
    "Score",
    "Scores",
    "ScoringRule",
    "ShapeError",
    "StoreError",
    "UnknownLabelError",
    "UnknownUserError",
    "__version__",
    "mean_motion",
    "motion_embedding",
    "skeleton",
]
