"""Running statistics of one class of embeddings, at a cost flat in its size.

The centroid (eq. 5) is a running sum, added strictly in order. The mean
distance to the centroid D_k (eq. 8) is not decomposable: every distance
changes when the centroid moves. Two regimes share one :meth:`update`:

* Below ``_TRACK_FROM`` members, D_k and var_k are exact: recomputed
  lazily, only when asked after a change, in one pass over the members.
* From ``_TRACK_FROM`` members on, a full pass fixes a *pivot* p (the
  centroid then) and exact sums over the members of a_i = ||y_i - p||,
  a_i^2, the unit vectors u_i = (y_i - p) / a_i and 1 / a_i. A new member
  adds its own exact terms, O(dim). With Delta = c - p the centroid's
  movement since the pass, d = ||Delta||, convexity of the norm gives

      sum_i ||y_i - c|| = sum_i a_i - (sum_i u_i) . Delta + g,   g >= 0,

  and the gap g_i of member i is at most d^2 / (2 (a_i - d)), or 2 d for a
  member within ``_NEAR`` D_k of the pivot. So g lies in [0, G] with
  G = d^2 H / (2 (1 - d / rho)) + 2 d N_near (H the sum of 1 / a_i beyond
  rho = ``_NEAR`` D_k, N_near the members within). D_k is the first-order
  sum plus G / 2, off by at most G / 2; whenever G / 2 could exceed
  ``_TOLERANCE`` of it, a full pass is taken at once, after that member.
  The centroid moves O(D_k / n) per member, so passes come every O(n)
  adds or more (O(n^2) for a stationary class), and the amortised cost
  per add is flat in n. var_k is exact by the parallel-axis identity:
  mean a_i^2 - d^2. One row (observe's case) takes the same operations in
  the same order with its scalars as Python floats, without the block's
  running sums and searches; a block looks ahead about as many rows as
  passes are apart, as rows after a due pass are recomputed after it.

So D_k is within a relative error of ``_TOLERANCE`` (9e-7) of eq. 8, plus
float64 rounding of the sums (about n eps), together under 1e-6; var_k and
the centroid are exact up to rounding.

A *windowed* class (``window`` W, at most :data:`MAX_WINDOW`) is its last W
members: the oldest leaves as each new one comes. Its statistics are eq. 5
and eq. 8 over the window, computed from scratch when asked after a
change (one pass over at most W members, as the exact regime's), so they
depend only on the W members in order: a class rebuilt from the last W
members of the log is bit-identical to the one that wrote it, whatever
came before them.

A full pass uses cached squared norms,

    ||y - c||^2 = ||y||^2 - 2 y.c + ||c||^2,

one matrix-vector product (numpy's own loop, not BLAS: the same bits
whatever BLAS's threads, and no wait on them on a busy machine). That
expansion loses precision when ||y - c|| is small against ||y|| and ||c||,
so members are stored relative to an anchor near the centroid (the first
member, then the centroid each time the buffer grows; a tracked class takes
a full pass there too), and any member whose expanded distance falls below
``_RECHECK`` times ``||y||^2 + ||c||^2`` is recomputed by direct
subtraction (relative error then at most about ``2 (dim + 3) eps /
_RECHECK``, 3e-11 for dim = 128).

The stored state is canonical: it depends only on the sequence of members,
not on how they were batched into calls. The buffer grows (and re-anchors)
at the same counts whether members come one by one or in blocks, running
sums add rows strictly in order, and passes are taken after the same
members. So a class rebuilt from a log of its members is bit-identical to
the one that wrote the log, and decides exactly as it would have.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

_RECHECK = 1e-3
_INITIAL_CAPACITY = 8
#: Members from which the statistics are tracked rather than recomputed.
_TRACK_FROM = 1024
#: The largest relative gap allowed between the tracked D_k and eq. 8.
_TOLERANCE = 9e-7
#: Members nearer the pivot than this fraction of D_k get the crude bound.
_NEAR = 1.0 / 16.0
_MAX_LOOKAHEAD = 256
_MIN_LOOKAHEAD = 8
#: The largest window a class may keep: its statistics cost one pass over it per change.
MAX_WINDOW = _TRACK_FROM


def _accumulate(start: Any, terms: NDArray[np.float64]) -> NDArray[np.float64]:
    """Running sums ``start + terms[0], ... + terms[i]``, added in order (1-d or 2-d)."""
    if terms.shape[0] == 1:  # the same one addition, without the stacking
        return start + terms  # type: ignore[no-any-return]
    stacked = np.concatenate([np.asarray(start, dtype=np.float64)[None], terms])
    return np.add.accumulate(stacked, axis=0)[1:]


def _row_dots(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row-wise dot products of two (n, dim) arrays."""
    dots: NDArray[np.float64] = np.einsum("ij,ij->i", a, b)
    return dots


def _half_gap(moved: Any, moved_sq: Any, inv_sum: Any, near_count: Any, radius: float) -> Any:
    """G / 2 of the module docstring: half the bound on the first-order gap.

    ``moved`` < ``radius`` / 2 is assumed (a pass is due otherwise).
    """
    if radius == 0.0:
        return moved * near_count
    return moved_sq * inv_sum / (4.0 * (1.0 - moved / radius)) + moved * near_count


class ClassMembers:
    """The members of one class and their statistics (float64)."""

    __slots__ = (
        "_anchor",
        "_centred",
        "_dist_sum",
        "_inv_sum",
        "_mean",
        "_near_count",
        "_near_radius",
        "_pivot",
        "_sq_norms",
        "_sq_sum",
        "_start",
        "_stats",
        "_sum",
        "_summary",
        "_unit_sum",
        "cache",
        "count",
        "dim",
        "frozen",
        "window",
    )  # fmt: skip

    def __init__(self, dim: int, window: int | None = None) -> None:
        self.dim = dim
        #: The number of latest members kept (None: every member).
        self.window = window
        self.count = 0
        # A windowed class: its members are rows [_start, _start + count) of
        # _centred, absolute (no anchor), oldest first; _mean caches eq. 5.
        self._start = 0
        self._mean: NDArray[np.float64] | None = None
        self._anchor = np.zeros(dim)
        self._centred = np.empty((0, dim))
        self._sq_norms = np.empty(0)
        self._sum = np.zeros(dim)
        self._stats: tuple[float, float] | None = None
        # The tracked regime (see the module docstring); None below it.
        self._pivot: NDArray[np.float64] | None = None
        self._dist_sum = 0.0
        self._sq_sum = 0.0
        self._unit_sum = np.zeros(dim)
        self._inv_sum = 0.0
        self._near_count = 0
        self._near_radius = 0.0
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
        """A class known by its statistics alone, until its members are given.

        It scores like the class it summarises; it cannot take new members.
        """
        summary = cls(centroid.shape[0])
        summary.count = count
        summary._summary = (count, centroid.copy())
        summary._stats = (mean_distance, variance)
        return summary

    def copy(self) -> ClassMembers:
        """An independent class of the same members and statistics, bit for bit
        (not frozen; derived values in :attr:`cache` are recomputed)."""
        twin = ClassMembers.__new__(ClassMembers)
        for name in self.__slots__:
            value = getattr(self, name)
            setattr(twin, name, value.copy() if isinstance(value, np.ndarray) else value)
        if self._summary is not None:
            twin._summary = (self._summary[0], self._summary[1].copy())
        twin.cache = {}
        twin.frozen = False
        return twin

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
        if self._pivot is not None:
            self._full_pass()

    def update(self, embeddings: NDArray[np.float64]) -> ClassMembers:
        """Append (n, dim) float64 rows in order; one row is a batch of one."""
        if self.frozen or self._summary is not None:
            raise RuntimeError("a shared or summary class cannot be modified")
        if embeddings.shape[0] == 0:
            return self
        if self.window is not None:
            self._append_window(embeddings)
            self._stats = self._mean = None
            self.cache.clear()
            return self
        if self.count == 0:
            self._anchor = embeddings[0].copy()
        if embeddings.shape[0] == 1 and self._pivot is not None:
            # The observe path: the general loop's arithmetic for one row, in floats.
            if self.count == self._centred.shape[0]:
                self._grow()
            self._append_tracked_one(embeddings)
            self._stats = None
            self.cache.clear()
            return self
        start = 0
        while start < embeddings.shape[0]:
            if self.count == self._centred.shape[0]:
                self._grow()
            room = min(self._centred.shape[0] - self.count, embeddings.shape[0] - start)
            if self._pivot is None:
                taken = min(room, _TRACK_FROM - self.count)
                self._append_exact(embeddings[start : start + taken])
                if self.count == _TRACK_FROM:
                    self._full_pass()
            else:
                # Rows after a due pass are computed for nothing: look ahead about
                # as far as passes are apart (they grow apart with the class).
                ahead = min(room, _MAX_LOOKAHEAD, max(_MIN_LOOKAHEAD, self.count // 64))
                taken = self._append_tracked(embeddings[start : start + ahead])
            start += taken
        self._stats = None
        self.cache.clear()
        return self

    def add_many(self, embeddings: NDArray[np.float64]) -> None:
        """Append (n, dim) float64 rows: :meth:`update`."""
        self.update(embeddings)

    def add(self, embedding: NDArray[np.float64]) -> None:
        """Append one (dim,) float64 row: :meth:`update` of a batch of one."""
        self.update(embedding[None, :])

    def _append_window(self, embeddings: NDArray[np.float64]) -> None:
        """Append rows, keeping the last ``window`` members (oldest first)."""
        assert self.window is not None
        rows = embeddings[-self.window :]
        n = rows.shape[0]
        kept = min(self.count, self.window - n)
        stop = self._start + self.count
        if stop + n > self._centred.shape[0]:
            # Move the kept members to the front of a buffer of twice what the
            # window will hold (at most 2W): a copy every ~W members, O(dim) each.
            capacity = max(_INITIAL_CAPACITY, 2 * (kept + n))
            buffer = np.empty((capacity, self.dim))
            buffer[:kept] = self._centred[stop - kept : stop]
            self._centred, stop = buffer, kept
        self._start = stop - kept
        self._centred[stop : stop + n] = rows
        self.count = kept + n

    def _window_members(self) -> NDArray[np.float64]:
        return self._centred[self._start : self._start + self.count]

    def _append_exact(self, embeddings: NDArray[np.float64]) -> None:
        n = embeddings.shape[0]
        rows = self._centred[self.count : self.count + n]
        np.subtract(embeddings, self._anchor, out=rows)
        self._sq_norms[self.count : self.count + n] = _row_dots(rows, rows)
        self._sum = _accumulate(self._sum, rows)[-1]
        self.count += n

    def _append_tracked(self, embeddings: NDArray[np.float64]) -> int:
        """Append rows up to and including the first after which a pass is due.

        Returns how many rows were taken. Every quantity is computed row by
        row in order, so the result does not depend on how many rows came.
        """
        assert self._pivot is not None
        pivot = self._pivot
        rows = embeddings - self._anchor
        diffs = rows - pivot
        squared = _row_dots(diffs, diffs)
        distances = np.sqrt(squared)
        inverse = np.divide(1.0, distances, out=np.zeros_like(distances), where=distances > 0)
        near = distances <= self._near_radius
        sums = _accumulate(self._sum, rows)
        dist_sums = _accumulate(self._dist_sum, distances)
        sq_sums = _accumulate(self._sq_sum, squared)
        unit_sums = _accumulate(self._unit_sum, diffs * inverse[:, None])
        inv_sums = _accumulate(self._inv_sum, np.where(near, 0.0, inverse))
        near_counts = self._near_count + np.cumsum(near)
        counts = self.count + np.arange(1, rows.shape[0] + 1, dtype=np.float64)
        movement = sums / counts[:, None] - pivot
        moved_sq = _row_dots(movement, movement)
        moved = np.sqrt(moved_sq)
        far = 2.0 * moved > self._near_radius
        half_gap = _half_gap(moved, moved_sq, inv_sums, near_counts, self._near_radius)
        estimate = dist_sums - _row_dots(unit_sums, movement) + half_gap
        due = np.flatnonzero(far | (half_gap > _TOLERANCE * estimate))
        taken = int(due[0]) + 1 if due.size else rows.shape[0]
        last = taken - 1
        self._centred[self.count : self.count + taken] = rows[:taken]
        self._sq_norms[self.count : self.count + taken] = _row_dots(rows[:taken], rows[:taken])
        self._sum = sums[last]
        self._dist_sum = float(dist_sums[last])
        self._sq_sum = float(sq_sums[last])
        self._unit_sum = unit_sums[last]
        self._inv_sum = float(inv_sums[last])
        self._near_count = int(near_counts[last])
        self.count += taken
        if due.size:
            self._full_pass()
        return taken

    def _append_tracked_one(self, embedding: NDArray[np.float64]) -> None:
        """:meth:`_append_tracked` of one row (1, dim), with the same operations in
        the same order (scalars as Python floats: the same IEEE arithmetic), so the
        state is bit-identical to the general path's; without its running sums,
        masks and searches over a block."""
        assert self._pivot is not None
        pivot = self._pivot
        rows = embedding - self._anchor
        diffs = rows - pivot
        squared = float(_row_dots(diffs, diffs)[0])
        distance = math.sqrt(squared)
        inverse = 1.0 / distance if distance > 0.0 else 0.0
        near = distance <= self._near_radius
        total = self._sum + rows[0]
        dist_sum = self._dist_sum + distance
        unit_sum = self._unit_sum + diffs[0] * inverse
        inv_sum = self._inv_sum + (0.0 if near else inverse)
        near_count = self._near_count + near
        movement = (total / float(self.count + 1) - pivot)[None]
        moved_sq = float(_row_dots(movement, movement)[0])
        moved = math.sqrt(moved_sq)
        due = 2.0 * moved > self._near_radius
        if not due:  # _half_gap's assumption holds (Python floats would divide by zero)
            half_gap = _half_gap(moved, moved_sq, inv_sum, near_count, self._near_radius)
            estimate = dist_sum - float(_row_dots(unit_sum[None], movement)[0]) + half_gap
            due = half_gap > _TOLERANCE * estimate
        self._centred[self.count] = rows[0]
        self._sq_norms[self.count] = _row_dots(rows, rows)[0]
        self._sum = total
        self._dist_sum = dist_sum
        self._sq_sum = self._sq_sum + squared
        self._unit_sum = unit_sum
        self._inv_sum = inv_sum
        self._near_count = near_count
        self.count += 1
        if due:
            self._full_pass()

    def _full_pass(self) -> None:
        """Fix the pivot at the centroid and every tracked sum exactly."""
        live = self._centred[: self.count]
        pivot = self._sum / self.count
        squared = self._distances_squared()
        distances = np.sqrt(squared)
        inverse = np.divide(1.0, distances, out=np.zeros_like(distances), where=distances > 0)
        self._pivot = pivot
        self._dist_sum = float(np.add.reduce(distances))
        self._sq_sum = float(np.add.reduce(squared))
        self._unit_sum = np.einsum("ij,i->j", live, inverse) - pivot * float(np.add.reduce(inverse))
        self._near_radius = _NEAR * self._dist_sum / self.count
        near = distances <= self._near_radius
        self._inv_sum = float(np.add.reduce(np.where(near, 0.0, inverse)))
        self._near_count = int(np.count_nonzero(near))

    def centroid(self) -> NDArray[np.float64]:
        """Eq. 5: the mean of the members, shape (dim,)."""
        if self._summary is not None:
            return self._summary[1]
        if self.window is not None:
            if self._mean is None:
                self._mean = np.add.reduce(self._window_members(), axis=0) / self.count
            return self._mean.copy()
        return self._anchor + self._sum / self.count

    def members(self) -> NDArray[np.float64]:
        """A fresh (count, dim) array of the members (order of insertion)."""
        if self._summary is not None:
            raise RuntimeError("the members of a summary class are not loaded")
        if self.window is not None:
            return self._window_members().copy()
        return self._centred[: self.count] + self._anchor

    def _distances_squared(self) -> NDArray[np.float64]:
        live = self._centred[: self.count]
        offset = self._sum / self.count
        offset_sq = float(offset @ offset)
        products: NDArray[np.float64] = np.einsum("ij,j->i", live, offset)
        squared = self._sq_norms[: self.count] - 2.0 * products + offset_sq
        unsure = squared < _RECHECK * (self._sq_norms[: self.count] + offset_sq)
        if unsure.any():
            diff = live[unsure] - offset
            squared[unsure] = np.einsum("ij,ij->i", diff, diff)
        return np.maximum(squared, 0.0, out=squared)

    def statistics(self) -> tuple[float, float]:
        """``(D_k, var_k)``: mean distance (eq. 8) and mean squared distance."""
        if self._stats is None:
            count = self.count
            if self.window is not None:
                # eq. 8 and var_k over the window, by direct subtraction
                offsets = self._window_members() - self.centroid()
                squared = _row_dots(offsets, offsets)
                self._stats = (
                    float(np.add.reduce(np.sqrt(squared))) / count,
                    float(np.add.reduce(squared)) / count,
                )
            elif self._pivot is None:
                squared = self._distances_squared()
                # np.mean's own arithmetic (one add.reduce, one division),
                # without its per-call overhead: the same bits
                self._stats = (
                    float(np.add.reduce(np.sqrt(squared))) / count,
                    float(np.add.reduce(squared)) / count,
                )
            else:
                movement = self._sum / count - self._pivot
                moved_sq = float(movement @ movement)
                half_gap = float(
                    _half_gap(
                        np.sqrt(moved_sq),
                        moved_sq,
                        self._inv_sum,
                        self._near_count,
                        self._near_radius,
                    )
                )
                first_order = self._dist_sum - float(self._unit_sum @ movement)
                self._stats = (
                    (first_order + half_gap) / count,
                    max(self._sq_sum / count - moved_sq, 0.0),
                )
        return self._stats
