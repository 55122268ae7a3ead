"""adlstate.decider: a single observation is a batch of one."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import Tracker
from adlstate.observation import DECISION_COLUMNS
from adlstate.profile import UserProfile
from adlstate.simulate import World

WORLD = World(dim=12, n_adls=4, seed=21)


@pytest.fixture(scope="module")
def tracker():
    tracker = Tracker()
    tracker.seed(*WORLD.seed_set(per_class=30))
    labels = [label for label in WORLD.labels for _ in range(3)]
    e, m = WORLD.performances(WORLD.labels[0], len(labels))
    tracker.observe_many("ann", e, m, labels=labels)
    yield tracker
    tracker.close()


def profile_of(tracker: Tracker, name: str) -> UserProfile:
    # The tracker's own profile of the user, as observe decides against it.
    return tracker._user(name, create=False)


def batch(seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    parts = [WORLD.performances(WORLD.labels[i % 4], 1) for i in range(n)]
    e = np.concatenate([p[0] for p in parts]) + rng.normal(0, 1.0, (n, WORLD.dim)) * (
        rng.random((n, 1)) < 0.3
    )
    m = np.concatenate([p[1] for p in parts]) * rng.uniform(0.0, 3.0, (n, 1))
    return e, m


def tolerance(key: str) -> float:
    """How far a value of a row alone may lie from the same row's in a batch.

    A block's products sum in another order than one row's. b (off_span) is
    a ratio whose denominator, the offset's energy along the class's own
    directions, is a small projection of a long offset when the offset lies
    off them: its relative error is eps times their ratio (1.4e-12 measured
    at b = 3.2e7).
    """
    return 1e-9 if key == "off_span" else 1e-12


@settings(max_examples=25)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 12))
def test_a_batch_decides_each_row_as_a_batch_of_one_would(tracker, seed, n) -> None:
    decider = tracker._require_decider()
    profile = profile_of(tracker, "ann")
    e, m = batch(seed, n)
    means = m.mean(axis=1)
    together = decider.decide(profile, e, means)
    assert set(together) == set(DECISION_COLUMNS)
    for i in range(n):
        alone = decider.decide(profile, e[i : i + 1], means[i : i + 1])
        assert alone["state"] == [together["state"][i]]
        assert alone["label"] == [together["label"][i]]
        assert alone["t_shape"] == [together["t_shape"][i]]
        assert alone["t_lean"] == [together["t_lean"][i]]
        for key in ("d_min", "d_k", "score", "p_value", "t_unseen", "off_span", "lean"):
            a, b = alone[key][0], together[key][i]
            assert (a is None) == (b is None), key
            if a is not None:
                assert a == pytest.approx(b, rel=tolerance(key), abs=1e-12), key


def test_gated_rows_are_non_adl_with_no_values_and_the_rest_decided(tracker) -> None:
    decider = tracker._require_decider()
    profile = profile_of(tracker, "ann")
    e, m = batch(3, 4)
    means = m.mean(axis=1)
    means[[0, 2]] = tracker.gate.m_min  # at M_min: gated (eq. 3)
    columns = decider.decide(profile, e, means)
    assert [columns["state"][i] for i in (0, 2)] == [0, 0]
    assert all(columns[key][i] is None for key in DECISION_COLUMNS[1:] for i in (0, 2))
    assert all(columns["score"][i] is not None for i in (1, 3))
    everything = decider.decide(profile, e, np.full(4, tracker.gate.m_min))
    assert everything["state"] == [0] * 4 and everything["d_min"] == [None] * 4


def test_the_population_range_of_a_shapeless_class_is_around_the_populations_centre() -> None:
    # Isotropic classes: b cannot tell, so the population's range splits a far
    # performance. A user who enrolled 3 D_k away from the population's centre,
    # performing the ADL just as the population does, is unusual for themselves
    # but covered by other people: atypical. The same distance from the user on
    # the far side, beyond everyone: unseen.
    rng = np.random.default_rng(7)
    dim, per_class = 8, 200
    centres = np.eye(3, dim) * 60.0
    labels = [f"adl_{j}" for j in range(3) for _ in range(per_class)]
    seed = np.concatenate([c + rng.normal(size=(per_class, dim)) for c in centres])
    tracker = Tracker(alpha_unseen=0.05, alpha_atypical=0.05)
    try:
        tracker.seed(labels, seed, rng.uniform(0.5, 1.5, (len(labels), 19)))
        decider = tracker._require_decider()
        assert all(decider._range[label][0] for label in ("adl_0", "adl_1", "adl_2"))
        spread = np.linalg.norm(seed[:per_class] - seed[:per_class].mean(axis=0), axis=1).mean()
        offset = np.zeros(dim)
        offset[5] = 3.0 * spread
        tracker.observe_many(
            "bo", centres + offset, np.ones((3, 19)), labels=["adl_0", "adl_1", "adl_2"]
        )
        like_everyone, beyond_everyone = tracker.observe_many(
            "bo", np.stack([centres[0], centres[0] + 2 * offset]), np.ones((2, 19))
        )
        assert like_everyone.label == beyond_everyone.label == "adl_0"
        assert like_everyone.score == pytest.approx(beyond_everyone.score)
        assert like_everyone.score > like_everyone.t_unseen
        assert like_everyone.state.value == "atypical"
        assert beyond_everyone.state.value == "unseen"
    finally:
        tracker.close()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10**6), user=st.sampled_from(["ann", "new"]))
def test_a_row_alone_is_its_row_of_the_batch_exactly(tracker, seed, user) -> None:
    # observe's case (a batch of one: the scalar paths of the decision's functions)
    # against the same row among others (their array paths): the same values of
    # the same types, gated, few-shot, own class, far or not. Floats may differ in
    # the last bits where a block's products sum in another order than one row's
    # (the space's search and S, b's whitening); states and labels may not.
    decider = tracker._require_decider()
    profile = profile_of(tracker, "ann") if user == "ann" else tracker._profile(0, user)
    e, m = batch(seed, 12)
    means = m.mean(axis=1)
    means[seed % 12] = tracker.gate.m_min
    together = decider.decide(profile, e, means)
    far = 0
    for i in range(12):
        alone = decider.decide(profile, e[i : i + 1], means[i : i + 1])
        assert list(alone) == list(together)
        for key, column in together.items():
            assert type(alone[key][0]) is type(column[i]), key
            if isinstance(column[i], float):
                assert alone[key][0] == pytest.approx(column[i], rel=tolerance(key), abs=1e-12), key
            else:
                assert alone[key] == [column[i]], key
        far += alone["off_span"][0] is not None
    if user == "ann":
        assert far > 0  # the noisy rows of batch() reach the second number


def test_a_few_shot_centre_of_a_shapeless_class_tests_step_2_at_one_level(tmp_path) -> None:
    # Isotropic classes: step 2 is r and the range; at a few-shot centre both
    # thresholds are scaled by the joint calibration's factor (stored t_unseen is
    # the scaled one). A store calibrated without the range of r's draws keeps
    # the two tests apart (factor 1), as it decided before.
    import sqlalchemy as sa

    from adlstate import calibration
    from adlstate.store.schema import seed_calibration

    rng = np.random.default_rng(8)
    dim, per_class = 8, 100
    centres = np.eye(3, dim) * 60.0
    labels = [f"adl_{j}" for j in range(3) for _ in range(per_class)]
    seed = np.concatenate([c + rng.normal(size=(per_class, dim)) for c in centres])
    path = tmp_path / "store.db"
    unscaled: dict[str, float] = {}
    with Tracker(path, alpha_unseen=0.05, alpha_atypical=0.05) as tracker:
        tracker.seed(labels, seed, rng.uniform(0.5, 1.5, (len(labels), 19)))
        decider = tracker._require_decider()
        assert set(decider._joint) == {(f"adl_{j}", -n) for j in range(3) for n in range(1, 5)}
        assert all(0.0 < scale < 1.0 for scale in decider._joint.values())
        tracker.observe_many("ann", centres, np.ones((3, 19)), labels=labels[::per_class])
        made = tracker.observe("ann", centres[0] + rng.normal(size=dim), np.ones(19))
        scores = decider.population.r_scores(made.label, -1)
        unscaled[made.label] = calibration.conformal_thresholds(scores, 0.05, 0.05)[0]
        scale = decider._joint[(made.label, -1)]
        assert made.t_unseen == pytest.approx(scale * unscaled[made.label])
        with tracker.store.transaction() as connection:
            connection.execute(sa.delete(seed_calibration).where(seed_calibration.c.kind == "p"))
    with Tracker(path, alpha_unseen=0.05, alpha_atypical=0.05) as reopened:
        assert reopened._require_decider()._joint == {}
        made = reopened.observe("bea", centres[0], np.ones(19), label="adl_0")
        made = reopened.observe("bea", centres[0] + rng.normal(size=dim), np.ones(19))
        assert made.t_unseen == pytest.approx(unscaled[made.label])


def two_classes(spread_along: float, dim: int) -> Tracker:
    """Class a at the origin varying along the direction to class b (sd
    ``spread_along``, 0.3 across), class b 8 away along it (sd 1 in every direction)."""
    rng = np.random.default_rng(8)
    a = rng.normal(0, 0.3, (120, dim))
    a[:, 0] = rng.normal(0, spread_along, 120)
    b = rng.normal(0, 1.0, (120, dim))
    b[:, 0] += 8.0
    tracker = Tracker()
    tracker.seed(
        ["a"] * 120 + ["b"] * 120,
        np.concatenate([a, b]),
        np.exp(rng.normal(np.log(0.4), 0.1, (240, 19))),
    )
    return tracker


def test_the_lean_decides_only_where_its_split_tells_members_from_offsets_to_others() -> None:
    # a's members lean at b as much as offsets to b's members do: no usable split
    varying = two_classes(spread_along=3.0, dim=16)
    assert varying._require_decider().t_lean["a"] == np.inf
    varying.close()
    # a varies across, not towards b: the split lies between its members' leans and
    # those of the offsets to b's members
    across = two_classes(spread_along=0.3, dim=16)
    decider = across._require_decider()
    members = decider.population.members["a"]
    offsets = members - members.mean(axis=0)
    typical = (offsets / np.linalg.norm(offsets, axis=1, keepdims=True)) @ decider._towards["a"].T
    b = decider.population.members["b"] - members.mean(axis=0)
    towards = (b / np.linalg.norm(b, axis=1, keepdims=True)) @ decider._towards["a"].T
    assert typical.max() < decider.t_lean["a"] < towards.min()
    across.close()
