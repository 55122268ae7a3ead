"""adlstate.profile: one path changes a user's classes, one row or a batch alike."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import Tracker
from adlstate.policy import NEW_CLASS_MIN, SNAPSHOT_EVERY
from adlstate.profile import UserProfile
from adlstate.simulate import World

WORLD = World(dim=6, n_adls=3, seed=8)


@pytest.fixture(scope="module")
def tracker():
    tracker = Tracker()
    tracker.seed(*WORLD.seed_set(per_class=20))
    yield tracker
    tracker.close()


def fresh(tracker: Tracker, name: str) -> UserProfile:
    """A profile of a user with no log, as the tracker makes them (the tracker
    itself is not changed by applying rows to it)."""
    return UserProfile.load(tracker.store, tracker._require_population(), tracker.policy, 0, name)


def rows(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, WORLD.dim))


destinations_strategy = st.lists(
    st.tuples(st.sampled_from(["adl_00", "adl_01", "new one", None]), st.booleans()),
    min_size=1,
    max_size=90,
)


@settings(max_examples=30, deadline=None)
@given(plan=destinations_strategy, seed=st.integers(0, 10**6))
def test_a_batch_changes_the_profile_as_its_rows_one_by_one_would(tracker, plan, seed) -> None:
    destinations = [label for label, _ in plan]
    given_labels = [label if labelled else None for label, labelled in plan]
    vectors = rows(len(plan), seed)
    whole, single = fresh(tracker, "a"), fresh(tracker, "b")
    scores, due = whole.apply(vectors, destinations, given_labels)
    single_scores: list[float | None] = []
    single_due: set[str] = set()
    for i in range(len(plan)):
        found, labels = single.apply(
            vectors[i : i + 1], destinations[i : i + 1], given_labels[i : i + 1]
        )
        single_scores += found
        single_due |= set(labels)
    assert whole.active == single.active
    assert set(whole.own) == set(single.own)
    for label, own in whole.own.items():
        other = single.own[label]
        assert own.count == other.count
        np.testing.assert_allclose(own.centroid(), other.centroid(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(own.statistics(), other.statistics(), rtol=1e-9, atol=1e-12)
    assert [s is None for s in scores] == [s is None for s in single_scores]
    np.testing.assert_allclose(
        [s for s in scores if s is not None],
        [s for s in single_scores if s is not None],
        rtol=1e-9,
    )
    # A snapshot is due when a class's count crosses a multiple of SNAPSHOT_EVERY, however
    # the rows came (the single and the batch path once applied two different rules).
    crossed = {label for label, own in whole.own.items() if own.count >= SNAPSHOT_EVERY}
    assert set(due) == single_due == crossed


def test_a_snapshot_is_due_exactly_when_a_count_crosses_a_multiple(tracker) -> None:
    profile = fresh(tracker, "a")
    label = "adl_00"
    counts_due = []
    for size in (1, SNAPSHOT_EVERY - 2, 1, 1, 3, SNAPSHOT_EVERY):
        _, due = profile.apply(rows(size, size), [label] * size, [None] * size)
        if due:
            counts_due.append(profile.own[label].count)
    assert counts_due == [SNAPSHOT_EVERY, 2 * SNAPSHOT_EVERY + 4]  # 1+62+1, then +1+3+64


def test_a_class_becomes_the_users_own_at_personal_min(tracker) -> None:
    profile = fresh(tracker, "a")
    label = "adl_01"
    population_centroid = profile.space.centroid(label).copy()
    profile.apply(rows(1, 1) + 5.0, [label], [label])
    # few-shot: the user's centre, the population's spread
    assert label not in profile.active
    np.testing.assert_allclose(profile.space.centroid(label), profile.own[label].centroid())
    assert not np.allclose(profile.space.centroid(label), population_centroid)
    assert profile.space.count(label) == tracker._require_population().classes[label].count
    more = tracker.personal_min
    profile.apply(rows(more, 2) + 5.0, [label] * more, [None] * more)
    assert label in profile.active
    assert profile.space.count(label) == 1 + more


@pytest.mark.parametrize("noise", [0.0, 1e-6])
def test_copies_of_one_performance_are_one_centre_not_a_class(tracker, noise) -> None:
    # an enrolment sent twice (or one clip encoded twice, noise) has no spread: the
    # user's class would put every other performance far beyond its range, so it
    # stays a few-shot centre of one performance
    profile = fresh(tracker, "c")
    label = "adl_02"
    copies = np.repeat(rows(1, 4) + 5.0, tracker.personal_min + 1, axis=0)
    copies += noise * rows(copies.shape[0], 6)
    profile.apply(copies, [label] * copies.shape[0], [label] * copies.shape[0])
    assert label not in profile.active
    assert profile.calibration_key(label, 0) == -1
    np.testing.assert_allclose(profile.space.centroid(label), copies.mean(axis=0))
    profile.apply(rows(1, 5) + 5.0, [label], [None])
    assert label in profile.active
    assert profile.space.count(label) == copies.shape[0] + 1


@pytest.mark.parametrize("noise", [0.0, 1e-6])
def test_copies_of_one_performance_of_a_new_adl_are_not_in_the_space(tracker, noise) -> None:
    # was: three copies enrolled as a new ADL made a class of D_k 0, beyond whose
    # range every later performance fell (r = +inf): nothing would join it again
    profile = fresh(tracker, "d")
    label = "new one"
    copies = np.repeat(rows(1, 7) + 5.0, NEW_CLASS_MIN + 1, axis=0)
    copies += noise * rows(copies.shape[0], 8)
    profile.apply(copies, [label] * copies.shape[0], [label] * copies.shape[0])
    assert label not in profile.active and label not in profile.space
    assert profile.own[label].count == copies.shape[0]
    profile.apply(rows(1, 9) + 5.0, [label], [label])
    assert label in profile.active
    assert profile.space.count(label) == copies.shape[0] + 1
    assert profile.space.mean_distance(label) > 0.1


def test_a_reloaded_profile_equals_the_writers(tmp_path) -> None:
    path = tmp_path / "p.db"
    with Tracker(path) as tracker:
        tracker.seed(*WORLD.seed_set(per_class=20))
        e, m = WORLD.performances("adl_02", 2 * SNAPSHOT_EVERY + 7)
        tracker.observe_many("ann", e[:9], m[:9], labels=["adl_02"] * 9)
        tracker.observe_many("ann", e[9:], m[9:])
        writer = tracker._user("ann", create=False)
        expected = {
            label: (own.count, own.centroid(), own.statistics())
            for label, own in writer.own.items()
        }
        active = set(writer.active)
    with Tracker(path) as reopened:
        profile = reopened._user("ann", create=False)
        assert profile.active == active
        for label, (count, centroid, statistics) in expected.items():
            assert profile.own[label].count == count
            np.testing.assert_allclose(profile.own[label].centroid(), centroid, rtol=1e-12)
            np.testing.assert_allclose(profile.own[label].statistics(), statistics, rtol=1e-9)
