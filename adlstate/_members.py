"""Exact running statistics of one class of embeddings.

The centroid (eq. 5) is a running sum. The mean distance to the centroid
D_k (eq. 8) is not decomposable: every distance changes when the centroid
moves. It is recomputed lazily, only when asked after a change, in one
pass over the members using cached squared norms:

    ||y - c||^2 = ||y||^2 - 2 y.c + ||c||^2,

one matrix-vector product, which reads each member once (the memory-read
floor). That expansion loses precision when ||y - c|| is small against
||y|| and ||c||, so

* members are stored relative to an anchor near the centroid (the first
  member, then the centroid itself each time the buffer grows), which keeps
  ||y|| and ||c|| of the order of the class's spread, not of its offset
  from the origin; and
* any member whose expanded distance falls below ``_RECHECK`` times
  ``||y||^2 + ||c||^2`` is recomputed by direct subtraction. Above that
  bound the expansion's relative error is at most about
  ``2 (dim + 3) eps / _RECHECK`` (3e-11 for dim = 128).

The variance var_k (mean squared distance) falls out of the same pass.

The stored state is canonical: it depends only on the sequence of members,
not on how they were batched into calls. The buffer grows (and re-anchors)
at the same counts whether members come one by one or in blocks, and the
running sum adds rows strictly in order. So a class rebuilt from a log of
its members is bit-identical to the one that wrote the log, and decides
exactly as it would have.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

_RECHECK = 1e-3
_INITIAL_CAPACITY = 8


class ClassMembers:
    """The members of one class and their exact statistics (float64)."""

    __slots__ = (
        "_anchor",
        "_centred",
        "_sq_norms",
        "_stats",
        "_sum",
        "_summary",
        "cache",
        "count",
        "dim",
        "frozen",
    )  # fmt: skip

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.count = 0
        self._anchor = np.zeros(dim)
        self._centred = np.empty((0, dim))
        self._sq_norms = np.empty(0)
        self._sum = np.zeros(dim)
        self._stats: tuple[float, float] | None = None
        #: Derived values of scoring rules, emptied whenever the class changes.
        self.cache: dict[str, Any] = {}
        #: Set when the class is shared (a population class seen by many users).
        self.frozen = False
        # (count, centroid) of a class known only by its stored statistics.
        self._summary: tuple[int, NDArray[np.float64]] | None = None

    @classmethod
    def from_summary(
        cls, count: int, centroid: NDArray[np.float64], mean_distance: float, variance: float
    ) -> ClassMembers:
        """A class known by its statistics alone, until :meth:`load` gives its members.

        It scores like the class it summarises; it cannot take new members.
        """
        summary = cls(centroid.shape[0])
        summary.count = count
        summary._summary = (count, centroid.copy())
        summary._stats = (mean_distance, variance)
        return summary

    @property
    def loaded(self) -> bool:
        """False for a summary whose members have not been given."""
        return self._summary is None

    def _grow(self) -> None:
        capacity = max(_INITIAL_CAPACITY, 2 * self._centred.shape[0])
        centred = np.empty((capacity, self.dim))
        sq_norms = np.empty(capacity)
        if self.count:
            # Re-anchor on the centroid while copying anyway: keeps ||y|| of
            # the order of the spread as the class drifts, at amortised O(dim).
            shift = self._sum / self.count
            np.subtract(self._centred[: self.count], shift, out=centred[: self.count])
            self._anchor = self._anchor + shift
            live = centred[: self.count]
            sq_norms[: self.count] = np.einsum("ij,ij->i", live, live)
            self._sum = live.sum(axis=0)
        self._centred = centred
        self._sq_norms = sq_norms

    def add_many(self, embeddings: NDArray[np.float64]) -> None:
        """Append (n, dim) float64 rows."""
        if self.frozen or self._summary is not None:
            raise RuntimeError("a shared or summary class cannot be modified")
        if embeddings.shape[0] == 0:
            return
        if self.count == 0:
            self._anchor = embeddings[0].copy()
        start = 0
        while start < embeddings.shape[0]:
            if self.count == self._centred.shape[0]:
                self._grow()
            stop = start + min(self._centred.shape[0] - self.count, embeddings.shape[0] - start)
            n = stop - start
            rows = self._centred[self.count : self.count + n]
            np.subtract(embeddings[start:stop], self._anchor, out=rows)
            self._sq_norms[self.count : self.count + n] = np.einsum("ij,ij->i", rows, rows)
            # Strictly in order, as one-by-one adds would: a sum over axis 0 of
            # (running sum, rows...) accumulates row after row.
            self._sum = np.concatenate([self._sum[None, :], rows]).sum(axis=0)
            self.count += n
            start = stop
        self._stats = None
        self.cache.clear()

    def add(self, embedding: NDArray[np.float64]) -> None:
        """Append one (dim,) float64 row."""
        if self.frozen or self._summary is not None:
            raise RuntimeError("a shared or summary class cannot be modified")
        if self.count == 0:
            self._anchor = embedding.copy()
        if self.count == self._centred.shape[0]:
            self._grow()
        row = self._centred[self.count]
        np.subtract(embedding, self._anchor, out=row)
        self._sq_norms[self.count] = np.einsum("ij,ij->i", row[None, :], row[None, :])[0]
        self._sum = self._sum + row
        self.count += 1
        self._stats = None
        self.cache.clear()

    def centroid(self) -> NDArray[np.float64]:
        """Eq. 5: the mean of the members, shape (dim,)."""
        if self._summary is not None:
            return self._summary[1]
        return self._anchor + self._sum / self.count

    def members(self) -> NDArray[np.float64]:
        """A fresh (count, dim) array of the members (order of insertion)."""
        if self._summary is not None:
            raise RuntimeError("the members of a summary class are not loaded")
        return self._centred[: self.count] + self._anchor

    def _distances_squared(self) -> NDArray[np.float64]:
        live = self._centred[: self.count]
        offset = self._sum / self.count
        offset_sq = float(offset @ offset)
        squared = self._sq_norms[: self.count] - 2.0 * (live @ offset) + offset_sq
        unsure = squared < _RECHECK * (self._sq_norms[: self.count] + offset_sq)
        if unsure.any():
            diff = live[unsure] - offset
            squared[unsure] = np.einsum("ij,ij->i", diff, diff)
        return np.maximum(squared, 0.0, out=squared)

    def statistics(self) -> tuple[float, float]:
        """``(D_k, var_k)``: mean distance (eq. 8) and mean squared distance."""
        if self._stats is None:
            squared = self._distances_squared()
            # np.mean's own arithmetic (one add.reduce, one division), without
            # its per-call overhead: the same bits
            count = squared.shape[0]
            self._stats = (
                float(np.add.reduce(np.sqrt(squared))) / count,
                float(np.add.reduce(squared)) / count,
            )
        return self._stats
