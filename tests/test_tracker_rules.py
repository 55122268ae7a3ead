"""Tracker(rule=...): a nonconformity rule decides, on its own cross-fitted calibration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from adlstate import ParameterError, Tracker
from adlstate.calibration import conformal_thresholds
from adlstate.nonconformity import (
    ClassifierHead,
    Mahalanobis,
    NearestMembers,
    SubspaceResidual,
    cross_fitted_scores,
)
from adlstate.simulate import World

RULES = [NearestMembers(3), Mahalanobis(), SubspaceResidual()]


@pytest.mark.parametrize("rule", RULES, ids=lambda rule: rule.name)
@pytest.mark.parametrize("world_seed", [11, 12])
def test_typical_performances_are_flagged_at_most_at_alpha_and_new_ones_unseen(
    rule, world_seed
) -> None:
    world = World(dim=16, n_adls=5, seed=world_seed)
    tracker = Tracker(rule=rule)
    tracker.seed(*world.seed_set(per_class=60))
    known = []
    for label in world.labels:
        e, m = world.performances(label, 60)
        known += tracker.observe_many(f"user {label}", e, m).states.tolist()
    novel_e, novel_m = world.novel(100)
    novel = tracker.observe_many("new", novel_e, novel_m).states.tolist()
    tracker.close()
    n = len(known)
    # alpha + the finite-sample term + three standard errors of the measured rate
    bound = 0.05 + 1 / 61 + 3 * math.sqrt(0.05 * 0.95 / n)
    assert known.count("unseen") / n <= bound
    assert known.count("atypical") / n <= bound
    assert novel.count("unseen") / len(novel) >= 0.9


def test_the_stored_score_and_thresholds_are_the_rules() -> None:
    world = World(dim=8, n_adls=3, seed=4)
    labels, embeddings, motions = world.seed_set(per_class=40)
    rule = NearestMembers(2)
    tracker = Tracker(rule=rule, calibration="class")
    tracker.seed(labels, embeddings, motions)
    e, m = world.performances("adl_01", 1)
    result = tracker.observe("ann", e[0], m[0])
    members = embeddings[np.asarray(labels) == result.label].astype(np.float32).astype(float)
    assert result.score == pytest.approx(rule.scores(e[:1], [members])[0, 0], rel=1e-6)
    t_unseen, t_atypical = conformal_thresholds(cross_fitted_scores(rule, members), 0.05, 0.05)
    assert (result.t_unseen, result.t_atypical) == pytest.approx((t_unseen, t_atypical))
    assert result.n_calibration == 40 and result.personal is False
    tracker.close()


def test_a_reopened_store_decides_with_the_rule_as_the_writer_did(tmp_path) -> None:
    world = World(dim=8, n_adls=3, seed=5)
    path = tmp_path / "rule.db"
    e, m = world.performances("adl_02", 12)
    with Tracker(path, rule=SubspaceResidual(2)) as writer:
        writer.seed(*world.seed_set(per_class=30))
        writer.observe_many("ann", e[:6], m[:6], labels=["adl_02"] * 6)
        before = [writer.predict("ann", e[i], m[i]) for i in range(6, 12)]
    with Tracker(path, rule=SubspaceResidual(2)) as reader:
        after = [reader.predict("ann", e[i], m[i]) for i in range(6, 12)]
    assert [(o.state, o.score, o.t_unseen) for o in before] == [
        (o.state, o.score, o.t_unseen) for o in after
    ]


def test_cross_fitted_scores_never_score_a_member_against_itself() -> None:
    members = np.random.default_rng(0).normal(size=(25, 4))
    held_out = cross_fitted_scores(NearestMembers(1), members)
    in_sample = NearestMembers(1).scores(members, [members])[:, 0]
    assert np.all(in_sample == 0.0) and np.all(held_out > 0.0)
    assert np.all(np.diff(held_out) >= 0.0)


@pytest.mark.parametrize("bad", ["knn", 3, NearestMembers])
def test_a_rule_that_is_not_a_nonconformity_is_refused_by_name(bad) -> None:
    with pytest.raises(ParameterError, match="'rule' parameter"):
        Tracker(rule=bad)


def gaussian_head(world: World, kind: str) -> ClassifierHead:
    # The classifier that knows the world: logit_k = log N(x; C_k, s_k^2 I) up to a constant.
    def logits(x: np.ndarray) -> np.ndarray:
        squared = ((x[:, None, :] - world.centres[None]) ** 2).sum(axis=2)
        return -squared / (2 * world.spreads**2) - world.dim * np.log(world.spreads)

    return ClassifierHead(logits, tuple(world.labels), kind)


@pytest.mark.parametrize("kind", ["max_logit", "energy"])
def test_a_classifier_head_decides_on_its_own_calibration(kind) -> None:
    world = World(dim=16, n_adls=5, seed=13)
    rule = gaussian_head(world, kind)
    tracker = Tracker(rule=rule)
    labels, embeddings, motions = world.seed_set(per_class=60)
    tracker.seed(labels, embeddings, motions)
    known = []
    for label in world.labels:
        e, m = world.performances(label, 60)
        made = tracker.observe_many(f"user {label}", e, m)
        known += made.states.tolist()
    e, m = world.performances("adl_02", 1)
    first = tracker.observe("ann", e[0], m[0])
    expected = rule.scores(e[:1], [], labels=[first.label])[0, 0]
    assert first.score == pytest.approx(expected, rel=1e-5)
    novel_e, novel_m = world.novel(100)
    novel = tracker.observe_many("new", novel_e, novel_m).states.tolist()
    tracker.close()
    n = len(known)
    bound = 0.05 + 1 / 301 + 3 * math.sqrt(0.05 * 0.95 / n)
    assert (known.count("unseen") + known.count("atypical")) / n <= bound
    assert novel.count("unseen") / len(novel) >= 0.9


def test_a_classifier_head_scores_by_label_and_refuses_what_it_cannot_score() -> None:
    head = ClassifierHead(lambda x: x[:, :3] * 2.0, ("a", "b", "c"))
    queries = np.arange(8.0).reshape(2, 4)
    np.testing.assert_array_equal(
        head.scores(queries, [], labels=["c", "a", "new"]),
        [[-4.0, 0.0, np.inf], [-12.0, -8.0, np.inf]],
    )
    energy = ClassifierHead(head.logits, head.labels, "energy").scores(
        queries, [], labels=["a", "b"]
    )
    assert energy[0, 0] == energy[0, 1] < -4.0  # one energy per query, below -max logit
    with pytest.raises(ParameterError, match="labels="):
        head.scores(queries, [])
    with pytest.raises(ParameterError, match=r"\(2, 3\).*\(2, 4\)"):
        ClassifierHead(lambda x: x, ("a", "b", "c")).scores(queries, [], labels=["a"])
    with pytest.raises(ParameterError, match="'softmax'"):
        ClassifierHead(head.logits, head.labels, "softmax")
    with pytest.raises(ParameterError, match="temperature"):
        ClassifierHead(head.logits, head.labels, "energy", 0.0)
    with pytest.raises(ParameterError, match="once"):
        ClassifierHead(head.logits, ("a", "a", "c"))
    with pytest.raises(ParameterError, match="pass label="):
        cross_fitted_scores(head, queries)
    np.testing.assert_array_equal(cross_fitted_scores(head, queries, label="b"), [-10.0, -2.0])
