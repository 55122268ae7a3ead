"""Nonconformity per (query, class), as pure functions over batches.

Each rule maps a batch of queries (N, dim) and the members of K classes to
an (N, K) array: how unlike class k query i is, lower more similar. The
tracker's own number is the normalised ratio r of
:mod:`adlstate.calibration` (the paper's S made scale-free); these use
more of a class's geometry, or the encoder's classifier head:

====================  ============================================  ======================
rule                  value against class k                          invariant under
====================  ============================================  ======================
mahalanobis           sqrt(z' Sigma_l^-1 z), z = q - C_k, Sigma_l    translation, rotation,
                      the Ledoit-Wolf shrunk covariance of k         scaling of the whole
                                                                     space (scale-free)
nearest_members       mean distance to the k nearest members of      translation, rotation;
                      the class, over D_k                            scale-free
subspace_residual     |z - V V' z| / (the members' RMS residual),    translation, rotation;
                      V the class's leading principal directions     scale-free; any move
                                                                     along V
max_logit             -logit_k                                       a shift of one
                                                                     query's logits moves
                                                                     its row by a constant
energy                -T log sum_j exp(logit_j / T), per query       as max_logit
====================  ============================================  ======================

Every rule is a function of arrays; :class:`Nonconformity` is what a
caller that holds one needs (``name`` and ``scores``). A conformal
threshold of any of them (:func:`adlstate.calibration.conformal_thresholds`)
bounds its false-alarm rate exactly as for r, provided its calibration
scores are computed the same way on held-out seed members (cross-fitted:
the class statistics without the scored member).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from adlstate.calibration import cross_fit
from adlstate.errors import ParameterError
from adlstate.population import ledoit_wolf_shrinkage
from adlstate.validation import as_float_array, check_positive_int, check_sequence

__all__ = [
    "ClassifierHead",
    "Mahalanobis",
    "NearestMembers",
    "Nonconformity",
    "SubspaceResidual",
    "class_scores",
    "cross_fitted_scores",
    "energy",
    "mahalanobis",
    "max_logit",
    "nearest_members",
    "subspace_residual",
]

Members = Sequence[NDArray[np.float64]]


@runtime_checkable
class Nonconformity(Protocol):
    """A rule: ``scores(queries (N, dim), members [K arrays (n_k, dim)]) -> (N, K)``."""

    name: str

    def scores(self, queries: NDArray[np.float64], members: Members) -> NDArray[np.float64]:
        """Nonconformity (N, K) of each query against each class."""
        ...


def _check(
    queries: Any, members: Any, least: int
) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
    """``queries`` (N, dim) and ``members`` (K arrays (n_k >= least, dim)) as float64
    arrays, finite, or a named error."""
    queries = as_float_array(queries, "queries", ndim=2)
    blocks = []
    for index, block in enumerate(check_sequence(members, "members")):
        array = as_float_array(block, f"members[{index}]", ndim=2)
        if array.shape[1] != queries.shape[1] or array.shape[0] < least:
            raise ParameterError(
                f"class {index} must have at least {least} members of dimension "
                f"{queries.shape[1]}; got shape {array.shape}.",
                array.shape,
            )
        blocks.append(array)
    return queries, blocks


def _mean_distance(block: NDArray[np.float64]) -> float:
    """D_k (eq. 8): the members' mean distance to their centroid."""
    return float(np.linalg.norm(block - block.mean(axis=0), axis=1).mean())


def mahalanobis(queries: NDArray[np.float64], members: Members) -> NDArray[np.float64]:
    """Mahalanobis distance to each class centre under its Ledoit-Wolf shrunk covariance.

    ``Sigma_l = (1 - l) S + l tr(S)/dim I`` with l the Ledoit-Wolf (2004)
    intensity (:func:`adlstate.population.ledoit_wolf_shrinkage`), so a
    class of fewer members than dimensions still has a definite inverse.
    Computed in the members' span plus its complement (O(n^2 dim) per
    class). Classes need 2 members; +inf against a class with no spread.
    """
    queries, members = _check(queries, members, 2)
    out = np.empty((queries.shape[0], len(members)))
    for k, block in enumerate(members):
        centre = block.mean(axis=0)
        centred = block - centre
        n, dim = centred.shape
        level = float(np.einsum("ij,ij->", centred, centred)) / n / dim
        if not level > 0.0:
            out[:, k] = np.inf
            continue
        shrinkage = ledoit_wolf_shrinkage(centred)
        # S's eigenvectors from the smaller Gram matrix; outside its span Sigma_l = l mu I
        values, left = np.linalg.eigh(centred @ centred.T / n)
        # a direction of rounding noise would be far from orthonormal: outside the span
        keep = values > 1e-9 * values.max()
        values, left = values[keep], left[:, keep]
        vectors = centred.T @ left / np.sqrt(values * n)
        floor = max(shrinkage, 1e-3) * level  # as population.fit_shape: never a zero variance
        shrunk = (1.0 - shrinkage) * values + floor
        z = queries - centre
        projected = z @ vectors
        inside = np.einsum("ij,ij->i", projected, projected)
        outside = np.maximum(np.einsum("ij,ij->i", z, z) - inside, 0.0)
        out[:, k] = np.sqrt((projected * projected / shrunk).sum(axis=1) + outside / floor)
    return out


def nearest_members(
    queries: NDArray[np.float64], members: Members, k: int = 1
) -> NDArray[np.float64]:
    """Mean distance from each query to its ``k`` nearest members of each class, over D_k.

    A class-conditional k-nearest-neighbour score: unlike a distance to
    the centre, it follows a class that is not one blob (two styles of one
    ADL). Classes need ``max(k, 2)`` members; +inf against one with no spread.
    """
    k = check_positive_int(k, "k")
    queries, members = _check(queries, members, max(k, 2))
    out = np.empty((queries.shape[0], len(members)))
    for index, block in enumerate(members):
        spread = _mean_distance(block)
        if not spread > 0.0:
            out[:, index] = np.inf
            continue
        # direct differences: the expanded form loses precision near a member
        diff = queries[:, None, :] - block[None, :, :]
        distances = np.sqrt(np.einsum("nmd,nmd->nm", diff, diff))
        nearest = np.partition(distances, k - 1, axis=1)[:, :k] if k < block.shape[0] else distances
        out[:, index] = nearest.mean(axis=1) / spread
    return out


def subspace_residual(
    queries: NDArray[np.float64], members: Members, rank: int = 3
) -> NDArray[np.float64]:
    """Norm of each query's offset off each class's principal subspace, over the members' RMS.

    V holds the class's ``rank`` leading principal directions (at most
    dim - 1 and n - 2 of them, so the members keep a residual); the
    residual ``|z - V V' z|`` of z = q - C_k ignores any move along them,
    however large: what is left is the part of the offset in directions
    the class does not vary in (a new ADL, not an unusual performance of
    this one). Divided by the members' own RMS
    residual; +inf off a class with no residual at all (a line of 2 members).
    """
    rank = check_positive_int(rank, "rank")
    queries, members = _check(queries, members, 2)
    out = np.empty((queries.shape[0], len(members)))
    for index, block in enumerate(members):
        centre = block.mean(axis=0)
        centred = block - centre
        # at most dim - 1 and n - 2 directions: the members keep a residual to scale by
        kept = max(1, min(rank, block.shape[1] - 1, block.shape[0] - 2))
        vectors = np.linalg.svd(centred, full_matrices=False)[2][:kept].T  # (dim, r)
        member_residual = centred - centred @ vectors @ vectors.T
        rms = float(
            np.sqrt(np.einsum("ij,ij->", member_residual, member_residual) / block.shape[0])
        )
        z = queries - centre
        residual = z - z @ vectors @ vectors.T
        norm = np.sqrt(np.einsum("ij,ij->i", residual, residual))
        with np.errstate(divide="ignore", invalid="ignore"):
            out[:, index] = np.where(rms > 0.0, norm / rms, np.where(norm > 0.0, np.inf, 0.0))
    return out


def max_logit(logits: NDArray[np.float64]) -> NDArray[np.float64]:
    """-logit (N, K): a classifier head's nonconformity per (query, class).

    The row minimum is minus the maximum logit (Hendrycks et al. 2022's
    max-logit score of a query).
    """
    if logits.ndim != 2:
        raise ParameterError(f"logits must be (N, K); got shape {logits.shape}.", logits.shape)
    return -np.asarray(logits, dtype=np.float64)


def energy(logits: NDArray[np.float64], temperature: float = 1.0) -> NDArray[np.float64]:
    """The free energy -T log sum_j exp(logit_j / T) of each query (N,) (Liu et al. 2020).

    Lower is more like some known class; always at most minus the maximum
    logit, and equal to it as T -> 0. Computed stably (shifted by the max).
    """
    if logits.ndim != 2:
        raise ParameterError(f"logits must be (N, K); got shape {logits.shape}.", logits.shape)
    if not temperature > 0.0:
        raise ParameterError(f"temperature must be > 0; got {temperature!r}.", temperature)
    scaled = np.asarray(logits, dtype=np.float64) / temperature
    top = scaled.max(axis=1)
    result: NDArray[np.float64] = -temperature * (
        top + np.log(np.exp(scaled - top[:, None]).sum(axis=1))
    )
    return result


@dataclass(frozen=True)
class Mahalanobis:
    """:func:`mahalanobis` as a :class:`Nonconformity`."""

    name: str = "mahalanobis"

    def scores(self, queries: NDArray[np.float64], members: Members) -> NDArray[np.float64]:
        return mahalanobis(queries, members)


@dataclass(frozen=True)
class NearestMembers:
    """:func:`nearest_members` with ``k`` as a :class:`Nonconformity`."""

    k: int = 1
    name: str = "nearest_members"

    def scores(self, queries: NDArray[np.float64], members: Members) -> NDArray[np.float64]:
        return nearest_members(queries, members, self.k)


@dataclass(frozen=True)
class SubspaceResidual:
    """:func:`subspace_residual` with ``rank`` as a :class:`Nonconformity`."""

    rank: int = 3
    name: str = "subspace_residual"

    def scores(self, queries: NDArray[np.float64], members: Members) -> NDArray[np.float64]:
        return subspace_residual(queries, members, self.rank)


@dataclass(frozen=True)
class ClassifierHead:
    """An encoder's classifier head as a rule: :func:`max_logit` (``kind="max_logit"``)
    or :func:`energy` (``kind="energy"``) of ``logits(queries)``.

    ``logits`` maps embeddings (N, dim), as the tracker receives them, to
    the head's logits (N, len(labels)) (numpy in, numpy out:
    :meth:`adlstate_models.POVNetEncoder.head_rule` builds one from a trained model);
    ``labels`` names the head's classes in column order. It scores a class
    by its label, not by its members (``needs_labels``: the tracker passes
    ``labels=``), so its calibration is the head's scores of the seed's
    members: valid for new performances only if the head was not trained
    on those very members (a head is surer of what it learnt from). A
    class the head does not know (a user's own, named later) scores +inf:
    every performance nearest to it is unusual.
    """

    logits: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    labels: tuple[str, ...]
    kind: str = "max_logit"
    temperature: float = 1.0
    needs_labels: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if self.kind not in ("max_logit", "energy"):
            raise ParameterError(
                f"kind must be 'max_logit' or 'energy'; got {self.kind!r}.", self.kind
            )
        if not self.temperature > 0.0:
            raise ParameterError(
                f"temperature must be > 0; got {self.temperature!r}.", self.temperature
            )
        if not self.labels or len(set(self.labels)) != len(self.labels):
            raise ParameterError(
                f"labels must name each of the head's classes once; got {self.labels!r}.",
                self.labels,
            )

    @property
    def name(self) -> str:
        return self.kind

    def scores(
        self,
        queries: NDArray[np.float64],
        members: Members,
        labels: Sequence[str] | None = None,
    ) -> NDArray[np.float64]:
        """Nonconformity (N, K) of each query against the classes named ``labels``
        (``members`` is not read)."""
        if labels is None:
            raise ParameterError(
                "A classifier head scores classes by label: pass labels=.", self.labels
            )
        if queries.ndim != 2:
            raise ParameterError(
                f"queries must be (N, dim); got shape {queries.shape}.", queries.shape
            )
        logits = np.asarray(self.logits(queries), dtype=np.float64)
        if logits.shape != (queries.shape[0], len(self.labels)):
            raise ParameterError(
                f"the head's logits must be ({queries.shape[0]}, {len(self.labels)}), one "
                f"column per label; got shape {logits.shape}.",
                logits.shape,
            )
        if self.kind == "energy":
            per_class = np.repeat(energy(logits, self.temperature)[:, None], len(self.labels), 1)
        else:
            per_class = max_logit(logits)
        column = {label: index for index, label in enumerate(self.labels)}
        out = np.full((queries.shape[0], len(labels)), np.inf)
        for j, label in enumerate(labels):
            if label in column:
                out[:, j] = per_class[:, column[label]]
        return out


def class_scores(
    rule: Nonconformity, queries: NDArray[np.float64], members: NDArray[np.float64], label: str
) -> NDArray[np.float64]:
    """The rule's nonconformity (N,) of ``queries`` against one class: its
    ``members`` (n, dim), named ``label`` for a rule that scores by label."""
    if getattr(rule, "needs_labels", False):
        return rule.scores(queries, [members], labels=[label])[:, 0]  # type: ignore[call-arg]
    return rule.scores(queries, [members])[:, 0]


#: Folds of :func:`cross_fitted_scores`.
CALIBRATION_FOLDS = 10


def cross_fitted_scores(
    rule: Nonconformity,
    members: NDArray[np.float64],
    folds: int = CALIBRATION_FOLDS,
    label: str | None = None,
) -> NDArray[np.float64]:
    """A rule's calibration scores of one class (n,), sorted: each member scored
    against the class without its fold.

    Member i goes to fold ``i % folds`` (deterministic: a reopened store
    calibrates as the writer did). A member scored against a class that
    contains it would look more typical than a new performance does; held out,
    it is exchangeable with one, so a conformal threshold of these scores
    bounds the rule's false-alarm rate as for r. Needs enough members that
    every fold's complement satisfies the rule (2 for the geometric rules).
    A rule that scores by label (``needs_labels``) does not read members:
    each member is scored once against ``label``, no folds.
    """
    if getattr(rule, "needs_labels", False):
        if label is None:
            raise ParameterError(f"rule {rule.name!r} scores by label: pass label=.", rule.name)
        return np.sort(class_scores(rule, members, members, label))
    n = members.shape[0]
    return cross_fit(
        members, np.arange(n) % min(folds, n), lambda held, rest: rule.scores(held, [rest])[:, 0]
    )
