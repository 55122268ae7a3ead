"""Exact nearest-centroid search (eq. 7), by numpy or by faiss.

Both backends return the same class: the centroid at the smallest exact
float64 distance, the lowest class index on an exact tie. Each first ranks
the classes by a fast expanded distance ``||q||^2 - 2 q.c + ||c||^2``, then
recomputes the exact distance by direct subtraction for every class whose
expanded distance could still be the minimum given a bound on its rounding
error. The returned squared distance is the expanded one where that is
accurate to better than ``2 (dim + 3) eps / _RECHECK`` relative, and the
direct one elsewhere (a query close to its centroid compared with their
norms).

* numpy: float64 GEMV/GEMM against the centroid matrix with cached squared
  norms, over row chunks small enough to stay in cache.
* faiss: ``IndexFlatL2`` over float32 centroids returns the top candidates;
  the answer is certified when the first excluded candidate is further than
  the best exact distance by more than float32 rounding could explain, and
  the query falls back to numpy when it is not.

Callers pass coordinates relative to an anchor near the data so that
rounding scales with the spread of the centroids, not with their offset.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

# Rounding bounds of the expanded distance, as multiples of (||q||^2 +
# max ||c||^2). Generous worst-case constants: a looser bound only sends more
# candidates to the exact recheck, never changes the answer.
_EPS64 = float(np.finfo(np.float64).eps)
_EPS32 = float(np.finfo(np.float32).eps)
_RECHECK = 1e-3
_FAISS_CANDIDATES = 4
# Rows per chunk: the chunk and its (rows x classes) distances stay in cache.
_CHUNK_CELLS = 1 << 18


def exact_squared_distances(
    queries: NDArray[np.float64], centroids: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Row-wise ``||queries[i] - centroids[i]||^2`` by direct subtraction."""
    diff = queries - centroids
    squared: NDArray[np.float64] = np.einsum("ij,ij->i", diff, diff)
    return squared


def _resolve(
    queries: NDArray[np.float64],
    centroids: NDArray[np.float64],
    candidates: NDArray[np.bool_],
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Exact argmin over the candidate classes of each query row, (N, K) mask."""
    rows, cols = np.nonzero(candidates)
    return _resolve_pairs(queries, centroids, rows, cols)


def _resolve_pairs(
    queries: NDArray[np.float64],
    centroids: NDArray[np.float64],
    rows: NDArray[np.intp],
    cols: NDArray[np.intp],
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Exact argmin over candidate (row, class) pairs; every row has one at least."""
    exact = exact_squared_distances(queries[rows], centroids[cols])
    n = queries.shape[0]
    # Sort by (row, distance, class index): the first entry per row wins.
    order = np.lexsort((cols, exact, rows))
    rows, cols, exact = rows[order], cols[order], exact[order]
    first = np.ones(rows.shape[0], dtype=bool)
    first[1:] = rows[1:] != rows[:-1]
    winner = np.empty(n, dtype=np.intp)
    best = np.empty(n)
    winner[rows[first]] = cols[first]
    best[rows[first]] = exact[first]
    return winner, best


def _slack(dim: int, query_sq: NDArray[np.float64] | float, centroid_sq_max: float) -> object:
    return 8.0 * (dim + 3) * _EPS64 * (query_sq + centroid_sq_max)


def numpy_nearest(
    queries: NDArray[np.float64],
    centroids: NDArray[np.float64],
    centroid_sq: NDArray[np.float64],
    anchor: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Nearest centroid of each (N, d) query: (class index, squared distance).

    With ``anchor``, queries are absolute and centroids relative to it.
    """
    n, dim = queries.shape
    winner = np.empty(n, dtype=np.intp)
    best = np.empty(n)
    centroid_sq_max = float(centroid_sq.max())
    step = max(1, _CHUNK_CELLS // max(dim, centroids.shape[0]))
    buffer = np.empty((min(step, n), dim)) if anchor is not None else None
    for start in range(0, n, step):
        stop = min(start + step, n)
        if buffer is None or anchor is None:
            chunk = queries[start:stop]
        else:
            chunk = buffer[: stop - start]
            np.subtract(queries[start:stop], anchor, out=chunk)
        query_sq = np.einsum("ij,ij->i", chunk, chunk)
        expanded = chunk @ centroids.T
        expanded *= -2.0
        expanded += centroid_sq
        expanded += query_sq[:, None]
        index = expanded.argmin(axis=1)
        nearest = np.take_along_axis(expanded, index[:, None], axis=1)[:, 0]
        slack = _slack(dim, query_sq, centroid_sq_max)
        close = expanded <= (nearest + 2.0 * slack)[:, None]  # type: ignore[operator]
        ambiguous = np.count_nonzero(close, axis=1) > 1
        unsure = ambiguous | (nearest < _RECHECK * (query_sq + centroid_sq[index]))
        if unsure.any():
            rows = np.flatnonzero(unsure)
            # an unambiguous row's only candidate is its winner: recomputed exactly
            index[rows], nearest[rows] = _resolve(chunk[rows], centroids, close[rows])
        winner[start:stop] = index
        best[start:stop] = np.maximum(nearest, 0.0)
    return winner, best


def numpy_nearest_one(
    query: NDArray[np.float64],
    query_sq: float,
    centroids: NDArray[np.float64],
    centroid_half_sq: NDArray[np.float64],
    centroid_sq_max: float,
) -> tuple[int, float]:
    """:func:`numpy_nearest` for one (d,) query relative to the anchor.

    Takes ``||query||^2`` and half the centroids' squared norms, which
    leaves one GEMV and one subtraction before the argmin.
    """
    half = centroid_half_sq - centroids @ query
    winner = int(half.argmin())
    nearest = float(half[winner])
    slack = 4.0 * (query.shape[0] + 3) * _EPS64 * (query_sq + centroid_sq_max)
    half[winner] = np.inf
    if float(half[half.argmin()]) <= nearest + 2.0 * slack:
        half[winner] = nearest
        close = half <= nearest + 2.0 * slack
        index, exact = _resolve(query[None, :], centroids, close[None, :])
        return int(index[0]), float(exact[0])
    squared = 2.0 * nearest + query_sq
    centroid_sq = centroid_half_sq
    if squared < _RECHECK * (query_sq + 2.0 * float(centroid_sq[winner])):
        diff = query - centroids[winner]
        squared = float(diff @ diff)
    return winner, max(squared, 0.0)


class FaissIndex:
    """A float32 ``IndexFlatL2`` over the centroids, rebuilt when they change."""

    def __init__(self, dim: int) -> None:
        import faiss

        self._index = faiss.IndexFlatL2(dim)
        self._stale = True

    def invalidate(self) -> None:
        """Mark the index out of date; it is rebuilt at the next search."""
        self._stale = True

    def search(
        self,
        queries: NDArray[np.float64],
        centroids: NDArray[np.float64],
        centroid_sq: NDArray[np.float64],
    ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """As :func:`numpy_nearest`, for (N, d) queries relative to the anchor."""
        if self._stale:
            self._index.reset()
            self._index.add(np.ascontiguousarray(centroids, dtype=np.float32))
            self._stale = False
        n_classes = centroids.shape[0]
        k = min(_FAISS_CANDIDATES, n_classes)
        approx, found = self._index.search(np.ascontiguousarray(queries, dtype=np.float32), k)
        query_sq = np.einsum("ij,ij->i", queries, queries)
        rows = np.repeat(np.arange(queries.shape[0]), k)
        winner, best = _resolve_pairs(queries, centroids, rows, found.ravel().astype(np.intp))
        if k == n_classes:
            return winner, best
        # Everything faiss left out is at least approx[:, -1] in float32; it
        # cannot beat the best exact distance if that gap exceeds rounding.
        slack = 64.0 * (queries.shape[1] + 3) * _EPS32 * (query_sq + centroid_sq.max())
        uncertain = approx[:, -1] - slack <= best + slack
        if uncertain.any():
            redo = np.flatnonzero(uncertain)
            winner[redo], best[redo] = numpy_nearest(queries[redo], centroids, centroid_sq)
        return winner, best


def nearest_points(
    points: NDArray[np.float32], query: NDArray[np.float32], k: int
) -> list[tuple[int, float]]:
    """The ``k`` rows of ``points`` nearest to ``query`` (1, d), nearest first,
    as ``(row, squared distance)``: an exact search (faiss ``IndexFlatL2``) in
    float32, the precision points are stored in; equal distances go to the
    lower row."""
    import faiss

    index = faiss.IndexFlatL2(points.shape[1])
    index.add(np.ascontiguousarray(points, dtype=np.float32))
    found_distances, found = index.search(np.ascontiguousarray(query, dtype=np.float32), k)
    # faiss breaks ties arbitrarily; order them by row for a stable answer
    pairs = sorted(zip(found_distances[0].tolist(), found[0].tolist(), strict=True))
    return [(row, max(distance, 0.0)) for distance, row in pairs if row >= 0]
