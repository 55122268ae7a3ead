"""The population's shapes and the off-span ratio b, against direct recomputations."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import ParameterError, Tracker
from adlstate.population import (
    SHAPELESS_ERROR,
    directions_towards,
    equal_error_split,
    fit_shape,
    lean_towards,
    ledoit_wolf_shrinkage,
    nearest_others,
    noise_edge,
    off_span_ratio,
    other_class_offsets,
    random_offset_scores,
    shape_scores,
    within_subject,
)


def members_of(seed: int, n: int, dim: int, rank: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    scales = np.full(dim, 0.05)
    scales[:rank] = rng.uniform(1, 3, rank)
    basis, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    return rng.normal(size=(n, dim)) * scales @ basis.T + rng.normal(size=dim) * 10


def direct_shrinkage(centred: np.ndarray) -> float:
    """Ledoit and Wolf (2004), eq. 14-15, from per-row outer products."""
    n, dim = centred.shape
    s = centred.T @ centred / n
    mu = np.trace(s) / dim
    delta = np.sum((s - mu * np.eye(dim)) ** 2)
    beta = sum(np.sum((np.outer(x, x) - s) ** 2) for x in centred) / n**2
    return float(min(beta, delta) / delta)


@given(st.integers(0, 10_000), st.integers(3, 40), st.integers(2, 12))
def test_shrinkage_equals_the_definition(seed, n, dim) -> None:
    members = members_of(seed, n, dim, max(1, dim // 3))
    centred = members - members.mean(axis=0)
    assert ledoit_wolf_shrinkage(centred) == pytest.approx(direct_shrinkage(centred), rel=1e-8)


@pytest.mark.parametrize(("n", "dim"), [(6, 20), (50, 8), (20, 20)])
def test_shape_is_the_shrunk_covariance(n, dim) -> None:
    members = members_of(n * dim, n, dim, 3)
    shape = fit_shape(members)
    assert shape is not None
    centred = members - members.mean(axis=0)
    s = centred.T @ centred / n
    mu = np.trace(s) / dim
    shrinkage = ledoit_wolf_shrinkage(centred)
    expected = (1 - shrinkage) * s + max(shrinkage, 1e-3) * mu * np.eye(dim)
    v = shape.vectors
    rebuilt = v @ np.diag(shape.values) @ v.T + shape.floor * (np.eye(dim) - v @ v.T)
    np.testing.assert_allclose(rebuilt, expected, atol=1e-9 * mu)
    sample = np.sort(np.linalg.eigvalsh(s))[::-1][: shape.values.shape[0]]
    edge = direct_noise_edge(sample, dim, n)
    np.testing.assert_array_equal(shape.high, (shape.values > mu * (1 + 1e-9)) & (sample > edge))


def direct_noise_edge(values: np.ndarray, dim: int, n: int) -> float:
    """The Marchenko-Pastur edge of the noise directions, taking the largest
    eigenvalues out one at a time while each lies beyond the edge of the rest."""
    ordered = np.sort(values)[::-1]
    factor = (1 + np.sqrt(dim / max(n - 1, 1))) ** 2
    for k in range(ordered.shape[0] + 1):
        edge = ordered[k:].sum() / (dim - k) * factor
        if k == ordered.shape[0] or k == dim - 1 or ordered[k] <= edge:
            return float(edge)
    raise AssertionError("unreachable")


@settings(max_examples=60)
@given(
    st.lists(st.floats(1e-6, 1e6), min_size=1, max_size=30),
    st.integers(0, 30),
    st.integers(2, 500),
)
def test_noise_edge_is_the_fixed_point_of_the_noise_level(values, extra, n) -> None:
    spectrum = np.asarray(values)
    dim = spectrum.shape[0] + extra  # the other eigenvalues are 0
    assert noise_edge(spectrum, dim, n) == pytest.approx(
        direct_noise_edge(spectrum, dim, n), rel=1e-9
    )


@pytest.mark.parametrize(("n", "dim", "rank"), [(400, 256, 5), (200, 128, 3), (40, 16, 4)])
def test_a_low_rank_class_has_its_own_directions_and_no_more(n, dim, rank) -> None:
    # Half the variance in a floor of dim - rank directions (as simulate's low-rank
    # classes): with n not much larger than dim the floor's sample eigenvalues spread
    # above the mean variance (tens of directions were marked the class's own), but
    # not beyond the noise edge; b then tells random offsets from typical ones.
    rng = np.random.default_rng(n + dim)
    variances = np.full(dim, 0.02)
    variances[:rank] = 1.0
    variances *= dim / variances.sum()
    basis, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    members = rng.normal(size=(n, dim)) * np.sqrt(variances) @ basis.T
    shape = fit_shape(members)
    assert shape is not None
    # the class's directions, and at most a noise direction or two at the edge's
    # fluctuation (the largest noise eigenvalue crosses it now and then)
    assert rank <= int(shape.high.sum()) <= rank + 2
    own = shape.vectors[:, shape.high]
    assert np.sum((basis[:, :rank].T @ own) ** 2) > 0.95 * rank
    _, error = equal_error_split(shape_scores(members, rng), random_offset_scores(shape, rng))
    assert error < SHAPELESS_ERROR  # b decides in this class


def direct_off_span(offsets: np.ndarray, members: np.ndarray) -> np.ndarray:
    """b from the full eigen-decomposition of the shrunk covariance."""
    n, dim = members.shape
    centred = members - members.mean(axis=0)
    s = centred.T @ centred / n
    mu = np.trace(s) / dim
    shrinkage = ledoit_wolf_shrinkage(centred)
    shrunk = (1 - shrinkage) * s + max(shrinkage, 1e-3) * mu * np.eye(dim)
    values, vectors = np.linalg.eigh(shrunk)
    whitened = (offsets @ vectors) ** 2 / values
    sample = np.linalg.eigvalsh(s)
    edge = direct_noise_edge(sample[sample > 1e-12 * sample.max()], dim, n)
    along = np.einsum("ji,jk,ki->i", vectors, s, vectors)  # S's variance along each
    high = (values > mu * (1 + 1e-9)) & (along > edge)
    return whitened[:, ~high].mean(axis=1) / whitened[:, high].mean(axis=1)


@pytest.mark.parametrize(("n", "dim"), [(6, 20), (50, 8)])
def test_off_span_ratio_equals_a_direct_recomputation(n, dim, rng) -> None:
    members = members_of(n + dim, n, dim, 3)
    offsets = rng.normal(size=(7, dim))
    np.testing.assert_allclose(
        off_span_ratio(offsets, fit_shape(members)), direct_off_span(offsets, members), rtol=1e-7
    )


@settings(max_examples=30)
@given(st.integers(0, 10_000), st.floats(0.01, 100), st.integers(4, 30))
def test_off_span_ratio_is_scale_rotation_and_translation_free(seed, scale, n) -> None:
    dim = 10
    members = members_of(seed, n, dim, 2)
    rng = np.random.default_rng(seed + 1)
    offsets = rng.normal(size=(5, dim))
    rotation, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    moved = (members @ rotation.T + rng.normal(size=dim)) * scale
    np.testing.assert_allclose(
        off_span_ratio(offsets @ rotation.T * scale, fit_shape(moved)),
        off_span_ratio(offsets, fit_shape(members)),
        rtol=1e-6,
    )


def test_in_span_pushes_keep_b_and_off_span_offsets_raise_it(rng) -> None:
    members = members_of(3, 200, 32, 4)
    shape = fit_shape(members)
    assert shape is not None
    centred = members - members.mean(axis=0)
    typical = off_span_ratio(centred[:50], shape)
    # pushed 4 spreads out along the class's own directions of variation
    push = centred[50:100] / np.linalg.norm(centred[50:100], axis=1, keepdims=True)
    spread = np.sqrt((centred**2).sum(axis=1).mean())
    pushed = off_span_ratio(centred[:50] + 4 * spread * push, shape)
    away = rng.normal(size=(50, 32))
    away *= spread / np.linalg.norm(away, axis=1, keepdims=True)
    assert np.median(pushed) <= np.median(typical) * 1.5
    assert np.median(off_span_ratio(centred[:50] + away, shape)) > 5 * np.median(typical)


def test_random_offsets_split_from_typical_b_in_a_shaped_class_not_in_an_isotropic_one(
    rng,
) -> None:
    shaped = members_of(5, 200, 24, 3)
    typical = shape_scores(shaped, rng)
    t_shape, error = equal_error_split(typical, random_offset_scores(fit_shape(shaped), rng))
    assert error < 0.05
    assert np.mean(typical > t_shape) <= error
    isotropic = rng.normal(size=(200, 24))
    flat = equal_error_split(
        shape_scores(isotropic, rng), random_offset_scores(fit_shape(isotropic), rng)
    )
    assert flat[1] > SHAPELESS_ERROR
    assert np.all(random_offset_scores(None, rng, 4) == np.inf)


@settings(max_examples=60)
@given(
    typical=st.lists(st.floats(0, 100), min_size=1, max_size=40),
    alternative=st.lists(st.floats(0, 100), min_size=1, max_size=40),
    gap=st.floats(0, 200),
)
def test_equal_error_split_minimises_the_larger_error(typical, alternative, gap) -> None:
    low = np.sort(np.asarray(typical))
    high = np.sort(np.asarray(alternative) + gap)
    t, error = equal_error_split(low, high)

    def larger(threshold: float) -> float:
        return max(np.mean(low > threshold), np.mean(high <= threshold))

    assert error == larger(t)
    for other in np.concatenate([low, high, [low[0] - 1.0, high[-1] + 1.0]]):
        assert larger(other) >= error
    if low[-1] < high[0]:  # samples that do not overlap split without error
        assert error == 0.0 and low[-1] <= t < high[0]


@settings(max_examples=60)
@given(
    typical=st.lists(st.floats(0, 100), min_size=1, max_size=30),
    first=st.lists(st.floats(0, 100), min_size=1, max_size=30),
    second=st.lists(st.floats(0, 100), max_size=30),
)
def test_equal_error_split_with_more_alternatives_minimises_the_largest_error(
    typical, first, second
) -> None:
    low, one, two = (np.sort(np.asarray(x, dtype=np.float64)) for x in (typical, first, second))
    t, error = equal_error_split(low, one, two)

    def largest(threshold: float) -> float:
        errors = [np.mean(low > threshold), np.mean(one <= threshold)]
        return max(errors + ([np.mean(two <= threshold)] if two.size else []))

    assert error == largest(t)
    for other in np.concatenate([low, one, two, [low[0] - 1.0]]):
        assert largest(other) >= error
    if not two.size:  # an empty alternative is no alternative
        assert (t, error) == equal_error_split(low, one)


@settings(max_examples=60)
@given(
    typical=st.lists(st.floats(0, 100), min_size=1, max_size=40),
    alternative=st.lists(st.floats(0, 100), min_size=1, max_size=40),
    gap=st.floats(0, 200),
)
def test_the_middle_of_a_split_keeps_its_error_and_a_margin_from_both_samples(
    typical, alternative, gap
) -> None:
    low = np.sort(np.asarray(typical))
    high = np.sort(np.asarray(alternative) + gap)
    t, error = equal_error_split(low, high)
    middle, same = equal_error_split(low, high, middle=True)
    assert same == error
    assert max(np.mean(low > middle), np.mean(high <= middle)) == error
    above = np.concatenate([low, high])
    above = above[above > t]
    if above.size:  # halfway to the next value of either sample
        assert middle == pytest.approx((t + above.min()) / 2)
    else:
        assert middle == t
    if low[-1] < high[0]:  # apart: halfway between them, not at the typical's largest
        assert middle == pytest.approx((low[-1] + high[0]) / 2)


def test_lean_is_the_largest_cosine_with_the_directions_to_other_centres(rng) -> None:
    centre = rng.normal(size=5)
    others = centre + np.array([[3.0, 0, 0, 0, 0], [0, 0, -2.0, 0, 0], [0, 0, 0, 0, 0]])
    directions = directions_towards(centre, others)
    # unit rows, and a zero row for a centre on this one
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), [1.0, 1.0, 0.0])
    offsets = np.array(
        [
            [0.3 * 3.0, 0.1, 0, 0, 0],  # a blend with the first, a little noise
            [0, 5.0, 0, 0, 0],  # along no other ADL
            [0, 0, -7.0, 0, 0],  # straight at the second
            [0, 0, 0, 0, 0],  # no offset
        ]
    )
    lean = lean_towards(offsets, directions)
    expected = [0.9 / np.hypot(0.9, 0.1), 0.0, 1.0, 0.0]
    np.testing.assert_allclose(lean, expected, atol=1e-12)
    # scale-free, and the largest over the directions (not their sum)
    np.testing.assert_allclose(lean_towards(offsets * 9.5, directions), lean, atol=1e-12)
    assert lean_towards(np.array([[1.0, 0, -1.0, 0, 0]]), directions)[0] == pytest.approx(
        1 / np.sqrt(2)
    )
    assert np.all(lean_towards(offsets, np.empty((0, 5))) == -np.inf)


def test_other_class_offsets_are_offsets_from_the_centre_to_drawn_members(rng) -> None:
    centre = np.zeros(6)
    others = [members_of(s, n, 6, 2) for s, n in ((6, 50), (7, 4))]
    offsets = other_class_offsets(centre + 1.0, others, np.random.default_rng(9), count=20)
    assert offsets.shape == (20, 6)
    rows = np.concatenate(others)
    # every offset is a member's, less the centre
    assert np.isclose(offsets[:, None, :] + 1.0, rows[None], atol=0.0).all(axis=2).any(axis=1).all()
    assert other_class_offsets(centre, [], rng).shape == (0, 6)


def b_towards(shape, centre, others, rng, count):
    """b of the offsets towards other classes, sorted: the decider's second alternative."""
    return np.sort(off_span_ratio(other_class_offsets(centre, others, rng, count), shape))


def test_other_class_offsets_weigh_every_class_alike(rng) -> None:
    members = members_of(3, 80, 6, 1)
    shape = fit_shape(members)
    centre = members.mean(axis=0)

    def towards(size: int, axes: list[int]) -> np.ndarray:
        # offsets in a plane of two axes, at random angles: each row its own b
        plane = np.eye(6)[axes]
        return centre + rng.normal(size=(size, 2)) @ plane

    big, small, middle = towards(900, [1, 2]), towards(3, [3, 4]), towards(40, [4, 5])
    scores = b_towards(shape, centre, [big, small, middle], rng, 100)
    each = 34  # ceil(100 / 3): every class alike, whatever its size
    assert scores.shape == (3 * each,) and np.all(np.diff(scores) >= 0)

    def drawn(block: np.ndarray) -> np.ndarray:
        values = off_span_ratio(block - centre, shape)
        return np.isclose(scores[:, None], values[None, :], rtol=1e-12, atol=0.0)

    # each score from exactly one class, each class's share alike
    hits = np.stack([drawn(block).any(axis=1) for block in (big, small, middle)])
    assert np.all(hits.sum(axis=0) == 1)
    assert hits.sum(axis=1).tolist() == [each, each, each]
    # a class of fewer rows is drawn with replacement, the others without
    assert drawn(small).sum(axis=0).max() > 1
    assert drawn(big).sum(axis=0).max() == 1 and drawn(middle).sum(axis=0).max() == 1
    # the draw is random, not the first rows, and deterministic in the generator
    first = off_span_ratio(big[:each] - centre, shape)
    assert not np.isclose(np.sort(first)[:, None], scores[None, :], atol=0.0).any(axis=1).all()
    np.testing.assert_array_equal(
        b_towards(shape, centre, [big, small], np.random.default_rng(4), 10),
        b_towards(shape, centre, [big, small], np.random.default_rng(4), 10),
    )
    assert b_towards(shape, centre, [], rng, 10).size == 0


def test_shape_scores_are_one_sorted_score_per_member(rng) -> None:
    members = members_of(9, 23, 6, 2)
    scores = shape_scores(members, rng)
    assert scores.shape == (23,) and np.all(np.diff(scores) >= 0) and np.all(scores > 0)
    assert off_span_ratio(np.zeros((1, 6)), None)[0] == np.inf
    assert fit_shape(np.ones((4, 3))) is None


def test_calibration_is_stored_with_the_seed_and_never_computed_in_observe(
    tmp_path, monkeypatch
) -> None:
    from adlstate import Tracker, calibration, population
    from adlstate.simulate import World

    world = World(dim=8, n_adls=3, seed=4)
    path = tmp_path / "store.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=30))
        stored = tracker.store.calibration(1)
        assert {kind for kind, _, _ in stored} == {"r", "p", "b"}
    written = len(stored)

    def refuse(*_args, **_kwargs):
        raise AssertionError("calibration computed after seeding")

    for module, name in (
        (calibration, "population_scores"),
        (calibration, "few_shot_scores"),
        (calibration, "few_shot_draws"),
        (calibration, "held_out_range_ratios"),
        (calibration, "leave_one_out_scores"),
        (population, "shape_scores"),
    ):
        monkeypatch.setattr(module, name, refuse)
    with Tracker(path) as reopened:  # reads the stored scores back
        assert len(reopened.store.calibration(1)) == written
        style = world.style()
        for label in world.labels:  # every few-shot size and a personal class
            e, m = world.performances(label, 8, style)
            for i in range(8):
                reopened.observe("ann", e[i], m[i], label=label)
                reopened.observe("ann", *(x[0] for x in world.performances(label, 1, style)))
        reopened.observe_many("bob", *world.performances("adl_01", 20))


def test_a_store_without_stored_calibration_gets_the_same_one(tmp_path) -> None:
    import sqlalchemy as sa

    from adlstate import Tracker
    from adlstate.simulate import World
    from adlstate.store.schema import seed_calibration

    world = World(dim=8, n_adls=3, seed=5)
    path = tmp_path / "store.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=30))
        before = tracker.store.calibration(1)
        with tracker.store.transaction() as connection:
            connection.execute(sa.delete(seed_calibration))
    with Tracker(path) as reopened:  # an older store: computed once, on opening
        after = reopened.store.calibration(1)
        reopened.store.put_calibration(1, after)  # a second process racing: no error
        assert reopened.store.calibration(1).keys() == after.keys()
    assert before.keys() == after.keys()
    for key, values in before.items():
        np.testing.assert_array_equal(after[key], values)


@pytest.mark.parametrize(
    "groups", [[0, 1], [0.5] * 6, [True] * 6, "abcdef"], ids=["short", "float", "bool", "str"]
)
def test_seed_groups_must_name_a_subject_per_row(groups) -> None:
    tracker = Tracker(":memory:")
    rows = np.random.default_rng(0).normal(size=(6, 4))
    with pytest.raises(ParameterError, match="groups"):
        motions = np.exp(np.random.default_rng(1).normal(0, 0.1, size=(6, 19)))
        tracker.seed(["a"] * 3 + ["b"] * 3, rows, motions, groups=groups)
    assert tracker.seed_version is None  # nothing stored


def test_grouped_calibration_is_stored_and_read_back(tmp_path) -> None:
    rng = np.random.default_rng(2)
    rows = np.concatenate([rng.normal(size=(8, 4)), rng.normal(size=(8, 4)) + 9])
    path = tmp_path / "grouped.db"
    with Tracker(path) as tracker:
        motions = np.exp(rng.normal(0, 0.1, size=(16, 19)))
        tracker.seed(["a"] * 8 + ["b"] * 8, rows, motions, groups=list(range(4)) * 4)
        version = tracker.seed_version
        written = tracker.store.calibration(version)[("r", "a", -1)]
        tracker.observe("u", rows[0], np.ones(19), label="a")
        before = tracker.predict("u", rows[2] + 0.5, np.ones(19))
    with Tracker(path) as reopened:  # no groups given: the stored within-subject scores
        assert reopened.seed_version == version
        np.testing.assert_array_equal(reopened.store.calibration(version)[("r", "a", -1)], written)
        after = reopened.predict("u", rows[2] + 0.5, np.ones(19))
        assert (after.t_unseen, after.score, after.state) == (
            before.t_unseen,
            before.score,
            before.state,
        )
    assert written.shape == (8,)  # 4 subjects x 2 trials, each against its other trial


def test_b_scores_of_an_earlier_shape_rule_are_computed_again(tmp_path) -> None:
    import sqlalchemy as sa

    from adlstate.population import SHAPE_REVISION
    from adlstate.simulate import World
    from adlstate.store.schema import seed_calibration

    world = World(dim=8, n_adls=3, seed=6)
    path = tmp_path / "store.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=30))
        current = tracker.store.calibration(1)
        # as a store calibrated under revision 0 holds them: other scores, other key
        with tracker.store.transaction() as connection:
            connection.execute(
                sa.update(seed_calibration)
                .where(seed_calibration.c.kind == "b")
                .values(size=SHAPE_REVISION - 1)
            )
    with Tracker(path) as reopened:
        stored = reopened.store.calibration(1)
    for key, values in current.items():
        np.testing.assert_array_equal(stored[key], values)  # b computed again, and stored
    kept = {key for key in stored if key[0] == "b" and key[2] == SHAPE_REVISION - 1}
    assert len(kept) == len([key for key in current if key[0] == "b"])  # the old rows stay


def test_within_subject_offsets_are_repetitions_about_each_subjects_own_mean(rng) -> None:
    members = rng.normal(size=(9, 3))
    groups = np.array([0, 0, 0, 1, 1, 2, 0, 1, 3])  # subjects 2 and 3 do not repeat
    offsets = within_subject(members, groups)
    assert offsets is not None and offsets.shape == (7, 3)
    expected = []
    for subject in (0, 1):
        own = members[groups == subject]
        n = own.shape[0]
        for i in range(n):
            # a repetition's offset from the mean of the subject's other trials, scaled
            # to the spread of one trial about the subject's centre: the same direction
            others = np.delete(own, i, axis=0).mean(axis=0)
            expected.append((own[i] - others) * (n - 1) / n * np.sqrt(n / (n - 1)))
    np.testing.assert_allclose(offsets, np.array(expected), atol=1e-12)
    assert within_subject(members, np.array([0, 0, 1, 2, 3, 4, 5, 6, 7])) is None


def test_the_seeds_subjects_are_stored_and_a_reopened_tracker_calibrates_with_them(
    tmp_path,
) -> None:
    import sqlalchemy as sa

    from adlstate import StoreError
    from adlstate.store.schema import seed_calibration

    rng = np.random.default_rng(3)
    # four subjects of seven trials per class, named out of order: codes, not names
    rows = np.concatenate([rng.normal(size=(28, 4)), rng.normal(size=(28, 4)) + 9])
    rows += np.repeat(rng.normal(size=(8, 4)) * 3, 7, axis=0)  # each subject's own offset
    motions = np.exp(rng.normal(0, 0.1, size=(56, 19)))
    groups = [name for name in ("zoe", "al", "mo", "bo") for _ in range(7)] * 2
    labels = ["a"] * 28 + ["b"] * 28
    path = tmp_path / "grouped.db"
    with Tracker(path) as tracker:
        tracker.seed(labels, rows, motions, groups=groups)
        stored = tracker.store.calibration(1)
    np.testing.assert_array_equal(stored[("g", "a", 0)], np.repeat([0, 1, 2, 3], 7))
    assert ("o", "a", 5) in stored and ("o", "b", 64) in stored
    # a larger personal_min asks for a few-shot size not stored: computed within subjects
    with Tracker(path, personal_min=6) as reopened:
        computed = reopened.store.calibration(1)[("r", "a", -5)]
    for named, store in ((True, ":memory:"), (False, ":memory:")):
        with Tracker(store, personal_min=6) as fresh:
            fresh.seed(labels, rows, motions, groups=groups if named else None)
            fresh_scores = fresh.store.calibration(1)[("r", "a", -5)]
        assert np.array_equal(fresh_scores, computed) == named
    engine = sa.create_engine(f"sqlite:///{path}")
    for damage, named in (
        (b"\x00" * 8, "'b'"),
        (np.array([np.inf] * 28).tobytes(), "'b'"),
        (b"\x00" * 5, "seed 1 \\('g', 'b', 0\\)"),  # not whole float64 values
    ):
        with engine.begin() as connection:
            connection.execute(
                sa.update(seed_calibration)
                .where(seed_calibration.c.kind == "g", seed_calibration.c.label == "b")
                .values(scores=damage)
            )
        with pytest.raises(StoreError, match=named):
            Tracker(path)
    engine.dispose()


def test_an_own_class_whose_subjects_barely_repeat_keeps_finite_thresholds() -> None:
    """Where the class's within-subject scores cannot calibrate it, the class's own
    draws or the pool of every class do, as for the population's class."""
    rng = np.random.default_rng(4)
    rows = np.concatenate([rng.normal(size=(6, 4)), rng.normal(size=(60, 4)) + 9])
    rows[36:] += 9
    labels = ["a"] * 6 + ["b"] * 30 + ["c"] * 30
    groups = [0, 0, 1, 1, 2, 2, *range(3, 63)]  # only a's subjects repeat, twice
    motions = np.exp(rng.normal(0, 0.1, size=(66, 19)))
    with Tracker(":memory:") as tracker:
        tracker.seed(labels, rows, motions, groups=groups)
        tracker.observe_many("u", rows[:6] + 0.1, motions[:6], labels=["a"] * 6)
        probe = tracker.predict("u", rows[0] - 15.0, motions[0])
    assert probe.label == "a" and np.isfinite(probe.t_unseen) and probe.n_calibration > 6
    assert probe.state.value != "seen"


@pytest.mark.parametrize("size", [-1, 2, 3])
def test_a_seed_class_of_few_members_takes_the_pool_however_many_draws(size) -> None:
    """r's draws at a small size number hundreds, but a class of 6 members holds out
    6 performances: too few to show r's tail at alpha 0.05 (19 are the fewest), so
    the class is calibrated by the pool of every class; one of 40 by its own draws."""
    rng = np.random.default_rng(5)
    rows = np.concatenate([rng.normal(size=(6, 8)), rng.normal(size=(40, 8)) + 9])
    labels = ["small"] * 6 + ["large"] * 40
    motions = np.exp(rng.normal(0, 0.1, size=(46, 19)))
    with Tracker(":memory:", personal_min=2) as tracker:
        tracker.seed(labels, rows, motions)
        population = tracker._require_population()
        own = population.scores[("r", "small", size)]
        assert own.shape[0] >= 19  # draws enough to count as a calibration themselves
        np.testing.assert_array_equal(
            population.r_scores("small", size), population.scores[("r", None, size)]
        )
        np.testing.assert_array_equal(
            population.r_scores("large", size), population.scores[("r", "large", size)]
        )


def test_an_own_class_calibrates_on_its_repetitions_only_where_enough_members_repeat() -> None:
    """Its within-subject draws hold out only the members of subjects who repeat the
    class: 6 of class a's 25 here (too few at alpha 0.05), so a's own draws, which
    hold out all 25, calibrate a user's class of a; b's 30 all repeat."""
    rng = np.random.default_rng(6)
    rows = np.concatenate([rng.normal(size=(25, 4)), rng.normal(size=(30, 4)) + 9])
    labels = ["a"] * 25 + ["b"] * 30
    groups = [0, 0, 0, 1, 1, 1, *range(2, 21), *[21, 22, 23] * 10]
    motions = np.exp(rng.normal(0, 0.1, size=(55, 19)))
    with Tracker(":memory:") as tracker:
        tracker.seed(labels, rows, motions, groups=groups)
        population = tracker._require_population()
        assert population.repeating("a") == 6 and population.repeating("b") == 30
        for size in (2, 5):
            assert population.scores[("o", "a", size)].shape[0] >= 19
            np.testing.assert_array_equal(
                population.r_scores("a", size, own_class=True), population.scores[("r", "a", size)]
            )
            np.testing.assert_array_equal(
                population.r_scores("b", size, own_class=True), population.scores[("o", "b", size)]
            )


def test_nearest_others_are_the_nearest_centres_in_their_order() -> None:
    centre = np.zeros(2)
    others = np.array([[5.0, 0], [1.0, 0], [0, 3.0], [0, -2.0], [9.0, 9.0], [0, 1.5]])
    assert nearest_others(centre, others) == [1, 2, 3, 5]  # NEAREST_OTHERS = 4
    assert nearest_others(centre, others[:3]) == [0, 1, 2]  # no more than there are
    assert nearest_others(centre, np.empty((0, 2))) == []
