"""A bound on the users a Tracker keeps in memory: evicted users reload exactly."""

from __future__ import annotations

import numpy as np
import pytest

from adlstate import ParameterError, Tracker
from adlstate.simulate import World

DIM = 16
USERS = [f"user_{i}" for i in range(6)]
COLUMNS = ["s", "d_min", "d_k", "var_k", "n_k", "score", "p_value", "t_unseen", "t_atypical"]


def play(tracker: Tracker, world: World, rng: np.random.Generator) -> None:
    """Labelled and unlabelled performances of six users, interleaved at random."""
    for step in range(240):
        user = USERS[int(rng.integers(len(USERS)))]
        label = world.labels[int(rng.integers(3))]
        e, m = world.performances(label, 3)
        if step % 7 == 0:
            tracker.observe_many(user, e, m, timestamps=[1e9 + step + k / 4 for k in range(3)])
        else:
            given = label if step % 3 == 0 else None
            tracker.observe(user, e[0], m[0], timestamp=1e9 + step, label=given)


@pytest.mark.parametrize("bound", [1, 2])
def test_evicted_users_decide_bit_for_bit_as_resident_ones(tmp_path, bound) -> None:
    world = World(dim=DIM, n_adls=5, seed=11)
    seed = world.seed_set(per_class=40)
    histories = []
    for name, limit in (("bounded", bound), ("unbounded", None)):
        # own calibration from 3 labelled performances: reloads must restore it too
        with Tracker(
            tmp_path / f"{name}.db", max_resident_users=limit, own_calibration_min=3
        ) as tracker:
            tracker.seed(*seed)
            play(tracker, World(dim=DIM, n_adls=5, seed=3), np.random.default_rng(5))
            if limit is not None:
                assert len(tracker._users) <= limit
            else:
                assert len(tracker._users) == len(USERS)
            histories.append({user: tracker.history(user) for user in USERS})
    bounded, unbounded = histories
    for user in USERS:
        one, other = bounded[user], unbounded[user]
        assert len(one) == len(other) > 0
        assert list(one.states) == list(other.states)
        assert one.labels == other.labels
        for column in COLUMNS:
            assert one.column(column).tobytes() == other.column(column).tobytes(), column


def test_an_in_memory_store_reloads_an_evicted_users_members_inside_the_write() -> None:
    # An evicted user reloads from the class snapshot; the first row that joins
    # the class reads its members while the write transaction is open. An
    # in-memory database is one connection, and that read began a second
    # transaction on it ("cannot start a transaction within a transaction").
    world = World(dim=DIM, n_adls=3, seed=1)
    seed = world.seed_set(per_class=30)
    enrolled, enrolled_motion = world.performances(world.labels[0], 70)
    other, other_motion = world.performances(world.labels[1], 1)
    again, again_motion = world.performances(world.labels[0], 1)
    decided = []
    for bound in (1, None):
        with Tracker(":memory:", max_resident_users=bound) as tracker:
            tracker.seed(*seed)
            tracker.observe_many("ann", enrolled, enrolled_motion, labels=[world.labels[0]] * 70)
            tracker.observe("bob", other[0], other_motion[0])  # evicts ann at bound 1
            made = tracker.observe("ann", again[0], again_motion[0], label=world.labels[0])
            decided.append((made.state, made.score, made.d_k, len(tracker.history("ann"))))
    assert decided[0] == decided[1]
    assert decided[0][3] == 71


def test_flush_writes_only_changed_classes_and_reopens_alike(durable_url) -> None:
    # one transaction for several users' snapshots, on both backends
    world = World(dim=DIM, n_adls=5, seed=11)
    path = durable_url
    tracker = Tracker(path, max_resident_users=3)
    tracker.seed(*world.seed_set(per_class=40))
    play(tracker, World(dim=DIM, n_adls=5, seed=3), np.random.default_rng(8))
    tracker.flush()
    stale = [
        (user.name, label)
        for user in tracker._users.values()
        for label, own in user.own.items()
        if own.loaded and user.snapped.get(label) != own.count
    ]
    assert stale == []
    e, m = world.performances("adl_01", 1)
    expected = {user: tracker.predict(user, e[0], m[0]) for user in USERS}
    tracker.close()
    with Tracker(path) as reopened:
        for user in USERS:
            got = reopened.predict(user, e[0], m[0])
            assert (got.state, got.s, got.d_k, got.var_k) == (
                expected[user].state,
                expected[user].s,
                expected[user].d_k,
                expected[user].var_k,
            )


@pytest.mark.parametrize("bad", [0, -1, 1.5, "10", True])
def test_max_resident_users_is_validated(bad) -> None:
    with pytest.raises(ParameterError, match="max_resident_users"):
        Tracker(max_resident_users=bad)
