"""Scoring rules: how unlike its nearest class an embedding is.

A rule maps an embedding, its distance D_min to the nearest centroid C_k
(eq. 7) and the statistics of class k to one number; lower is more similar.
The space picks the nearest class by Euclidean distance; the rule only
scores against it. Three rules ship:

=================  ===================================  ===========================
rule               value                                invariant under
=================  ===================================  ===========================
PaperScore         S = D_min / D_k / var_k (eq. 6)      translation, rotation and
                                                        permutation of dimensions;
                                                        scales as 1/c^2 when every
                                                        embedding is scaled by c
RatioScore         D_min / D_k                          translation, rotation,
                                                        permutation, scaling
                                                        (scale-free)
MahalanobisScore   sqrt(z' Sigma_l^-1 z), z = e - C_k,  translation, rotation,
                   Sigma_l = (1-l) Sigma + l tr(Sigma)  permutation, scaling
                   / dim I  (shrinkage l in (0, 1])     (scale-free)
=================  ===================================  ===========================

All three are >= 0, zero exactly when the embedding sits on C_k, and NaN
where undefined: when the class has zero spread (one member, or identical
members), since they divide by it.

Write your own by implementing :class:`ScoringRule`; ``adlstate.testing``
has strategies to property-test it.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from adlstate._members import ClassMembers
from adlstate.errors import ParameterError
from adlstate.validation import check_finite_number

__all__ = [
    "ClassStatistics",
    "ClassTable",
    "MahalanobisScore",
    "PaperScore",
    "RatioScore",
    "ScoringRule",
]


class ClassStatistics:
    """Read-only view of one class, handed to scoring rules.

    Attributes
    ----------
    label:
        The class label.
    cache:
        A dict a rule may keep derived values in (a factorised covariance,
        say); it is emptied whenever the class changes.
    """

    __slots__ = ("_members", "label")

    def __init__(self, label: str, members: ClassMembers) -> None:
        self.label = label
        self._members = members

    @property
    def count(self) -> int:
        """n_k."""
        return self._members.count

    @property
    def centroid(self) -> NDArray[np.float64]:
        """C_k, shape (dim,)."""
        return self._members.centroid()

    @property
    def mean_distance(self) -> float:
        """D_k (eq. 8)."""
        return self._members.statistics()[0]

    @property
    def variance(self) -> float:
        """var_k: mean squared distance to C_k."""
        return self._members.statistics()[1]

    @property
    def cache(self) -> dict[str, Any]:
        return self._members.cache

    def members(self) -> NDArray[np.float64]:
        """A copy of the members, (n_k, dim)."""
        return self._members.members()

    def covariance(self) -> NDArray[np.float64]:
        """Population covariance of the members, (dim, dim); cached."""
        cached = self._members.cache.get("covariance")
        if cached is None:
            centred = self._members.members() - self._members.centroid()
            cached = centred.T @ centred / self._members.count
            self._members.cache["covariance"] = cached
        return cached


class ClassTable:
    """The classes of a space as a batch sees them, handed to ``score_many``.

    ``table[i]`` is the :class:`ClassStatistics` of class index ``i``;
    ``mean_distance``, ``variance`` and ``count`` are (K,) arrays, filled
    for the classes some row of the batch is nearest to (NaN elsewhere).
    """

    __slots__ = ("_labels", "_members", "count", "mean_distance", "variance")

    def __init__(
        self, labels: list[str], members: list[ClassMembers], present: NDArray[np.intp]
    ) -> None:
        self._labels = labels
        self._members = members
        n_classes = len(labels)
        self.mean_distance = np.full(n_classes, np.nan)
        self.variance = np.full(n_classes, np.nan)
        self.count = np.zeros(n_classes, dtype=np.int64)
        for index in present:
            self.mean_distance[index], self.variance[index] = members[index].statistics()
            self.count[index] = members[index].count

    def __len__(self) -> int:
        return len(self._labels)

    def __getitem__(self, index: int) -> ClassStatistics:
        return ClassStatistics(self._labels[index], self._members[index])


@runtime_checkable
class ScoringRule(Protocol):
    """What :class:`~adlstate.EmbeddingSpace` needs of a scoring rule.

    ``score_many`` gets a batch of embeddings (N, dim), each row's distance
    (N,) to its nearest centroid, each row's nearest class index (N,) and
    the :class:`ClassTable`, and returns (N,) float64 scores; ``score_one``
    does the same for one embedding and its nearest class's statistics.
    Lower means more similar. ``scale_free`` says whether the score is unchanged when
    every embedding is multiplied by the same c > 0: only such scores can
    be compared between a population class and a user's tighter copy of it.
    """

    name: str
    scale_free: bool

    def score_many(
        self,
        embeddings: NDArray[np.float64],
        distances: NDArray[np.float64],
        nearest: NDArray[np.intp],
        classes: ClassTable,
    ) -> NDArray[np.float64]:
        """Scores (N,) of embeddings (N, dim) at ``distances`` from class ``nearest``."""
        ...

    def score_one(
        self, embedding: NDArray[np.float64], distance: float, stats: ClassStatistics
    ) -> float:
        """The score of one embedding (dim,) at ``distance`` from C_k."""
        ...


def _divide(numerator: Any, denominator: Any) -> Any:
    """numerator / denominator, NaN where the denominator is 0."""
    if not isinstance(denominator, np.ndarray):  # a scalar (np.ndim costs more than this)
        return numerator / denominator if denominator > 0.0 else numerator * np.nan
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(denominator > 0.0, numerator / denominator, np.nan)


class PaperScore:
    """The paper's S = D_min / D_k / var_k (eq. 6). Not scale-free: S(c e) = S(e) / c^2."""

    name = "paper"
    scale_free = False

    def __repr__(self) -> str:
        return "PaperScore()"

    def score_many(
        self,
        embeddings: NDArray[np.float64],
        distances: NDArray[np.float64],
        nearest: NDArray[np.intp],
        classes: ClassTable,
    ) -> NDArray[np.float64]:
        """Scores (N,) of embeddings (N, dim) at ``distances`` from class ``nearest``."""
        spread = classes.mean_distance * classes.variance
        return _divide(distances, spread[nearest])  # type: ignore[no-any-return]

    def score_one(
        self, embedding: NDArray[np.float64], distance: float, stats: ClassStatistics
    ) -> float:
        """The score of one embedding (dim,) at ``distance`` from C_k."""
        return float(_divide(distance, stats.mean_distance * stats.variance))


class RatioScore:
    """D_min / D_k: distance in units of the class's typical distance. Scale-free."""

    name = "ratio"
    scale_free = True

    def __repr__(self) -> str:
        return "RatioScore()"

    def score_many(
        self,
        embeddings: NDArray[np.float64],
        distances: NDArray[np.float64],
        nearest: NDArray[np.intp],
        classes: ClassTable,
    ) -> NDArray[np.float64]:
        """Scores (N,) of embeddings (N, dim) at ``distances`` from class ``nearest``."""
        return _divide(distances, classes.mean_distance[nearest])  # type: ignore[no-any-return]

    def score_one(
        self, embedding: NDArray[np.float64], distance: float, stats: ClassStatistics
    ) -> float:
        """The score of one embedding (dim,) at ``distance`` from C_k."""
        return float(_divide(distance, stats.mean_distance))


class MahalanobisScore:
    """Mahalanobis distance to C_k under the class's shrunk covariance.

    ``Sigma_l = (1 - shrinkage) Sigma + shrinkage * tr(Sigma) / dim * I``,
    with Sigma the class's population covariance. Shrinkage towards the
    scaled identity keeps Sigma_l invertible for classes with fewer members
    than dimensions, and keeps the score invariant under rotations and
    uniform scaling (not under anisotropic scaling unless shrinkage is 0,
    which is not allowed). Costs O(dim^3) once per class change.

    Parameters
    ----------
    shrinkage:
        In (0, 1]; 1 gives the Euclidean distance over sqrt(var_k / dim).
    """

    name = "mahalanobis"
    scale_free = True

    def __init__(self, shrinkage: float = 0.1) -> None:
        value = check_finite_number(shrinkage, "shrinkage")
        if not 0.0 < value <= 1.0:
            raise ParameterError(
                f"The 'shrinkage' parameter of MahalanobisScore must be in (0, 1]; got "
                f"{shrinkage!r} instead.",
                shrinkage,
            )
        self.shrinkage = value

    def __repr__(self) -> str:
        return f"MahalanobisScore(shrinkage={self.shrinkage!r})"

    def _whitener(self, stats: ClassStatistics) -> NDArray[np.float64] | None:
        key = f"mahalanobis:{self.shrinkage!r}"
        if key in stats.cache:
            return stats.cache[key]  # type: ignore[no-any-return]
        covariance = stats.covariance()
        dim = covariance.shape[0]
        level = float(np.trace(covariance)) / dim
        whitener = None
        if level > 0.0:
            shrunk = (1.0 - self.shrinkage) * covariance + self.shrinkage * level * np.eye(dim)
            values, vectors = np.linalg.eigh(shrunk)
            # Sigma_l^-1/2 applied as z @ W with W = V diag(values^-1/2).
            whitener = vectors / np.sqrt(values)
        stats.cache[key] = whitener
        return whitener

    def _against(self, embeddings: NDArray[np.float64], stats: ClassStatistics) -> Any:
        whitener = self._whitener(stats)
        if whitener is None:
            return np.nan
        whitened = (embeddings - stats.centroid) @ whitener
        return np.sqrt(np.einsum("...j,...j->...", whitened, whitened))

    def score_many(
        self,
        embeddings: NDArray[np.float64],
        distances: NDArray[np.float64],
        nearest: NDArray[np.intp],
        classes: ClassTable,
    ) -> NDArray[np.float64]:
        """Scores (N,) of embeddings (N, dim) against their nearest classes."""
        scores = np.empty(embeddings.shape[0])
        for index in np.flatnonzero(classes.count):
            rows = nearest == index
            scores[rows] = self._against(embeddings[rows], classes[int(index)])
        return scores

    def score_one(
        self, embedding: NDArray[np.float64], distance: float, stats: ClassStatistics
    ) -> float:
        """The score of one embedding (dim,) at ``distance`` from C_k."""
        return float(self._against(embedding, stats))
