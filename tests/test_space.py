from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import (
    DimensionMismatchError,
    EmbeddingSpace,
    EmptySpaceError,
    NonFiniteError,
    ParameterError,
    ShapeError,
    UnknownLabelError,
)
from adlstate import testing as adl_st
from adlstate._members import ClassMembers

RTOL = 1e-9


def from_scratch(labels, embeddings):
    """Eq. 5 and 8 and var_k recomputed directly from all members."""
    out = {}
    keys = np.asarray(labels, dtype=object)
    for label in dict.fromkeys(labels):
        members = embeddings[keys == label]
        centroid = members.mean(axis=0)
        distances = np.linalg.norm(members - centroid, axis=1)
        out[label] = (centroid, distances.mean(), (distances**2).mean(), len(members))
    return out


def assert_matches_scratch(space, labels, embeddings, d_rtol=RTOL):
    reference = from_scratch(labels, embeddings)
    assert set(space.labels) == set(reference)
    for label, (centroid, mean_distance, variance, count) in reference.items():
        scale = np.sqrt(variance) + np.abs(centroid).max() + 1e-300
        assert space.count(label) == count
        np.testing.assert_allclose(space.centroid(label), centroid, rtol=RTOL, atol=RTOL * scale)
        assert space.mean_distance(label) == pytest.approx(
            mean_distance, rel=d_rtol, abs=1e-12 * scale
        )
        assert space.variance(label) == pytest.approx(variance, rel=RTOL, abs=1e-12 * scale**2)


@given(adl_st.labelled_embeddings())
def test_incremental_adds_equal_from_scratch_after_every_step(drawn) -> None:
    labels, embeddings = drawn
    space = EmbeddingSpace(embeddings.shape[1])
    for i, (label, embedding) in enumerate(zip(labels, embeddings, strict=True)):
        space.add(label, embedding)
        if i % 3 == 0 or i == len(labels) - 1:
            assert_matches_scratch(space, labels[: i + 1], embeddings[: i + 1])


@given(adl_st.labelled_embeddings(elements=st.floats(-1e6, 1e6, allow_subnormal=False)))
def test_statistics_are_exact_on_arbitrary_floats(drawn) -> None:
    labels, embeddings = drawn
    space = EmbeddingSpace(embeddings.shape[1])
    space.add_many(labels, embeddings)
    reference = from_scratch(labels, embeddings)
    for label, (centroid, mean_distance, variance, _) in reference.items():
        # from-scratch float64 itself rounds at eps * |x|: compare at that scale
        scale = np.abs(embeddings).max() + 1e-300
        assert space.mean_distance(label) == pytest.approx(
            mean_distance, rel=RTOL, abs=1e-12 * scale
        )
        assert space.variance(label) == pytest.approx(variance, rel=RTOL, abs=1e-12 * scale**2)
        np.testing.assert_allclose(space.centroid(label), centroid, rtol=RTOL, atol=1e-12 * scale)


@given(adl_st.labelled_embeddings(), st.randoms(use_true_random=False))
def test_order_of_adds_does_not_matter(drawn, random) -> None:
    labels, embeddings = drawn
    order = list(range(len(labels)))
    random.shuffle(order)
    one, other = EmbeddingSpace(embeddings.shape[1]), EmbeddingSpace(embeddings.shape[1])
    one.add_many(labels, embeddings)
    for i in order:
        other.add(labels[i], embeddings[i])
    for label in one.labels:
        np.testing.assert_allclose(
            one.centroid(label), other.centroid(label), rtol=RTOL, atol=1e-12
        )
        assert one.mean_distance(label) == pytest.approx(
            other.mean_distance(label), rel=RTOL, abs=1e-12
        )
        assert one.variance(label) == pytest.approx(other.variance(label), rel=RTOL, abs=1e-12)


@given(adl_st.embedding_spaces())
def test_mean_distance_is_at_most_root_variance(space) -> None:
    for label in space.labels:
        assert space.mean_distance(label) <= np.sqrt(space.variance(label)) * (1 + 1e-12) + 1e-300


def test_large_class_with_far_offset_stays_within_the_bound(rng) -> None:
    # A class 1e4 spreads away from the origin, growing through many re-anchorings;
    # beyond 1,024 members D_k is tracked, within its documented 1e-6 (adlstate._members).
    members = 1e4 + rng.normal(size=(5000, 16))
    space = EmbeddingSpace(16)
    for start in range(0, 5000, 250):
        space.add_many(["far"] * 250, members[start : start + 250])
    assert_matches_scratch(space, ["far"] * 5000, members, d_rtol=1e-6)


def test_member_on_the_centroid_is_exact() -> None:
    # The expanded distance of a member at the centroid is pure rounding noise;
    # the direct recheck must give exactly the from-scratch mean distance.
    space = EmbeddingSpace(3)
    points = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 1.0], [2.0, 2.0, 2.0]])
    space.add_many(["a"] * 3, points)
    assert space.mean_distance("a") == pytest.approx(2 * np.sqrt(2) / 3, rel=1e-15)


def test_one_member_and_zero_spread_classes() -> None:
    space = EmbeddingSpace(2)
    space.add("solo", [1.0, 1.0])
    assert space.mean_distance("solo") == 0.0 and space.variance("solo") == 0.0
    score = space.score([2.0, 1.0])
    assert score.label == "solo" and score.d_min == 1.0
    assert np.isnan(score.s) and not score.defined
    space.add_many(["flat"] * 3, [[9.0, 9.0]] * 3)
    scores = space.score_many([[2.0, 1.0], [9.0, 9.0], [9.0, 10.0]])
    assert list(scores.labels) == ["solo", "flat", "flat"]
    assert np.isnan(scores.s).all()


def test_empty_space_refuses_to_score() -> None:
    space = EmbeddingSpace(4)
    with pytest.raises(EmptySpaceError):
        space.score(np.zeros(4))
    with pytest.raises(EmptySpaceError):
        space.score_many(np.zeros((2, 4)))
    assert len(space) == 0 and space.size == 0 and space.labels == ()


def snapshot(space):
    return {
        label: (space.centroid(label).copy(), space.count(label), space.mean_distance(label))
        for label in space.labels
    }


@pytest.mark.parametrize(
    ("call", "error", "fragment"),
    [
        (lambda s: s.add("a", np.zeros(3)), DimensionMismatchError, "dimension 2"),
        (lambda s: s.add("a", [np.nan, 0.0]), NonFiniteError, "nan"),
        (lambda s: s.add("a", np.zeros((1, 2))), ShapeError, "1-d"),
        (lambda s: s.add(3, np.zeros(2)), ParameterError, "str"),
        (lambda s: s.add("", np.zeros(2)), ParameterError, "non-empty"),
        (lambda s: s.add_many(["a", "b"], np.zeros((3, 2))), ShapeError, "same length"),
        (lambda s: s.add_many(["a", "b"], [[0.0, 0.0], [np.inf, 0.0]]), NonFiniteError, "inf"),
        (lambda s: s.add_many(["a", None], np.zeros((2, 2))), ParameterError, "None"),
        (lambda s: s.score(np.zeros(5)), DimensionMismatchError, "(5,)"),
        (lambda s: s.score(np.array([np.inf, 0.0])), NonFiniteError, "inf"),
        (lambda s: s.score([0.0, np.nan]), NonFiniteError, "nan"),
        (lambda s: s.score_many([[0.0, 0.0], [0.0, np.nan]]), NonFiniteError, "(1, 1)"),
        (lambda s: s.score_many(np.array([[np.inf, 0.0]])), NonFiniteError, "inf"),
        (lambda s: s.score_many(np.zeros((2, 1))), DimensionMismatchError, "(2, 1)"),
        (lambda s: s.centroid("nope"), UnknownLabelError, "'nope'"),
        (lambda s: s.mean_distance("nope"), UnknownLabelError, "'a'"),
    ],
)
def test_bad_input_raises_and_changes_nothing(call, error, fragment) -> None:
    space = EmbeddingSpace(2)
    space.add_many(["a", "a", "b"], [[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    before = snapshot(space)
    with pytest.raises(error) as caught:
        call(space)
    assert fragment in str(caught.value)
    after = snapshot(space)
    assert before.keys() == after.keys()
    for label in before:
        np.testing.assert_array_equal(before[label][0], after[label][0])
        assert before[label][1:] == after[label][1:]


def test_constructor_validates() -> None:
    with pytest.raises(ParameterError, match="'dim'"):
        EmbeddingSpace(0)
    with pytest.raises(ParameterError, match="'search'"):
        EmbeddingSpace(3, search="annoy")


def test_score_is_eq_6_to_8_by_hand() -> None:
    space = EmbeddingSpace(2)
    space.add_many(["drink"] * 3, [[0.0, 0.0], [2.0, 0.0], [1.0, 3.0]])
    space.add_many(["walk"] * 2, [[10.0, 10.0], [12.0, 10.0]])
    score = space.score([1.0, 2.0])
    d_k = (np.sqrt(2) + np.sqrt(2) + 2.0) / 3
    var_k = (2 + 2 + 4) / 3
    assert score.label == "drink"
    assert score.d_min == pytest.approx(1.0)
    assert score.d_k == pytest.approx(d_k)
    assert score.var_k == pytest.approx(var_k)
    assert score.s == pytest.approx(1.0 / d_k / var_k)
    assert score.n_k == 3


@given(adl_st.embedding_spaces(), st.data())
def test_score_many_equals_score_one_by_one(space, data) -> None:
    queries = data.draw(adl_st.embeddings(dim=space.dim, count=st.integers(0, 6)))
    batch = space.score_many(queries)
    assert len(batch) == queries.shape[0]
    for i, query in enumerate(queries):
        one = space.score(query)
        assert batch[i].label == one.label
        assert batch[i].d_min == pytest.approx(one.d_min, rel=1e-10, abs=1e-12)
        np.testing.assert_allclose(batch.s[i], one.s, rtol=1e-10, equal_nan=True)


@given(adl_st.embedding_spaces(), st.data())
def test_nearest_class_is_the_brute_force_argmin(space, data) -> None:
    query = data.draw(adl_st.embeddings(dim=space.dim))
    distances = [np.linalg.norm(query - space.centroid(label)) for label in space.labels]
    label, distance = space.nearest(query)
    assert distance == pytest.approx(min(distances), rel=1e-12, abs=1e-12)
    # ties allowed: any class at the minimal distance is a right answer
    best = min(distances)
    winners = {c for c, d in zip(space.labels, distances, strict=True) if d <= best * (1 + 1e-12)}
    assert label in winners


@given(adl_st.labelled_embeddings(members=st.integers(2, 40)), st.data())
def test_state_is_bit_identical_however_adds_are_batched(drawn, data) -> None:
    # The store rebuilds classes from their log in one call; it must decide
    # exactly as the writer that added them one by one or in other blocks.
    labels, embeddings = drawn
    cuts = sorted(data.draw(st.lists(st.integers(0, len(labels)), max_size=5)))
    one_by_one, blocks = EmbeddingSpace(embeddings.shape[1]), EmbeddingSpace(embeddings.shape[1])
    for label, embedding in zip(labels, embeddings, strict=True):
        one_by_one.add(label, embedding)
    for start, stop in zip([0, *cuts], [*cuts, len(labels)], strict=True):
        blocks.add_many(labels[start:stop], embeddings[start:stop])
    for label in one_by_one.labels:
        assert np.array_equal(one_by_one.centroid(label), blocks.centroid(label))
        assert one_by_one.mean_distance(label) == blocks.mean_distance(label)
        assert one_by_one.variance(label) == blocks.variance(label)


def _same_scores(first, second) -> None:
    for field in ("labels", "s", "d_min", "d_k", "var_k", "n_k"):
        np.testing.assert_array_equal(getattr(first, field), getattr(second, field))


@given(adl_st.labelled_embeddings(members=st.integers(2, 20)), st.data())
def test_a_copy_scores_as_the_space_and_changes_apart_from_it(drawn, data) -> None:
    # What every user's space starts from (Population.space): bit for bit the
    # space it copies, and a class put into the copy changes only the copy.
    labels, embeddings = drawn
    dim = embeddings.shape[1]
    space = EmbeddingSpace(dim)
    space.add_many(labels, embeddings)
    copied = space.copy()
    queries = data.draw(adl_st.embeddings(dim=dim, count=st.integers(1, 5)))
    before = space.score_many(queries)
    _same_scores(copied.score_many(queries), before)
    other = ClassMembers(dim)
    other.update(embeddings[:2] + 1.0)
    grown = space.labels[-1]
    more = embeddings[:3] * 2.0
    copied.add_many([grown] * more.shape[0], more)  # a class grown in the copy only
    assert copied.count(grown) == labels.count(grown) + more.shape[0]
    assert space.count(grown) == labels.count(grown)
    copied.put_class(space.labels[0], other)
    copied.put_class("new class", other)
    assert space.labels == tuple(dict.fromkeys(labels))
    assert space.count(space.labels[0]) == labels.count(space.labels[0])
    _same_scores(space.score_many(queries), before)


def test_put_class_refuses_what_is_not_a_class_of_its_dimension() -> None:
    space = EmbeddingSpace(3)
    space.add_many(["a", "a"], np.eye(3)[:2])
    for members in ([], np.zeros((2, 3)), ClassMembers(4)):
        with pytest.raises(ParameterError, match="ClassMembers of dimension 3"):
            space.put_class("a", members)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="'labels' parameter must be a sequence"):
        space.add_many(None, np.eye(3))  # type: ignore[arg-type]
    assert space.size == 2 and space.score(np.eye(3)[0]).label == "a"


@given(adl_st.labelled_embeddings(members=st.integers(2, 20)), st.data())
def test_removing_a_class_leaves_the_others_scoring_as_before(drawn, data) -> None:
    # A user's new ADL leaves their space when copies swamp its spread
    # (adlstate.profile): the other classes must score the same bits as before it came.
    labels, embeddings = drawn
    dim = embeddings.shape[1]
    queries = data.draw(adl_st.embeddings(dim=dim, count=st.integers(1, 5)))
    for search in ("numpy", "faiss"):
        space = EmbeddingSpace(dim, search=search)
        space.add_many(labels, embeddings)
        before = space.score_many(queries)
        grown = space.copy()
        other = ClassMembers(dim)
        other.update(embeddings[:2] + 1.0)
        grown.put_class("new one", other)
        grown.score_many(queries)  # a search index built with it, then stale
        grown.remove_class("new one")
        assert grown.labels == space.labels
        _same_scores(grown.score_many(queries), before)
        first = space.labels[0]
        space.remove_class(first)
        assert first not in space and space.labels == tuple(dict.fromkeys(labels))[1:]
        if space.labels:
            distances = [np.linalg.norm(queries[0] - space.centroid(k)) for k in space.labels]
            assert space.nearest(queries[0])[1] == pytest.approx(min(distances), rel=1e-12)


def test_removing_an_unknown_class_raises_and_changes_nothing() -> None:
    space = EmbeddingSpace(3)
    space.add_many(["a", "a", "b"], np.eye(3))
    for label in ("c", None, 3):
        with pytest.raises(UnknownLabelError, match=repr(label)):
            space.remove_class(label)  # type: ignore[arg-type]
    assert space.labels == ("a", "b") and space.size == 3


def test_values_beyond_the_bound_are_refused_on_every_path() -> None:
    # was: the float64 fast path of score() and score_many's search took a 1e30
    # vector, whose squared norm is finite in float64, though its float32
    # squared distances overflow
    space = EmbeddingSpace(2)
    space.add_many(["a", "a", "b"], [[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    for vector in (np.array([1e30, 0.0]), np.array([0.0, -2e13])):
        with pytest.raises(NonFiniteError, match=r"1e\+13 in magnitude"):
            space.score(vector)
        with pytest.raises(NonFiniteError, match=r"1e\+13 in magnitude"):
            space.nearest(vector)
        with pytest.raises(NonFiniteError, match=r"index \(1, [01]\)"):
            space.score_many(np.stack([np.zeros(2), vector]))
    assert space.score(np.array([1e13, 1e13])).label == "b"


def test_the_bound_holds_however_far_the_anchor_is() -> None:
    # the fast path proves the bound from the distance to the anchor
    space = EmbeddingSpace(1)
    space.add("far", [9e12])
    assert space.score(np.array([1e13])).label == "far"
    with pytest.raises(NonFiniteError, match="1e\\+13"):
        space.score(np.array([1.5e13]))
    with pytest.raises(NonFiniteError, match="1e\\+13"):
        space.score(np.array([-1.5e13]))
