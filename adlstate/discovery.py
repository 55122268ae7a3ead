"""Discovery of new ADLs among performances flagged unseen.

A user's unseen performances form a pool; :func:`cluster` groups it with
Ward's hierarchical clustering (scipy) and picks the number of groups by
the mean silhouette width. A pool with no clear structure (best mean
silhouette below ``min_silhouette``) is one group. Groups smaller than
``min_size`` are left in the pool as noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import pdist, squareform

__all__ = ["Candidate", "cluster"]


@dataclass(frozen=True)
class Candidate:
    """A candidate new ADL: a group of a user's unseen performances.

    Attributes
    ----------
    index:
        Position in the list :meth:`~adlstate.Tracker.discover` returned.
    size:
        Number of performances.
    observation_ids:
        Their ids, oldest first.
    representatives:
        Up to five ids nearest the group's centroid, nearest first.
    centroid:
        The group's mean embedding, (dim,).
    mean_distance:
        The group's D (eq. 8 applied to the group).
    nearest_known:
        The known ADL whose centroid is nearest, and that distance in units
        of ``mean_distance``.
    """

    index: int
    size: int
    observation_ids: tuple[int, ...]
    representatives: tuple[int, ...]
    centroid: NDArray[np.float64]
    mean_distance: float
    nearest_known: tuple[str, float] | None


def _silhouette(distances: NDArray[np.float64], assignment: NDArray[np.intp]) -> float:
    groups = np.unique(assignment)
    if groups.shape[0] < 2:
        return -1.0
    n = assignment.shape[0]
    mean_to = np.stack([distances[:, assignment == g].mean(axis=1) for g in groups], axis=1)
    own = np.searchsorted(groups, assignment)
    sizes = np.bincount(own)
    # a point's mean distance to its own group excludes itself
    within = mean_to[np.arange(n), own] * sizes[own] / np.maximum(sizes[own] - 1, 1)
    mean_to[np.arange(n), own] = np.inf
    nearest_other = mean_to.min(axis=1)
    widths = (nearest_other - within) / np.maximum(np.maximum(within, nearest_other), 1e-300)
    widths[sizes[own] == 1] = 0.0
    return float(widths.mean())


def cluster(
    embeddings: NDArray[np.float64],
    *,
    max_groups: int = 10,
    min_silhouette: float = 0.25,
) -> NDArray[np.intp]:
    """Group assignment (N,) of a pool of embeddings (N, dim), groups 0, 1, ...

    Deterministic. N of 0 gives an empty assignment, N < 4 one group.
    """
    n = embeddings.shape[0]
    if n < 4:
        return np.zeros(n, dtype=np.intp)
    tree = linkage(embeddings, method="ward")
    distances = squareform(pdist(embeddings))
    best, best_width = np.zeros(n, dtype=np.intp), min_silhouette
    for groups in range(2, min(max_groups, n - 1) + 1):
        assignment = fcluster(tree, groups, criterion="maxclust").astype(np.intp) - 1
        width = _silhouette(distances, assignment)
        if width > best_width:
            best, best_width = assignment, width
    return best
