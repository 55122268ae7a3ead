from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from adlstate import (
    EmbeddingSpace,
    MahalanobisScore,
    PaperScore,
    ParameterError,
    RatioScore,
    ScoringRule,
)
from adlstate import testing as adl_st

RULES = [PaperScore(), RatioScore(), MahalanobisScore(), MahalanobisScore(shrinkage=1.0)]
SCALE_FREE = [rule for rule in RULES if rule.scale_free]


def build(labels, embeddings, rule):
    space = EmbeddingSpace(embeddings.shape[1], rule=rule)
    space.add_many(labels, embeddings)
    return space


@st.composite
def worlds(draw, dim=st.integers(1, 8)):
    """A labelled set and a query whose nearest centroid is unambiguous."""
    labels, embeddings = draw(adl_st.labelled_embeddings(dim=dim, members=st.integers(2, 10)))
    query = draw(adl_st.embeddings(dim=embeddings.shape[1]))
    keys = np.asarray(labels, dtype=object)
    distances = sorted(
        np.linalg.norm(query - embeddings[keys == label].mean(axis=0)) for label in set(labels)
    )
    assume(len(distances) == 1 or distances[1] - distances[0] > 1e-6 * (1 + distances[1]))
    return labels, embeddings, query


def same_score(a, b, rel=1e-9, absolute=1e-300):
    assert a.label == b.label
    if np.isnan(a.s) or np.isnan(b.s):
        assert np.isnan(a.s) and np.isnan(b.s)
    else:
        assert a.s == pytest.approx(b.s, rel=rel, abs=absolute)


@pytest.mark.parametrize("rule", RULES, ids=repr)
@given(world=worlds(), shift=adl_st.embeddings(dim=1))
def test_every_rule_is_translation_invariant(rule, world, shift) -> None:
    labels, embeddings, query = world
    offset = np.full(embeddings.shape[1], shift[0])
    offset[::2] *= -1
    original = build(labels, embeddings, rule).score(query)
    moved = build(labels, embeddings + offset, rule).score(query + offset)
    same_score(original, moved, rel=1e-7)


@pytest.mark.parametrize("rule", RULES, ids=repr)
@given(world=worlds(), data=st.data())
def test_every_rule_is_invariant_to_permuting_dimensions(rule, world, data) -> None:
    labels, embeddings, query = world
    order = data.draw(st.permutations(range(embeddings.shape[1])))
    original = build(labels, embeddings, rule).score(query)
    permuted = build(labels, embeddings[:, order], rule).score(query[order])
    same_score(original, permuted, rel=1e-7)


@given(world=worlds(), power=st.integers(-6, 6))
def test_paper_score_scales_as_inverse_square(world, power) -> None:
    labels, embeddings, query = world
    c = 2.0**power
    original = build(labels, embeddings, PaperScore()).score(query)
    scaled = build(labels, embeddings * c, PaperScore()).score(query * c)
    assert scaled.label == original.label
    if original.defined:
        assert scaled.s == pytest.approx(original.s / c**2, rel=1e-9)


@given(world=worlds(), c=st.floats(0.01, 100.0))
def test_paper_score_scales_as_inverse_square_for_any_factor(world, c) -> None:
    labels, embeddings, query = world
    original = build(labels, embeddings, PaperScore()).score(query)
    assume(original.defined and original.var_k > 1e-6)
    scaled = build(labels, embeddings * c, PaperScore()).score(query * c)
    assert scaled.s == pytest.approx(original.s / c**2, rel=1e-7)


@pytest.mark.parametrize("rule", SCALE_FREE, ids=repr)
@given(world=worlds(), c=st.floats(0.01, 100.0))
def test_scale_free_rules_ignore_uniform_scaling(rule, world, c) -> None:
    labels, embeddings, query = world
    original = build(labels, embeddings, rule).score(query)
    assume(not original.defined or original.var_k > 1e-6)
    scaled = build(labels, embeddings * c, rule).score(query * c)
    # A query on the centroid scores 0 in one scale and a rounding residue
    # (~1e-17) in the other: dimensionless scores agree to rounding there.
    same_score(original, scaled, rel=1e-6, absolute=1e-12)


@pytest.mark.parametrize("rule", [MahalanobisScore(), RatioScore(), PaperScore()], ids=repr)
@given(world=worlds(dim=st.integers(2, 6)), seed=st.integers(0, 2**32 - 1))
def test_rotation_invariance(rule, world, seed) -> None:
    labels, embeddings, query = world
    rotation, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(embeddings.shape[1],) * 2))
    original = build(labels, embeddings, rule).score(query)
    assume(not original.defined or original.var_k > 1e-3)
    rotated = build(labels, embeddings @ rotation, rule).score(query @ rotation)
    same_score(original, rotated, rel=1e-6)


@pytest.mark.parametrize("rule", RULES, ids=repr)
@given(space=adl_st.embedding_spaces(), data=st.data())
def test_scores_are_non_negative_and_zero_on_the_centroid(rule, space, data) -> None:
    space.rule = rule
    label = data.draw(st.sampled_from(space.labels))
    query = data.draw(adl_st.embeddings(dim=space.dim))
    score = space.score(query)
    # undefined exactly where the nearest class has no spread to divide by
    assert score.defined == (score.d_k > 0), score
    if score.defined:
        assert score.s >= 0
    stats = space.statistics(label)
    at_centre = rule.score_one(stats.centroid, 0.0, stats)
    if stats.mean_distance > 0:
        assert at_centre == pytest.approx(0.0, abs=1e-9)
    else:
        assert np.isnan(at_centre)


def test_ratio_and_paper_agree_within_a_class() -> None:
    # Within one class, S is the ratio times the constant 1/var_k: same ranking.
    rng = np.random.default_rng(1)
    space = EmbeddingSpace(5)
    space.add_many(["a"] * 30, rng.normal(size=(30, 5)))
    queries = rng.normal(size=(50, 5))
    paper = space.score_many(queries).s
    space.rule = RatioScore()
    ratio = space.score_many(queries).s
    np.testing.assert_allclose(paper * space.variance("a"), ratio, rtol=1e-12)


def test_mahalanobis_by_hand() -> None:
    space = EmbeddingSpace(2, rule=MahalanobisScore(shrinkage=0.5))
    space.add_many(["a"] * 4, [[-2.0, 0.0], [2.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    # covariance diag(2, 0.5); trace/dim = 1.25; shrunk diag(1.625, 0.875)
    score = space.score([1.0, 1.0])
    assert score.s == pytest.approx(np.sqrt(1 / 1.625 + 1 / 0.875))


def test_shipped_rules_satisfy_the_protocol() -> None:
    for rule in RULES:
        assert isinstance(rule, ScoringRule)
    with pytest.raises(ParameterError, match="shrinkage"):
        MahalanobisScore(shrinkage=0.0)
