"""The ADL embedding space E: labelled embeddings, per-class statistics, scores.

Eq. 5-8 of the paper. For each class k the space keeps the centroid C_k
(eq. 5), the mean intra-class distance D_k (eq. 8) and the intra-class
variance var_k, defined here as the mean squared Euclidean distance of the
class's embeddings to its centroid (the population form: the trace of the
class's population covariance). An embedding's score is taken against its
nearest centroid k (eq. 7); the default rule is the paper's
S = D_min / D_k / var_k (eq. 6).

All statistics are float64 and, however the adds were batched, the same
bits. The centroid is a running sum. Up to 1,024 members D_k and var_k are
exact, recomputed lazily in one pass over the class when asked after a
change; beyond, they are tracked at a cost per add flat in the class's size,
var_k exactly and D_k within a relative error of 1e-6 of eq. 8 (see
``adlstate._members``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from adlstate import _index
from adlstate._members import ClassMembers
from adlstate.errors import (
    DimensionMismatchError,
    EmptySpaceError,
    ParameterError,
    ShapeError,
    UnknownLabelError,
)
from adlstate.scoring import ClassStatistics, ClassTable, PaperScore, ScoringRule
from adlstate.validation import (
    VALUE_MAX,
    as_float_array,
    check_choice,
    check_positive_int,
    check_sequence,
)

__all__ = ["FAISS_MIN_BATCH", "FAISS_MIN_CLASSES", "EmbeddingSpace", "Score", "Scores"]

#: From this many classes on, ``search="auto"`` scores batches of at least
#: :data:`FAISS_MIN_BATCH` rows with faiss. Single embeddings always go to
#: numpy under "auto": on the 2-core reference machine faiss's single-query
#: search was slower than one float64 GEMV at every size measured (up to
#: 10,000 classes). ``benchmarks/bench_space.py`` prints the measurement.
FAISS_MIN_CLASSES = 4096
FAISS_MIN_BATCH = 64


class Score(NamedTuple):
    """The score of one embedding against its nearest class.

    Attributes
    ----------
    label:
        The nearest class k (eq. 7).
    d_min:
        Euclidean distance to C_k, in embedding units.
    d_k:
        D_k, the mean distance of class k's members to C_k (eq. 8).
    var_k:
        var_k, their mean squared distance (embedding units squared).
    n_k:
        The number of members of class k.
    s:
        The rule's score; for the default rule the paper's
        S = d_min / d_k / var_k (eq. 6). NaN where the rule is undefined,
        e.g. S when class k has one member or zero spread (D_k = 0).
    """

    label: str
    d_min: float
    d_k: float
    var_k: float
    n_k: int
    s: float

    @property
    def defined(self) -> bool:
        """False when the score is undefined (NaN)."""
        return not np.isnan(self.s)


@dataclass(frozen=True)
class Scores:
    """The scores of a batch, one entry per embedding (see :class:`Score`)."""

    labels: NDArray[np.object_]
    d_min: NDArray[np.float64]
    d_k: NDArray[np.float64]
    var_k: NDArray[np.float64]
    n_k: NDArray[np.int64]
    s: NDArray[np.float64]

    def __len__(self) -> int:
        return int(self.s.shape[0])

    def __getitem__(self, index: int) -> Score:
        return Score(
            str(self.labels[index]),
            float(self.d_min[index]),
            float(self.d_k[index]),
            float(self.var_k[index]),
            int(self.n_k[index]),
            float(self.s[index]),
        )


def _check_label(label: Any) -> str:
    if not isinstance(label, str) or not label:
        raise ParameterError(
            f"A class label must be a non-empty str; got {label!r} instead.", label
        )
    return label


class EmbeddingSpace:
    """Labelled embeddings of dimension ``dim`` and their class statistics.

    Parameters
    ----------
    dim:
        Embedding dimension, >= 1.
    rule:
        The scoring rule behind :meth:`score`; the paper's S by default.
    search:
        ``"numpy"``, ``"faiss"`` or ``"auto"`` (faiss for batches from
        :data:`FAISS_MIN_CLASSES` classes on). All give the same classes.

    Example
    -------
    >>> space = EmbeddingSpace(2)
    >>> space.add_many(["drink"] * 3, [[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
    >>> space.centroid("drink")
    array([1., 1.])
    >>> score = space.score([1.0, 2.0])
    >>> score.label, round(score.d_min, 6)
    ('drink', 1.0)
    """

    def __init__(self, dim: int, *, rule: ScoringRule | None = None, search: str = "auto") -> None:
        self.dim = check_positive_int(dim, "dim")
        self.search = check_choice(search, "search", ("auto", "numpy", "faiss"))
        self.rule: ScoringRule = PaperScore() if rule is None else rule
        self._classes: list[ClassMembers] = []
        self._views: list[ClassStatistics] = []
        self._labels: list[str] = []
        self._index_of: dict[str, int] = {}
        # Centroids relative to a space-wide anchor (the first embedding), so the
        # fast expanded distances lose precision with spread, not with offset.
        self._anchor: NDArray[np.float64] | None = None
        # A query's squared distance to the anchor at most this proves every
        # |x| <= VALUE_MAX (see _nearest_one); set with the anchor.
        self._within_bound_sq = 0.0
        self._centroids = np.empty((0, self.dim))
        self._centroid_sq = np.empty(0)
        self._absolute = np.empty((0, self.dim))
        self._absolute_sq = np.empty(0)
        self._centroid_half_sq = np.empty(0)
        self._centroid_sq_max = 0.0
        self._faiss: _index.FaissIndex | None = None

    # -- inspection ---------------------------------------------------------

    @property
    def labels(self) -> tuple[str, ...]:
        """Class labels, in the space's order: a class joins at the end when first put
        or added, and removing one keeps the others' order."""
        return tuple(self._labels)

    def __len__(self) -> int:
        return len(self._labels)

    def __contains__(self, label: object) -> bool:
        return label in self._index_of

    def __repr__(self) -> str:
        return f"EmbeddingSpace(dim={self.dim}, classes={len(self)}, size={self.size})"

    @property
    def size(self) -> int:
        """Total number of embeddings over all classes."""
        return sum(members.count for members in self._classes)

    def _members(self, label: Any) -> ClassMembers:
        try:
            return self._classes[self._index_of[label]]
        except (KeyError, TypeError):
            raise UnknownLabelError(
                f"Unknown class {label!r}; the space holds {list(self._labels)!r}.", label
            ) from None

    def count(self, label: str) -> int:
        """n_k, the number of embeddings of class ``label``."""
        return self._members(label).count

    def centroid(self, label: str) -> NDArray[np.float64]:
        """C_k (eq. 5): the mean of class ``label``'s embeddings, shape (dim,)."""
        return self._members(label).centroid()

    def mean_distance(self, label: str) -> float:
        """D_k (eq. 8): mean Euclidean distance of the class's embeddings to C_k.

        0.0 for a class of one member or of identical members.
        """
        return self._members(label).statistics()[0]

    def variance(self, label: str) -> float:
        """var_k: mean squared distance of the class's embeddings to C_k.

        The population form, equal to the trace of the class's population
        covariance; 0.0 for a class of one member.
        """
        return self._members(label).statistics()[1]

    def statistics(self, label: str) -> ClassStatistics:
        """Everything a scoring rule may use about class ``label``."""
        return ClassStatistics(label, self._members(label))

    def members(self, label: str) -> NDArray[np.float64]:
        """A copy of class ``label``'s embeddings, (n_k, dim), in insertion order."""
        return self._members(label).members()

    # -- updates ------------------------------------------------------------

    def _check_embeddings(self, embeddings: Any, name: str, ndim: int) -> NDArray[np.float64]:
        array = as_float_array(embeddings, name, ndim=ndim)
        if array.shape[-1] != self.dim:
            raise DimensionMismatchError(
                f"The {name!r} parameter must have dimension {self.dim} (the space's); got "
                f"shape {array.shape} instead.",
                array.shape,
            )
        return array

    def _check_vector(self, embedding: Any) -> NDArray[np.float64]:
        # The hot path of score(): no conversion for a float64 vector of the
        # right shape. Its finiteness and bound are proved by the squared norm
        # that the search computes anyway (see _nearest_one).
        if (
            type(embedding) is np.ndarray
            and embedding.dtype == np.float64
            and embedding.shape == (self.dim,)
        ):
            return embedding
        return self._check_embeddings(embedding, "embedding", 1)

    def _set_anchor(self, anchor: NDArray[np.float64]) -> None:
        self._anchor = anchor.copy()
        # |x - a| <= VALUE_MAX - max|a| in every coordinate gives |x| <= VALUE_MAX
        margin = max(VALUE_MAX - float(np.abs(anchor).max()), 0.0)
        self._within_bound_sq = margin * margin

    def _class_index(self, label: str) -> int:
        index = self._index_of.get(label)
        if index is None:
            index = len(self._labels)
            self._labels.append(label)
            self._index_of[label] = index
            self._classes.append(ClassMembers(self.dim))
            self._views.append(ClassStatistics(label, self._classes[-1]))
            self._centroids = np.vstack([self._centroids, np.zeros((1, self.dim))])
            self._centroid_sq = np.append(self._centroid_sq, 0.0)
            self._absolute = np.vstack([self._absolute, np.zeros((1, self.dim))])
            self._absolute_sq = np.append(self._absolute_sq, 0.0)
        return index

    def _refresh_centroid(self, index: int) -> None:
        assert self._anchor is not None
        centroid = self._classes[index].centroid()
        self._absolute[index] = centroid
        self._absolute_sq[index] = centroid @ centroid
        row = centroid - self._anchor
        self._centroids[index] = row
        self._centroid_sq[index] = row @ row
        self._centroid_half_sq = 0.5 * self._centroid_sq
        self._centroid_sq_max = float(self._centroid_sq.max())
        if self._faiss is not None:
            self._faiss.invalidate()

    def put_class(self, label: str, members: ClassMembers) -> None:
        """Make ``members`` (shared or owned) the class ``label``, new or replaced.

        The space holds ``members`` itself, not a copy: a tracker shares one
        population class among every user's space (frozen) and hands a
        user's own class over as it grows.
        """
        _check_label(label)
        if not isinstance(members, ClassMembers) or members.dim != self.dim:
            raise ParameterError(
                f"The 'members' parameter of put_class must be ClassMembers of dimension "
                f"{self.dim}; got {type(members).__name__}.",
                members,
            )
        if self._anchor is None:
            self._set_anchor(members.centroid())
        index = self._class_index(label)
        self._classes[index] = members
        self._views[index] = ClassStatistics(label, members)
        self._refresh_centroid(index)

    def remove_class(self, label: str) -> None:
        """Take class ``label`` out of the space; the other classes keep their order
        and the space its anchor. A class's place changes the last bits of its
        distances, so only the last class's removal leaves the others' scores the
        same bits as before it came.

        Raises :class:`UnknownLabelError` for a label the space does not hold.
        """
        index = self._index_of.get(label) if isinstance(label, str) else None
        if index is None:
            raise UnknownLabelError(
                f"Unknown class {label!r}; the space holds {list(self._labels)!r}.", label
            )
        del self._labels[index], self._classes[index], self._views[index]
        self._index_of = {name: i for i, name in enumerate(self._labels)}
        self._centroids = np.delete(self._centroids, index, axis=0)
        self._centroid_sq = np.delete(self._centroid_sq, index)
        self._absolute = np.delete(self._absolute, index, axis=0)
        self._absolute_sq = np.delete(self._absolute_sq, index)
        self._centroid_half_sq = 0.5 * self._centroid_sq
        self._centroid_sq_max = float(self._centroid_sq.max()) if self._labels else 0.0
        if self._faiss is not None:
            self._faiss.invalidate()

    def copy(self) -> EmbeddingSpace:
        """A space of the same classes, in the same order, with the same anchor,
        independent of this one: putting or growing a class in one leaves the
        other's scores as they were.

        A frozen class (a tracker's population class, which no space can grow)
        is shared, as :meth:`put_class` shares it; every other class is copied.
        The arrays are copies, the same bits as this space's.
        """
        copied = EmbeddingSpace(self.dim, rule=self.rule, search=self.search)
        copied._classes = [c if c.frozen else c.copy() for c in self._classes]
        copied._views = [
            view if members is original else ClassStatistics(label, members)
            for view, label, members, original in zip(
                self._views, self._labels, copied._classes, self._classes, strict=True
            )
        ]
        copied._labels = list(self._labels)
        copied._index_of = dict(self._index_of)
        copied._anchor = None if self._anchor is None else self._anchor.copy()
        copied._within_bound_sq = self._within_bound_sq
        copied._centroids = self._centroids.copy()
        copied._centroid_sq = self._centroid_sq.copy()
        copied._absolute = self._absolute.copy()
        copied._absolute_sq = self._absolute_sq.copy()
        copied._centroid_half_sq = self._centroid_half_sq.copy()
        copied._centroid_sq_max = self._centroid_sq_max
        return copied

    def add_trusted(self, label: str, rows: NDArray[np.float64]) -> None:
        """:meth:`add_many` of rows (n, dim) of one existing class, already validated
        (float64, finite, of the space's dimension): the caller has checked them."""
        index = self._index_of[label]
        self._classes[index].update(rows)
        self._refresh_centroid(index)

    def add(self, label: str, embedding: Any) -> None:
        """Add one embedding (dim,) to class ``label``, creating the class if new.

        Raises :class:`ParameterError` for a label that is not a non-empty
        str, :class:`ShapeError`, :class:`DimensionMismatchError` or
        :class:`NonFiniteError` for a bad embedding; nothing changes then.
        """
        _check_label(label)
        vector = self._check_embeddings(embedding, "embedding", 1)
        if self._anchor is None:
            self._set_anchor(vector)
        index = self._class_index(label)
        self._classes[index].add(vector)
        self._refresh_centroid(index)

    def add_many(self, labels: Sequence[str] | Iterable[str], embeddings: Any) -> None:
        """Add embeddings (N, dim) with their N labels; all or nothing."""
        label_list = [_check_label(label) for label in check_sequence(labels, "labels")]
        array = self._check_embeddings(embeddings, "embeddings", 2)
        if len(label_list) != array.shape[0]:
            raise ShapeError(
                f"The 'labels' and 'embeddings' parameters must have the same length; got "
                f"{len(label_list)} labels and {array.shape[0]} embeddings.",
                (len(label_list), array.shape[0]),
            )
        if not label_list:
            return
        if self._anchor is None:
            self._set_anchor(array[0])
        keys = np.asarray(label_list, dtype=object)
        unique, first = np.unique(keys, return_index=True)
        for label in unique[np.argsort(first)]:
            index = self._class_index(str(label))
            self._classes[index].add_many(array[keys == label])
            self._refresh_centroid(index)

    # -- scoring ------------------------------------------------------------

    def _use_faiss(self, batch: int) -> bool:
        if self.search != "auto":
            return self.search == "faiss"
        return batch >= FAISS_MIN_BATCH and len(self._labels) >= FAISS_MIN_CLASSES

    def _nearest(
        self, embeddings: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        assert self._anchor is not None
        if self._use_faiss(embeddings.shape[0]):
            if self._faiss is None:
                self._faiss = _index.FaissIndex(self.dim)
            return self._faiss.search(embeddings - self._anchor, self._centroids, self._centroid_sq)
        if float(self._absolute_sq.max()) <= 16.0 * self._centroid_sq_max:
            # The centroids are about as far from the origin as from the
            # anchor: absolute coordinates lose nothing and save a pass.
            return _index.numpy_nearest(embeddings, self._absolute, self._absolute_sq)
        return _index.numpy_nearest(embeddings, self._centroids, self._centroid_sq, self._anchor)

    def _nearest_one(self, vector: NDArray[np.float64]) -> tuple[int, float]:
        if not self._labels:
            raise EmptySpaceError("Cannot score against an empty space: add embeddings first.")
        if self._use_faiss(1):
            index, squared = self._nearest(self._check_embeddings(vector, "embedding", 1)[None, :])
            return int(index[0]), float(np.sqrt(squared[0]))
        assert self._anchor is not None
        relative = vector - self._anchor
        query_sq = float(relative @ relative)
        # each coordinate's square is at most the sum: a sum within the bound
        # proves the vector is (NaN fails the test too)
        if not query_sq <= self._within_bound_sq:
            self._check_embeddings(vector, "embedding", 1)  # raises unless it is within it
        winner, squared_one = _index.numpy_nearest_one(
            relative, query_sq, self._centroids, self._centroid_half_sq, self._centroid_sq_max
        )
        return winner, math.sqrt(squared_one)

    def nearest(self, embedding: Any) -> tuple[str, float]:
        """The nearest class of one embedding (eq. 7) and its distance D_min."""
        winner, distance = self._nearest_one(self._check_vector(embedding))
        return self._labels[winner], distance

    def score(self, embedding: Any) -> Score:
        """Score one embedding (dim,) against its nearest class (eq. 6-8).

        Raises :class:`EmptySpaceError` on an empty space, and the errors of
        :meth:`add` for a bad embedding.
        """
        vector = self._check_vector(embedding)
        winner, distance = self._nearest_one(vector)
        members = self._classes[winner]
        mean_distance, variance = members.statistics()
        value = self.rule.score_one(vector, distance, self._views[winner])
        return Score(self._labels[winner], distance, mean_distance, variance, members.count, value)

    def score_many(self, embeddings: Any) -> Scores:
        """Score a batch (N, dim) against each row's nearest class, vectorised.

        N may be 0. Raises as :meth:`score` does.
        """
        if not self._labels:
            raise EmptySpaceError("Cannot score against an empty space: add embeddings first.")
        array = self._check_embeddings(embeddings, "embeddings", 2)
        n = array.shape[0]
        if n == 0:
            empty = np.empty(0)
            return Scores(np.empty(0, object), empty, empty, empty, np.empty(0, np.int64), empty)
        if n == 1 and not self._use_faiss(1):
            # A batch of one costs what score() does: the scalar search path.
            one = self.score(array[0])
            return Scores(
                np.array([one.label], dtype=object),
                np.array([one.d_min]),
                np.array([one.d_k]),
                np.array([one.var_k]),
                np.array([one.n_k], dtype=np.int64),
                np.array([one.s]),
            )
        winner, squared = self._nearest(array)
        distance = np.sqrt(squared)
        present = np.flatnonzero(np.bincount(winner, minlength=len(self._labels)))
        table = ClassTable(self._labels, self._classes, present)
        s = self.rule.score_many(array, distance, winner, table)
        labels = np.asarray(self._labels, dtype=object)[winner]
        return Scores(
            labels,
            distance,
            table.mean_distance[winner],
            table.variance[winner],
            table.count[winner],
            s,
        )
