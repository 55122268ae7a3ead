"""The class statistics against from-scratch recomputation, and their determinism."""

from __future__ import annotations

from typing import Any
from unittest.mock import patch

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from adlstate import _members
from adlstate._members import ClassMembers

#: The documented bound on D_k's relative error (module docstring of _members).
D_RTOL = 1e-6
#: Centroid and var_k are exact up to rounding.
RTOL = 1e-9

# the state, less caches of derived values
SLOTS = [name for name in ClassMembers.__slots__ if name not in ("cache", "frozen", "_stats")]


def scratch(members: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Eq. 5, eq. 8 and var_k recomputed directly."""
    centroid = members.mean(axis=0)
    distances = np.linalg.norm(members - centroid, axis=1)
    return centroid, float(distances.mean()), float((distances**2).mean())


def assert_close_to_scratch(cls: ClassMembers, members: np.ndarray) -> None:
    centroid, mean_distance, variance = scratch(members)
    scale = float(np.abs(members - centroid).max()) + 1e-300
    got_distance, got_variance = cls.statistics()
    assert cls.count == members.shape[0]
    np.testing.assert_allclose(cls.centroid(), centroid, rtol=RTOL, atol=1e-12 * scale)
    assert got_distance == pytest.approx(mean_distance, rel=D_RTOL, abs=1e-12 * scale)
    assert got_variance == pytest.approx(variance, rel=RTOL, abs=1e-12 * scale**2)


def assert_bit_identical(one: ClassMembers, other: ClassMembers) -> None:
    for name in SLOTS:
        a, b = getattr(one, name), getattr(other, name)
        if name in ("_centred", "_sq_norms"):
            a, b = a[: one.count], b[: other.count]
        if isinstance(a, np.ndarray):
            assert a.tobytes() == b.tobytes(), name
        else:
            assert a == b, name
    assert one.statistics() == other.statistics()


def drifting(rng: np.random.Generator, n: int, dim: int, drift: float) -> np.ndarray:
    """A class whose habit wanders: a random walk of the mean plus unit noise."""
    steps = rng.normal(scale=drift, size=(n, dim))
    return 50.0 + np.cumsum(steps, axis=0) + rng.normal(size=(n, dim))


def track_early() -> Any:
    """Tracked statistics from 4 members on, so that small examples exercise them."""
    return patch.object(_members, "_TRACK_FROM", 4)


sequences = st.tuples(
    st.integers(1, 6),
    st.integers(5, 80),
    st.floats(0.0, 0.5),
    st.integers(0, 2**32 - 1),
).map(lambda t: drifting(np.random.default_rng(t[3]), t[1], t[0], t[2]))


@settings(max_examples=25, deadline=None)
@given(sequences)
def test_tracked_statistics_match_scratch_after_every_add(members) -> None:
    cls = ClassMembers(members.shape[1])
    with track_early():
        for i in range(members.shape[0]):
            cls.add(members[i])
            assert_close_to_scratch(cls, members[: i + 1])


@settings(max_examples=25, deadline=None)
@given(sequences, st.data())
def test_state_is_bit_identical_batched_one_by_one_and_replayed(members, data) -> None:
    cuts = sorted(data.draw(st.lists(st.integers(0, members.shape[0]), max_size=6)))
    one_by_one, blocks = ClassMembers(members.shape[1]), ClassMembers(members.shape[1])
    with track_early():
        for row in members:
            one_by_one.add(row)
        for start, stop in zip([0, *cuts], [*cuts, members.shape[0]], strict=True):
            blocks.add_many(members[start:stop])
        # a reopened store rebuilds a class from its log in one call
        replayed = ClassMembers(members.shape[1]).update(members.copy())
    assert_bit_identical(one_by_one, blocks)
    assert_bit_identical(one_by_one, replayed)


def test_long_drifting_sequence_stays_within_the_bound_with_few_passes(rng, monkeypatch):
    # The default threshold: exact below it, tracked above; mixed add and add_many.
    members = drifting(rng, 30_000, 16, 0.05)
    passes: list[int] = []
    original = ClassMembers._full_pass

    def counting(self: ClassMembers) -> None:
        passes.append(self.count)
        original(self)

    monkeypatch.setattr(ClassMembers, "_full_pass", counting)
    cls = ClassMembers(16)
    i = checks = 0
    while i < members.shape[0]:
        block = int(rng.integers(2, 300)) if rng.random() < 0.05 else 1
        if block == 1:
            cls.add(members[i])
        else:
            cls.add_many(members[i : i + block])
        before, i = i, min(i + block, members.shape[0])
        if i // 997 > before // 997 or i == members.shape[0]:
            assert_close_to_scratch(cls, members[:i])
            checks += 1
    assert checks > 20
    assert cls._pivot is not None
    # flat cost: passes after a small fraction of the tracked adds, ever rarer
    # as the class grows (a pass costs O(n), so their rate must fall as 1 / n)
    at = np.array(passes)
    tracked = members.shape[0] - _members._TRACK_FROM
    assert at.size < tracked / 10, at.size
    early = np.count_nonzero((at > 1024) & (at <= 11_024))
    late = np.count_nonzero(at > 20_000)
    assert late < early / 2, (early, late)


def test_outliers_and_duplicates_in_the_tracked_regime(rng) -> None:
    # zero spread, then a far outlier, then points on the centroid
    members = np.concatenate(
        [np.ones((40, 3)), [[1e3, 0.0, 0.0]], np.ones((40, 3)), rng.normal(size=(200, 3))]
    )
    cls = ClassMembers(3)
    with track_early():
        for i in range(members.shape[0]):
            cls.add(members[i])
            assert_close_to_scratch(cls, members[: i + 1])


def test_large_offset_from_the_origin_in_the_tracked_regime(rng) -> None:
    members = 1e6 + rng.normal(size=(5000, 8))
    cls = ClassMembers(8)
    for start in range(0, 5000, 37):
        cls.add_many(members[start : start + 37])
    assert_close_to_scratch(cls, members)


long_sequences = st.tuples(
    st.integers(1, 8),
    st.integers(40, 300),
    st.floats(0.0, 0.05),
    st.integers(0, 2**32 - 1),
    st.sampled_from([0.0, 1e6]),
).map(lambda t: drifting(np.random.default_rng(t[3]), t[1], t[0], t[2]) + t[4])


@settings(max_examples=20, deadline=None)
@given(long_sequences)
def test_the_one_row_update_is_the_general_path_bit_for_bit(members) -> None:
    # observe's path (_append_tracked_one) against the block path given the same
    # one row, after every add, through growth and re-anchoring. A pass recomputes
    # every sum and would hide a difference: a loose tolerance makes most adds
    # take none (the arithmetic compared is the same at any tolerance).
    fast, general = ClassMembers(members.shape[1]), ClassMembers(members.shape[1])
    no_pass = 0

    def block_of_one(self: ClassMembers, embedding: np.ndarray) -> None:
        assert self._append_tracked(embedding) == 1

    with patch.object(_members, "_TRACK_FROM", 16), patch.object(_members, "_TOLERANCE", 1e-2):
        for row in members:
            pivot = fast._pivot
            fast.update(row[None, :])
            with patch.object(ClassMembers, "_append_tracked_one", block_of_one):
                general.update(row[None, :])
            assert_bit_identical(fast, general)
            no_pass += pivot is not None and fast._pivot is pivot
    # a sequence whose every add took a pass compared nothing the passes did not
    # recompute (a share of such adds is not guaranteed: 3 of 40 was drawn once)
    assume(no_pass > 0)


windows = st.tuples(sequences, st.integers(1, 40))


@settings(max_examples=25, deadline=None)
@given(windows, st.data())
def test_a_windowed_class_is_its_last_members_exactly(drawn, data) -> None:
    members, window = drawn
    cls = ClassMembers(members.shape[1], window)
    cuts = sorted(data.draw(st.lists(st.integers(0, members.shape[0]), max_size=6)))
    for start, stop in zip([0, *cuts], [*cuts, members.shape[0]], strict=True):
        cls.update(members[start:stop])
        if stop:
            kept = members[max(0, stop - window) : stop]
            # eq. 5 and eq. 8 over the window, from scratch: exact up to rounding
            centroid, mean_distance, variance = scratch(kept)
            scale = float(np.abs(kept - centroid).max()) + 1e-300
            assert cls.count == kept.shape[0]
            np.testing.assert_array_equal(cls.members(), kept)
            np.testing.assert_allclose(cls.centroid(), centroid, rtol=RTOL, atol=1e-12 * scale)
            got_distance, got_variance = cls.statistics()
            assert got_distance == pytest.approx(mean_distance, rel=RTOL, abs=1e-12 * scale)
            assert got_variance == pytest.approx(variance, rel=RTOL, abs=1e-12 * scale**2)


@settings(max_examples=25, deadline=None)
@given(windows, st.data())
def test_a_windowed_class_rebuilt_from_its_last_members_is_bit_identical(drawn, data) -> None:
    # a reopened store reads the last W members of the log, whatever came before
    members, window = drawn
    one_by_one = ClassMembers(members.shape[1], window)
    for row in members:
        one_by_one.add(row)
    cut = data.draw(st.integers(0, members.shape[0]))
    blocks = ClassMembers(members.shape[1], window)
    blocks.add_many(members[:cut])
    blocks.add_many(members[cut:])
    rebuilt = ClassMembers(members.shape[1], window).update(members[-window:].copy())
    for other in (blocks, rebuilt):
        assert other.count == one_by_one.count
        assert other.members().tobytes() == one_by_one.members().tobytes()
        assert other.centroid().tobytes() == one_by_one.centroid().tobytes()
        assert other.statistics() == one_by_one.statistics()


def test_a_windowed_class_follows_a_changed_habit_and_its_copy_is_independent(rng) -> None:
    old, new = rng.normal(size=(300, 8)), 10.0 + rng.normal(size=(30, 8))
    lifetime, windowed = ClassMembers(8), ClassMembers(8, 30)
    for cls in (lifetime, windowed):
        cls.update(old)
        cls.update(new)
    np.testing.assert_allclose(windowed.centroid(), new.mean(axis=0), rtol=1e-12)
    assert np.linalg.norm(lifetime.centroid() - new.mean(axis=0)) > 8.0
    twin = windowed.copy()
    twin.update(old[:5])
    assert windowed.count == 30 and windowed.members().tobytes() == new.tobytes()
    # the centroid handed out is a copy: changing it changes nothing
    windowed.centroid()[:] = 0.0
    np.testing.assert_allclose(windowed.centroid(), new.mean(axis=0), rtol=1e-12)
