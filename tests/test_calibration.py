"""The decision rule's stated guarantee, over many random worlds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from adlstate import Tracker, calibration
from adlstate.simulate import World


def test_leave_one_out_scores_equal_a_direct_recomputation(rng) -> None:
    members = rng.normal(size=(40, 6)) * 3 + 10
    scores = calibration.leave_one_out_scores(members)
    for j in range(40):
        rest = np.delete(members, j, axis=0)
        centroid = rest.mean(axis=0)
        mean_distance = np.linalg.norm(rest - centroid, axis=1).mean()
        expected = calibration.normalised_ratio(
            np.linalg.norm(members[j] - centroid), mean_distance, 39
        )
        assert scores[j] == pytest.approx(expected, rel=1e-10)


@given(
    st.lists(st.floats(0, 10, allow_nan=False), min_size=1, max_size=60),
    st.floats(0.01, 0.5),
    st.floats(0.01, 0.5),
)
def test_thresholds_are_the_conformal_order_statistics(values, alpha_u, alpha_a) -> None:
    scores = np.sort(np.asarray(values))
    m = scores.shape[0]
    t_unseen, t_atypical = calibration.conformal_thresholds(scores, alpha_u, alpha_a)
    for threshold, alpha in ((t_unseen, alpha_u), (t_atypical, alpha_a)):
        rank = math.ceil((1 - alpha) * (m + 1))
        assert threshold == (scores[rank - 1] if rank <= m else math.inf)
        # a score above the threshold has a conformal p-value <= alpha
        if math.isfinite(threshold):
            assert calibration.p_value(np.nextafter(threshold, np.inf), scores) <= alpha + 1e-12


def false_alarm_rates(worlds: int, per_class: int, *, styled: bool, **tracker_options):
    flagged_unseen = flagged_atypical = total = 0
    sizes = []
    for index in range(worlds):
        rng = np.random.default_rng(1000 + index)
        world = World(
            dim=int(rng.integers(8, 33)),
            n_adls=int(rng.integers(3, 6)),
            separation=float(rng.uniform(5, 8)),
            seed=1000 + index,
        )
        tracker = Tracker(":memory:", **tracker_options)
        tracker.seed(*world.seed_set(per_class=per_class))
        style = (
            world.style(offset=float(rng.uniform(0, 1)), spread=float(rng.uniform(0.4, 1)))
            if styled
            else world.neutral()
        )
        if styled:  # the paper's protocol: five enrolment trials per ADL
            for label in world.labels:
                e, m = world.performances(label, 5, style)
                for i in range(5):
                    tracker.observe("user", e[i], m[i], label=label)
        for _ in range(30):
            for label in world.labels:
                e, m = world.performances(label, 1, style)
                made = tracker.observe("user", e[0], m[0])
                total += 1
                flagged_unseen += made.state == "unseen"
                flagged_atypical += made.state == "atypical"
                if made.n_calibration is not None:
                    sizes.append(made.n_calibration)
    return flagged_unseen / total, flagged_atypical / total, total, min(sizes)


@pytest.mark.parametrize("styled", [False, True], ids=["population-like users", "styled users"])
def test_false_alarms_stay_within_alpha_over_random_worlds(styled) -> None:
    # The guarantee's setting: typical performances exchangeable with the
    # calibration, classes updated by every performance not flagged unseen
    # (so that the decision does not censor the class it is measured on).
    alpha_u, alpha_a = 0.05, 0.05
    unseen, atypical, total, smallest = false_alarm_rates(
        10,
        250,
        styled=styled,
        update_on=("seen", "atypical"),
        alpha_unseen=alpha_u,
        alpha_atypical=alpha_a,
    )
    slack = 3 * math.sqrt(alpha_u * (1 - alpha_u) / total)  # Monte Carlo error, 3 sigma
    print(
        f"\n{total} typical performances: false unseen {unseen:.3f}, false atypical {atypical:.3f}"
    )
    assert unseen <= alpha_u + slack
    assert atypical <= alpha_a + 1 / (smallest + 1) + slack


@pytest.mark.slow
def test_false_alarms_over_many_worlds_and_the_default_policy() -> None:
    slack = 3 * math.sqrt(0.05 * 0.95 / 4000)
    for styled in (False, True):
        unseen, atypical, total, smallest = false_alarm_rates(
            40, 250, styled=styled, update_on=("seen", "atypical")
        )
        print(
            f"\nguarantee setting, styled={styled}: {total} performances, false unseen "
            f"{unseen:.4f}, false atypical {atypical:.4f}"
        )
        assert unseen <= 0.05 + slack
        assert atypical <= 0.05 + 1 / (smallest + 1) + slack
    # The default keeps atypical performances out of the habit; that censors
    # the class a little, and the docs state the excess this measures.
    unseen, atypical, total, _ = false_alarm_rates(40, 250, styled=True)
    print(f"default policy, styled users: false unseen {unseen:.4f}, false atypical {atypical:.4f}")
    assert unseen <= 0.05 + slack
    assert atypical <= 0.05 + 0.02


@given(
    st.lists(
        st.tuples(st.floats(0, 1e3), st.floats(0, 1e3), st.integers(2, 500)),
        min_size=1,
        max_size=20,
    )
)
def test_batch_and_single_scores_are_the_same_numbers(rows) -> None:
    distances, spreads, counts = (np.array(column) for column in zip(*rows, strict=True))
    batch = calibration.normalised_ratio(distances, spreads, counts)
    single = [calibration.normalised_ratio(float(d), float(s), int(n)) for d, s, n in rows]
    np.testing.assert_array_equal(batch, single)
    scores = np.sort(np.asarray(spreads))
    np.testing.assert_array_equal(
        calibration.p_value(batch, scores), [calibration.p_value(x, scores) for x in single]
    )


@given(st.integers(3, 80), st.integers(3, 100))
def test_calibration_size_counts_the_population_scores(total, n) -> None:
    members = np.random.default_rng(total).normal(size=(total, 4))
    scores = calibration.population_scores(members, n, np.random.default_rng(0))
    assert calibration.calibration_size(total, n) == scores.shape[0]


def test_pooled_small_seeds_keep_false_alarms_within_alpha() -> None:
    # Classes of one shape (the simulated worlds' isotropic classes): the
    # setting in which pooling is exchangeable.
    unseen, atypical, total, smallest = false_alarm_rates(
        10, 12, styled=False, update_on=("seen", "atypical")
    )
    slack = 3 * math.sqrt(0.05 * 0.95 / total)
    assert smallest >= 36  # pooled over at least three classes of 12
    assert unseen <= 0.05 + slack
    assert atypical <= 0.05 + 1 / (smallest + 1) + slack


def test_grouped_few_shot_scores_enumerate_within_subject_pairs() -> None:
    members = np.array([[0.0, 0.0], [1.0, 0.0], [10.0, 0.0], [10.0, 3.0], [20.0, 0.0]])
    groups = np.array([0, 0, 1, 1, 2])  # subject 2 has one trial: no pair
    scores = calibration.grouped_few_shot_scores(members, groups, 1, np.random.default_rng(0))
    assert scores is not None
    mean_distance = np.linalg.norm(members - members.mean(axis=0), axis=1).mean()
    expected = np.sort(np.array([1.0, 1.0, 3.0, 3.0]) / mean_distance * np.sqrt(0.5))
    np.testing.assert_allclose(scores, expected)
    assert calibration.grouped_few_shot_scores(members, groups, 2, np.random.default_rng(0)) is None


def test_grouped_few_shot_scores_sample_when_combinations_are_many() -> None:
    rng = np.random.default_rng(1)
    members = rng.normal(size=(60, 3))
    groups = np.repeat(np.arange(3), 20)
    scores = calibration.grouped_few_shot_scores(members, groups, 2, rng, draws=99)
    assert scores is not None and scores.shape == (99,)
    assert np.all(np.diff(scores) >= 0)


@pytest.mark.parametrize("grouped", [False, True], ids=["draws", "grouped draws"])
def test_few_shot_draws_name_the_member_each_ratio_holds_out(grouped) -> None:
    rng = np.random.default_rng(2)
    members = rng.normal(size=(24, 5))
    groups = np.repeat(np.arange(6), 4)
    found = (
        calibration.grouped_few_shot_draws(members, groups, 1, np.random.default_rng(3))
        if grouped
        else calibration.few_shot_draws(members, 1, np.random.default_rng(3), draws=50)
    )
    assert found is not None
    ratios, held = found
    scores = (
        calibration.grouped_few_shot_scores(members, groups, 1, np.random.default_rng(3))
        if grouped
        else calibration.few_shot_scores(members, 1, np.random.default_rng(3), draws=50)
    )
    np.testing.assert_array_equal(np.sort(ratios), scores)  # the same draws
    mean_distance = np.linalg.norm(members - members.mean(axis=0), axis=1).mean()
    # each ratio is its held-out member's distance to one other member
    distances = np.linalg.norm(members[held][:, None] - members[None], axis=2)
    nearest = np.abs(distances / mean_distance * np.sqrt(0.5) - ratios[:, None]).min(axis=1)
    assert nearest.max() < 1e-9


def test_held_out_range_ratios_equal_a_direct_recomputation() -> None:
    rng = np.random.default_rng(4)
    members = rng.normal(size=(12, 3))
    groups = np.repeat(np.arange(4), 3)
    np.testing.assert_allclose(
        calibration.held_out_range_ratios(members), calibration.leave_one_out_scores(members)
    )
    found = calibration.held_out_range_ratios(members, groups)
    for i in range(12):
        rest = members[groups != groups[i]]
        centre = rest.mean(axis=0)
        spread = np.linalg.norm(rest - centre, axis=1).mean()
        expected = np.linalg.norm(members[i] - centre) / spread * np.sqrt(8 / 10)
        assert found[i] == pytest.approx(expected)
