"""Tracker.predict (decide, store nothing), refused unknown enrolment labels,
and Observations.to_dataframe."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from adlstate import UnknownLabelError
from adlstate.simulate import World

DECISION = ("state", "label", "s", "d_min", "d_k", "var_k", "n_k", "score", "p_value")
THRESHOLDS = ("t_unseen", "t_atypical", "n_calibration", "personal", "mean_motion")


@pytest.fixture
def world():
    return World(dim=12, n_adls=4, seed=23)


def _mixed(world, n_each: int = 4):
    """Known, novel and still performances, interleaved, with a style."""
    style = world.style(offset=0.8, spread=0.6)
    parts = [world.performances(label, n_each, style) for label in world.labels]
    parts += [world.novel(n_each, style), world.stillness(n_each)]
    embeddings = np.concatenate([p[0] for p in parts])
    motions = np.concatenate([p[1] for p in parts])
    order = np.random.default_rng(5).permutation(embeddings.shape[0])
    return embeddings[order], motions[order]


def _decision(observation):
    return tuple(getattr(observation, name) for name in DECISION + THRESHOLDS)


def test_predict_is_what_observe_then_decides_and_stores_nothing(
    store_url, make_tracker, world
) -> None:
    seed_set = world.seed_set(per_class=30)
    tracker = make_tracker(store_url, seed=seed_set)
    reference = make_tracker(seed=seed_set)
    embeddings, motions = _mixed(world)
    for i, (e, m) in enumerate(zip(embeddings, motions, strict=True)):
        before = tracker.store.count()
        predicted = tracker.predict("ann", e, m)
        assert tracker.store.count() == before  # nothing stored
        assert predicted.id == 0 and predicted.entered is None
        made = tracker.observe("ann", e, m, timestamp=float(i))
        assert _decision(predicted) == _decision(made), i
        # predicting changed nothing: a tracker that never predicted decides the same
        assert _decision(reference.observe("ann", e, m, timestamp=float(i))) == _decision(made)


def test_predict_for_an_unknown_user_creates_nobody(make_tracker, world) -> None:
    tracker = make_tracker(world=world, per_class=30)
    e, m = world.performances("adl_02", 1)
    predicted = tracker.predict("newcomer", e[0], m[0])
    assert tracker.users == [] and tracker.store.count() == 0
    assert _decision(predicted) == _decision(tracker.observe("newcomer", e[0], m[0]))


def test_predict_sees_what_another_tracker_stored(tmp_path, make_tracker, world) -> None:
    url = str(tmp_path / "shared.db")
    first = make_tracker(url, world=world, per_class=30)
    second = make_tracker(url, seed=False)
    e, m = world.performances("adl_00", 8)
    second.predict("ann", e[0], m[0])  # loads ann's (empty) space
    for i in range(7):
        first.observe("ann", e[i], m[i], label="adl_00", timestamp=float(i))
    assert _decision(second.predict("ann", e[7], m[7])) == _decision(
        first.predict("ann", e[7], m[7])
    )


def test_an_unknown_enrolment_label_is_refused_and_nothing_stored(
    store_url, make_tracker, world
) -> None:
    tracker = make_tracker(store_url, world=world, per_class=30)
    e, m = world.performances("adl_01", 3)
    with pytest.raises(UnknownLabelError, match=r"'adl_1'.*adl_00, adl_01.*new_activity=True"):
        tracker.observe("ann", e[0], m[0], label="adl_1")
    with pytest.raises(UnknownLabelError, match="'adl_1'"):
        tracker.observe_many("ann", e, m, labels=["adl_01", "adl_1", None])
    assert tracker.store.count() == 0 and tracker.users == []
    made = tracker.observe("ann", e[0], m[0], label="arm exercises", new_activity=True)
    assert made.entered == "arm exercises"
    # now ann's own activity: no flag needed for her, still refused for others
    assert tracker.observe("ann", e[1], m[1], label="arm exercises").entered == "arm exercises"
    assert "arm exercises" in tracker.activities("ann")
    assert "arm exercises" not in tracker.activities()
    with pytest.raises(UnknownLabelError, match="'arm exercises' for user 'bob'"):
        tracker.observe_many(["ann", "bob"], e[:2], m[:2], labels=["arm exercises"] * 2)
    assert tracker.store.count() == 2


def test_observations_to_dataframe_holds_every_attribute(make_tracker, world) -> None:
    pytest.importorskip("pandas")
    tracker = make_tracker(world=world, per_class=30)
    embeddings, motions = _mixed(world, 2)
    users = ["ann", "bob"] * (embeddings.shape[0] // 2)
    batch = tracker.observe_many(users, embeddings, motions, timestamps=range(len(users)))
    for observations in (batch, tracker.history("ann")):
        frame = observations.to_dataframe()
        names = [f.name for f in dataclasses.fields(observations[0])]
        assert list(frame.columns) == names and len(frame) == len(observations)
        for row, observation in zip(frame.itertuples(index=False), observations, strict=True):
            for name in names:
                expected, got = getattr(observation, name), getattr(row, name)
                if expected is None:
                    assert got is None or (isinstance(got, float) and np.isnan(got)), name
                elif name == "timestamp":
                    assert got.to_pydatetime() == expected
                else:
                    assert got == expected, name
    empty = tracker.observe_many("ann", embeddings[:0], motions[:0]).to_dataframe()
    assert len(empty) == 0
