"""Invariants of the nonconformity rules (adlstate.nonconformity), as hypothesis properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import nonconformity as nc
from adlstate.errors import NonFiniteError, ParameterError, ShapeError
from adlstate.population import ledoit_wolf_shrinkage

GEOMETRIC = [nc.Mahalanobis(), nc.NearestMembers(1), nc.NearestMembers(3), nc.SubspaceResidual(2)]


def world(seed: int, dim: int, classes: int = 3) -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    members = []
    for _ in range(classes):
        n = int(rng.integers(4, 12))
        root = rng.normal(size=(dim, dim)) * rng.uniform(0.2, 2.0, size=dim)
        members.append(rng.normal(size=dim) * 5 + rng.normal(size=(n, dim)) @ root.T)
    return rng.normal(size=(6, dim)) * 4, members


def rotation(seed: int, dim: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(dim, dim)))
    return q * np.sign(np.diag(r))


seeds = st.integers(0, 2**32 - 1)
dims = st.integers(2, 12)


@pytest.mark.parametrize("rule", GEOMETRIC, ids=lambda r: repr(r))
@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=dims)
def test_translation_and_rotation_invariant(rule: nc.Nonconformity, seed: int, dim: int) -> None:
    queries, members = world(seed, dim)
    base = rule.scores(queries, members)
    shift = np.random.default_rng(seed + 1).normal(size=dim) * 10
    q = rotation(seed + 2, dim)
    moved = rule.scores((queries + shift) @ q, [(m + shift) @ q for m in members])
    np.testing.assert_allclose(moved, base, rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("rule", GEOMETRIC, ids=lambda r: repr(r))
@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=dims, scale=st.floats(1e-3, 1e3))
def test_scale_free(rule: nc.Nonconformity, seed: int, dim: int, scale: float) -> None:
    queries, members = world(seed, dim)
    scaled = rule.scores(queries * scale, [m * scale for m in members])
    np.testing.assert_allclose(scaled, rule.scores(queries, members), rtol=1e-7)


@pytest.mark.parametrize("rule", GEOMETRIC, ids=lambda r: repr(r))
@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=dims)
def test_grows_with_distance_along_a_ray(rule: nc.Nonconformity, seed: int, dim: int) -> None:
    """Far enough out along any ray from the centre, the score increases with the distance."""
    _, members = world(seed, dim, classes=1)
    centre = members[0].mean(axis=0)
    u = np.random.default_rng(seed + 3).normal(size=dim)
    u /= np.linalg.norm(u)
    spread = np.abs(members[0] - centre).max() * 10 + 1.0
    steps = centre + np.outer(spread * np.array([1.0, 2.0, 4.0, 8.0]), u)
    scores = rule.scores(steps, members)[:, 0]
    if isinstance(rule, nc.SubspaceResidual) and scores[0] == 0.0:
        return  # a ray inside the class's subspace has no residual at any distance
    assert np.all(np.diff(scores) > 0), scores


@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=dims)
def test_mahalanobis_is_quadratic_form_of_shrunk_covariance(seed: int, dim: int) -> None:
    """Against a direct inverse of Sigma_l, where the class has more members than dimensions."""
    rng = np.random.default_rng(seed)
    members = rng.normal(size=(dim + 10, dim)) @ rng.normal(size=(dim, dim))
    queries = rng.normal(size=(5, dim)) * 3
    centred = members - members.mean(axis=0)
    shrinkage = ledoit_wolf_shrinkage(centred)
    sample = centred.T @ centred / members.shape[0]
    level = np.trace(sample) / dim
    floor = max(shrinkage, 1e-3) * level
    sigma = (1 - shrinkage) * sample + floor * np.eye(dim)
    z = queries - members.mean(axis=0)
    expected = np.sqrt(np.einsum("ij,jk,ik->i", z, np.linalg.inv(sigma), z))
    np.testing.assert_allclose(nc.mahalanobis(queries, [members])[:, 0], expected, rtol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=dims)
def test_nearest_members_zero_on_a_member_and_never_grows_with_members(seed: int, dim: int) -> None:
    _, members = world(seed, dim, classes=1)
    block = members[0]
    assert np.allclose(nc.nearest_members(block[:2], [block], 1)[:, 0], 0.0)
    queries = np.random.default_rng(seed).normal(size=(4, dim))
    fewer = nc.nearest_members(queries, [block[:-1]], 1)[:, 0] * _spread(block[:-1])
    more = nc.nearest_members(queries, [block], 1)[:, 0] * _spread(block)
    assert np.all(more <= fewer + 1e-12)  # the raw distance to the nearest member


def _spread(block: np.ndarray) -> float:
    return float(np.linalg.norm(block - block.mean(axis=0), axis=1).mean())


@settings(max_examples=30, deadline=None)
@given(seed=seeds, dim=st.integers(3, 12), along=st.floats(-50, 50))
def test_subspace_residual_ignores_moves_along_the_subspace(
    seed: int, dim: int, along: float
) -> None:
    rng = np.random.default_rng(seed)
    basis = np.linalg.qr(rng.normal(size=(dim, 2)))[0]
    members = rng.normal(size=(20, 2)) * [5.0, 3.0] @ basis.T + rng.normal(size=(20, dim)) * 0.1
    queries = rng.normal(size=(4, dim))
    vectors = np.linalg.svd(members - members.mean(axis=0), full_matrices=False)[2][:2].T
    moved = queries + along * vectors[:, 0]
    np.testing.assert_allclose(
        nc.subspace_residual(moved, [members], 2),
        nc.subspace_residual(queries, [members], 2),
        rtol=1e-6,
        atol=1e-9,
    )


logit_arrays = st.integers(0, 2**32 - 1).map(
    lambda s: np.random.default_rng(s).normal(size=(5, 4)) * 3
)


@settings(max_examples=50, deadline=None)
@given(logits=logit_arrays, shift=st.floats(-100, 100), temperature=st.floats(0.05, 20))
def test_logit_rules_shift_and_bound(logits: np.ndarray, shift: float, temperature: float) -> None:
    moved = logits + shift
    np.testing.assert_allclose(nc.max_logit(moved), nc.max_logit(logits) - shift, atol=1e-9)
    np.testing.assert_allclose(
        nc.energy(moved, temperature), nc.energy(logits, temperature) - shift, atol=1e-8
    )
    # the energy is at most minus the max logit (log-sum-exp >= max)
    assert np.all(nc.energy(logits, temperature) <= nc.max_logit(logits).min(axis=1) + 1e-12)


@settings(max_examples=50, deadline=None)
@given(logits=logit_arrays, column=st.integers(0, 3), raise_by=st.floats(0.01, 10))
def test_logit_rules_decrease_as_a_logit_rises(
    logits: np.ndarray, column: int, raise_by: float
) -> None:
    higher = logits.copy()
    higher[:, column] += raise_by
    assert np.all(nc.max_logit(higher)[:, column] < nc.max_logit(logits)[:, column])
    assert np.all(nc.energy(higher) < nc.energy(logits))


def test_energy_tends_to_minus_max_logit_as_temperature_falls() -> None:
    logits = np.array([[1.0, 3.0, -2.0], [0.5, 0.4, 0.3]])
    np.testing.assert_allclose(nc.energy(logits, 1e-4), -logits.max(axis=1), atol=1e-3)


@pytest.mark.parametrize(
    "call, error, message",
    [
        (
            lambda: nc.nearest_members(np.zeros((2, 3)), [np.zeros((4, 3))], 0),
            ParameterError,
            "'k' parameter must be an int >= 1",
        ),
        (
            lambda: nc.subspace_residual(np.zeros((2, 3)), [np.zeros((4, 3))], 0),
            ParameterError,
            "'rank' parameter must",
        ),
        (lambda: nc.mahalanobis(np.zeros((2, 3)), [np.zeros((4, 2))]), ParameterError, "class 0"),
        (lambda: nc.mahalanobis(np.zeros(3), [np.zeros((4, 3))]), ShapeError, "'queries'"),
        (lambda: nc.mahalanobis(None, [np.zeros((4, 3))]), ShapeError, "'queries'"),
        (lambda: nc.mahalanobis(np.zeros((2, 3)), None), ParameterError, "'members'"),
        (
            lambda: nc.nearest_members(np.zeros((2, 3)), [np.full((4, 3), np.nan)]),
            NonFiniteError,
            "'members\\[0\\]' parameter must be finite",
        ),
        (
            lambda: nc.subspace_residual(np.full((2, 3), np.inf), [np.zeros((4, 3))]),
            NonFiniteError,
            "'queries'",
        ),
        (lambda: nc.energy(np.zeros((2, 3)), 0.0), ParameterError, "temperature"),
        (lambda: nc.max_logit(np.zeros(3)), ParameterError, "logits must"),
    ],
)
def test_bad_input_is_refused_by_name(call, error, message: str) -> None:
    with pytest.raises(error, match=message):
        call()


def test_a_class_without_spread_scores_infinite() -> None:
    flat = np.ones((4, 3))
    queries = np.array([[1.0, 1.0, 1.0], [2.0, 1.0, 1.0]])
    assert np.isinf(nc.mahalanobis(queries, [flat])).all()
    assert np.isinf(nc.nearest_members(queries, [flat])).all()


def test_rules_satisfy_the_protocol() -> None:
    for rule in GEOMETRIC:
        assert isinstance(rule, nc.Nonconformity)
