"""adlstate: is a person doing a known activity of daily living normally,
atypically, something new, or no ADL at all?

The light core of the POVNet+ user state estimation method: motion
embedding and gate (eq. 1-4), the ADL embedding space with its per-class
statistics and scores (eq. 5-8), the per-user :class:`Tracker` with
calibrated seen / unseen / atypical / non-ADL decisions over a persistent
:class:`Store`. numpy in, numpy out; torch is never imported here (the
encoder lives in ``adlstate_models``).
"""

from __future__ import annotations

from adlstate import skeleton, trends
from adlstate.discovery import Candidate
from adlstate.encoder import Encoder
from adlstate.errors import (
    AdlStateError,
    AlreadySeededError,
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
from adlstate.features import FeatureEncoder, clip_features
from adlstate.motion import GateExplanation, MotionGate, mean_motion, motion_embedding
from adlstate.scoring import (
    ClassStatistics,
    MahalanobisScore,
    PaperScore,
    RatioScore,
    ScoringRule,
)
from adlstate.space import EmbeddingSpace, Score, Scores
from adlstate.store import Store
from adlstate.tracker import Observation, Observations, State, Tracker

__version__ = "0.1.0"

__all__ = [
    "AdlStateError",
    "AlreadySeededError",
    "Candidate",
    "ClassStatistics",
    "DimensionMismatchError",
    "EmbeddingSpace",
    "EmptySpaceError",
    "Encoder",
    "FeatureEncoder",
    "GateExplanation",
    "MahalanobisScore",
    "MotionGate",
    "NonFiniteError",
    "NotSeededError",
    "Observation",
    "Observations",
    "PaperScore",
    "ParameterError",
    "RatioScore",
    "SchemaError",
    "Score",
    "Scores",
    "ScoringRule",
    "ShapeError",
    "State",
    "Store",
    "StoreError",
    "Tracker",
    "UnknownLabelError",
    "UnknownUserError",
    "__version__",
    "clip_features",
    "mean_motion",
    "motion_embedding",
    "skeleton",
    "trends",
]
