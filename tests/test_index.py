"""Nearest-centroid search: numpy and faiss against a brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import EmbeddingSpace
from adlstate import testing as adl_st
from adlstate._index import FaissIndex, exact_squared_distances, numpy_nearest, numpy_nearest_one


def brute_force(queries, centroids):
    """Exact distances by direct subtraction; lowest index wins a tie."""
    winners, best = [], []
    for query in queries:
        squared = exact_squared_distances(np.broadcast_to(query, centroids.shape), centroids)
        winners.append(int(np.flatnonzero(squared == squared.min())[0]))
        best.append(squared.min())
    return np.array(winners), np.array(best)


def search_all(queries, centroids):
    sq = np.einsum("ij,ij->i", centroids, centroids)
    faiss_index = FaissIndex(centroids.shape[1])
    return {
        "numpy": numpy_nearest(queries, centroids, sq),
        "faiss": faiss_index.search(queries, centroids, sq),
        "one": tuple(
            np.array(v)
            for v in zip(
                *(
                    numpy_nearest_one(q, float(q @ q), centroids, 0.5 * sq, float(sq.max()))
                    for q in queries
                ),
                strict=True,
            )
        )
        if len(queries)
        else (np.empty(0, int), np.empty(0)),
    }


@given(
    centroids=adl_st.embeddings(dim=st.integers(1, 6), count=st.integers(1, 40)),
    data=st.data(),
)
def test_backends_equal_brute_force_ties_included(centroids, data) -> None:
    # Duplicate some centroids so that exact ties are common.
    repeats = data.draw(st.lists(st.integers(0, len(centroids) - 1), max_size=10))
    centroids = np.vstack([centroids, centroids[repeats]]) if repeats else centroids
    queries = data.draw(adl_st.embeddings(dim=centroids.shape[1], count=st.integers(0, 8)))
    queries = np.vstack([queries, centroids[:3]])  # queries sitting on centroids
    expected_index, expected_sq = brute_force(queries, centroids)
    for name, (index, squared) in search_all(queries, centroids).items():
        np.testing.assert_array_equal(index, expected_index, err_msg=name)
        np.testing.assert_allclose(squared, expected_sq, rtol=1e-10, atol=1e-12, err_msg=name)


def test_backends_agree_with_many_classes(rng) -> None:
    centroids = rng.normal(size=(5000, 32))
    centroids[4000:4100] = centroids[100:200]  # exact duplicates: ties at lower index
    queries = np.vstack([rng.normal(size=(300, 32)), centroids[4000:4050]])
    expected_index, expected_sq = brute_force(queries, centroids)
    for name, (index, squared) in search_all(queries, centroids).items():
        np.testing.assert_array_equal(index, expected_index, err_msg=name)
        np.testing.assert_allclose(squared, expected_sq, rtol=1e-10, err_msg=name)
    assert (expected_index[300:] < 4000).all()


def test_far_offset_falls_back_but_stays_exact(rng) -> None:
    # float32 cannot separate these centroids; faiss must defer to the exact path.
    centroids = 1e7 + rng.normal(size=(64, 8)) * 1e-3
    queries = 1e7 + rng.normal(size=(50, 8)) * 1e-3
    expected_index, _ = brute_force(queries, centroids)
    for name, (index, _) in search_all(queries, centroids).items():
        np.testing.assert_array_equal(index, expected_index, err_msg=name)


@pytest.mark.parametrize("search", ["numpy", "faiss", "auto"])
def test_spaces_answer_the_same_with_every_backend(search, rng) -> None:
    labels = [f"adl_{i % 300}" for i in range(3000)]
    embeddings = (
        rng.normal(size=(3000, 16))
        + np.repeat(rng.normal(size=(300, 16)) * 3, 10, axis=0)[
            np.argsort(np.argsort([int(label[4:]) for label in labels], kind="stable"))
        ]
    )
    reference = EmbeddingSpace(16, search="numpy")
    reference.add_many(labels, embeddings)
    space = EmbeddingSpace(16, search=search)
    space.add_many(labels, embeddings)
    queries = rng.normal(size=(200, 16)) * 3
    expected = reference.score_many(queries)
    got = space.score_many(queries)
    np.testing.assert_array_equal(got.labels, expected.labels)
    np.testing.assert_allclose(got.s, expected.s, rtol=1e-10)
    for i in range(5):
        one, other = space.score(queries[i]), reference.score(queries[i])
        assert one.label == other.label
        assert one.s == pytest.approx(other.s, rel=1e-10)
    # adding moves a centroid: the faiss index must follow
    space.add("adl_7", queries[0])
    reference.add("adl_7", queries[0])
    np.testing.assert_array_equal(
        space.score_many(queries).labels, reference.score_many(queries).labels
    )
