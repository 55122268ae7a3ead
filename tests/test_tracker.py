from __future__ import annotations

import dataclasses
import math
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from adlstate import (
    AlreadySeededError,
    DimensionMismatchError,
    NonFiniteError,
    NotSeededError,
    ParameterError,
    ShapeError,
    StoreError,
    UnknownUserError,
)
from adlstate.calibration import calibration_size
from adlstate.simulate import World
from adlstate.store.codec import CorruptDataError
from adlstate.tracker import State, Tracker

DIM = 16


@pytest.fixture
def world():
    return World(dim=DIM, n_adls=5, seed=11)


@pytest.fixture
def tracker(make_tracker, store_url, world):
    return make_tracker(store_url, world=world, per_class=40)


def test_typical_known_and_still_performances(tracker, world) -> None:
    embeddings, motions = world.performances("adl_02", 20)
    states = [tracker.observe("ann", e, m).state for e, m in zip(embeddings, motions, strict=True)]
    assert states.count(State.SEEN) >= 15
    still_e, still_m = world.stillness(1)
    still = tracker.observe("ann", still_e[0], still_m[0])
    assert still.state is State.NON_ADL and still.label is None and still.s is None
    assert still.entered is None
    novel_e, novel_m = world.novel(1)
    assert tracker.observe("ann", novel_e[0], novel_m[0]).state is State.UNSEEN


def test_observation_fields_and_history(tracker, world) -> None:
    e, m = world.performances("adl_01", 3)
    start = datetime(2026, 1, 5, 9, 30, tzinfo=UTC)
    made = [
        tracker.observe("ann", e[i], m[i], timestamp=start + timedelta(days=2 - i))
        for i in range(3)
    ]
    first = made[0]
    assert first.label == "adl_01" and first.user == "ann"
    assert first.timestamp == start + timedelta(days=2)
    assert first.s == pytest.approx(first.d_min / first.d_k / first.var_k)
    assert first.mean_motion == pytest.approx(float(np.float32(m[0]).astype(np.float64).mean()))
    assert first.n_calibration > 0 and first.t_unseen >= first.t_atypical > 0
    assert "adl_01" in first.explain()
    history = tracker.history("ann")
    assert [o.id for o in history] == [made[2].id, made[1].id, made[0].id]  # oldest first
    assert history[2] == first
    assert len({o.id for o in made}) == 3


def test_a_closed_store_refuses_every_read_and_write_and_a_new_tracker(tmp_path, world) -> None:
    # its engine, disposed, would open new connections: closed stays closed
    path = tmp_path / "closed.db"
    tracker = Tracker(path)
    tracker.seed(*world.seed_set(per_class=20))
    e, m = world.performances(world.labels[0], 2)
    tracker.observe("ann", e[0], m[0])
    tracker.close()
    assert tracker.store.closed
    for call in (
        lambda: tracker.observe("ann", e[1], m[1]),
        lambda: tracker.history("ann"),
        lambda: tracker.trend("ann"),
        lambda: tracker.store.count(),
        lambda: tracker.store.users(),
        lambda: Tracker(tracker.store),
    ):
        with pytest.raises(StoreError, match="closed"):
            call()
    with Tracker(path) as reopened:  # the file is intact
        assert len(reopened.history("ann")) == 1


def test_a_tracker_that_cannot_open_its_seed_closes_the_store_it_opened(
    tmp_path, world, monkeypatch
) -> None:
    import sqlalchemy as sa

    from adlstate.store import Store
    from adlstate.store.schema import seed_calibration

    path = tmp_path / "damaged.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=20))
    engine = sa.create_engine(f"sqlite:///{path}")
    with engine.begin() as connection:  # not whole float64 values
        connection.execute(
            sa.update(seed_calibration)
            .where(seed_calibration.c.kind == "r")
            .values(scores=b"\x00" * 5)
        )
    engine.dispose()
    opened: list[Store] = []
    real_init = Store.__init__

    def recording(self, *args, **kwargs) -> None:
        real_init(self, *args, **kwargs)
        opened.append(self)

    monkeypatch.setattr(Store, "__init__", recording)
    with pytest.raises(StoreError, match="not whole float64 values"):
        Tracker(path)
    assert len(opened) == 1 and opened[0].closed
    store = Store(path)  # a caller's store is the caller's to close
    with pytest.raises(StoreError, match="not whole float64 values"):
        Tracker(store)
    assert not store.closed
    store.close()


def test_observe_before_seed_and_bad_input_store_nothing(make_tracker, store_url, world) -> None:
    tracker = make_tracker(store_url, seed=False)
    with pytest.raises(NotSeededError):
        tracker.observe("ann", np.zeros(DIM), np.ones(19))
    labels, seed_embeddings, seed_motions = world.seed_set(per_class=10)
    seed_motions[4, 2] = -1e39
    with pytest.raises(NonFiniteError, match=r"'motions'.*float32"):
        tracker.seed(labels, seed_embeddings, seed_motions)
    assert tracker.seed_version is None
    seed_motions[4, 2] = 0.5
    tracker.seed(labels, seed_embeddings, seed_motions)
    e, m = world.performances("adl_00", 1)
    huge = e[0].copy()
    huge[3] = 1e39  # finite, but not in float32, the storage format
    bad = [
        (lambda: tracker.observe("ann", np.zeros(DIM + 1), m[0]), DimensionMismatchError, "17"),
        (lambda: tracker.observe("ann", e[0], np.ones(18)), DimensionMismatchError, "19 joints"),
        (lambda: tracker.observe("ann", np.full(DIM, np.nan), m[0]), NonFiniteError, "nan"),
        (lambda: tracker.observe("ann", huge, m[0]), NonFiniteError, "got 1e+39 at index (3,)"),
        (lambda: tracker.observe("ann", e[0], -m[0]), ParameterError, "negative"),
        (lambda: tracker.observe("ann", e[0], m[0], label=7), ParameterError, "'label'"),
        (lambda: tracker.observe("ann", e[0], m[0], timestamp="noon"), ParameterError, "timestamp"),
        (lambda: tracker.observe("", e[0], m[0]), ParameterError, "user"),
        (lambda: tracker.observe_many("ann", e, m, labels=[None, None]), ShapeError, "one entry"),
    ]
    for call, error, fragment in bad:
        with pytest.raises(error) as caught:
            call()
        assert fragment in str(caught.value)
    assert tracker.store.count() == 0


def test_unregistered_users_are_refused_when_asked(make_tracker, store_url, world) -> None:
    tracker = make_tracker(store_url, world=world, per_class=10, register_users=False)
    e, m = world.performances("adl_00", 1)
    with pytest.raises(UnknownUserError, match="'bob'"):
        tracker.observe("bob", e[0], m[0])
    tracker.register("bob")
    assert tracker.observe("bob", e[0], m[0]).user == "bob"
    with pytest.raises(UnknownUserError, match="'carol'"):
        tracker.history("carol")


def test_seeding_again_is_explicit_and_versioned(tracker, world) -> None:
    first = tracker.seed_version
    with pytest.raises(AlreadySeededError, match="reseed=True") as refused:
        tracker.seed(*world.seed_set(per_class=10))
    assert refused.value.value == first and tracker.seed_version == first
    second = tracker.seed(*world.seed_set(per_class=10), reseed=True)
    assert second > first and tracker.seed_version == second
    with pytest.raises(DimensionMismatchError):
        tracker.seed(["a"] * 3, np.zeros((3, DIM + 2)), np.ones((3, 19)), reseed=True)
    with pytest.raises(ParameterError, match="at least 3"):
        tracker.seed(["a", "a", "b", "b", "b"], np.zeros((5, DIM)), np.ones((5, 19)), reseed=True)


def test_enrolment_builds_a_personal_class(tracker, world) -> None:
    style = world.style(offset=1.0, spread=0.5)
    e, m = world.performances("adl_03", 5, style)
    for i in range(5):
        made = tracker.observe("ann", e[i], m[i], label="adl_03")
        assert made.entered == "adl_03" and made.given_label == "adl_03"
    e, m = world.performances("adl_03", 80, style)
    results = [tracker.observe("ann", e[i], m[i]) for i in range(80)]
    # alpha 0.05 each and the gate's tails: about 87% seen expected
    assert sum(o.state is State.SEEN for o in results) >= 64
    assert results[-1].n_k > 5  # seen performances joined the user's own class
    # the population, and so another user, is untouched
    other = tracker.observe("bob", *(x[0] for x in world.performances("adl_03", 1)))
    assert other.n_k == 40


def test_a_user_with_a_personal_style_is_adapted_to(tracker, world) -> None:
    style = world.style(offset=0.6, spread=0.5)
    e, m = world.performances("adl_04", 40, style)
    states = [tracker.observe("ann", e[i], m[i]).state for i in range(40)]
    assert states[-10:].count(State.SEEN) >= 8, states


def test_users_never_touch_each_other(make_tracker, world) -> None:
    stream_e, stream_m = world.performances("adl_01", 15)
    noise_e, noise_m = world.performances("adl_01", 30, world.style(offset=0.4, spread=0.5))

    def decisions(with_other: bool):
        tracker = make_tracker(world=World(dim=DIM, n_adls=5, seed=11), per_class=40)
        out = []
        for i in range(15):
            if with_other:
                tracker.observe("other", noise_e[2 * i], noise_m[2 * i], label="adl_01")
                tracker.observe("other", noise_e[2 * i + 1], noise_m[2 * i + 1])
            out.append(tracker.observe("ann", stream_e[i], stream_m[i]))
        return [(o.state, o.s, o.d_k, o.n_k) for o in out]

    assert decisions(True) == decisions(False)


def test_non_adl_is_stored_with_its_motion_but_enters_nothing(tracker, world) -> None:
    e, m = world.stillness(3)
    for i in range(3):
        assert tracker.observe("ann", e[i], m[i]).entered is None
    motions = tracker.store.history(tracker.store.user_id("ann"))["motion"]
    np.testing.assert_array_equal(motions, m.astype(np.float32))


def test_a_high_motion_known_performance_is_atypical(tracker, world) -> None:
    e, _ = world.performances("adl_00", 1)
    result = tracker.observe("ann", e[0], np.full(19, tracker.gate.m_max * 1.5))
    assert result.state is State.ATYPICAL and result.label == "adl_00"


def test_an_empty_batch_stores_nothing_and_comes_back_empty(tracker, world) -> None:
    e, m = world.performances("adl_00", 1)
    tracker.observe("ann", e[0], m[0])
    for user in ("ann", []):
        empty = tracker.observe_many(user, np.empty((0, DIM)), np.empty((0, 19)))
        assert len(empty) == 0 and list(empty) == [] and empty.states.shape == (0,)
        assert empty.column("d_k").shape == (0,) and empty.labels == []
    assert len(tracker.history("ann")) == 1
    assert tracker.store.count() == 1


def test_observe_many_decides_against_the_space_at_batch_start(
    make_tracker, store_url, world
) -> None:
    # With no updates, deciding against the batch's starting space is deciding
    # one by one.
    seed = world.seed_set(per_class=40)
    parts = [world.performances("adl_02", 8), world.stillness(2), world.novel(2)]
    e = np.concatenate([part[0] for part in parts])
    m = np.concatenate([part[1] for part in parts])
    m[3] *= 50.0  # past M_max: atypical
    order = np.random.default_rng(3).permutation(12)  # gated rows among the others
    e, m = e[order], m[order]
    one = make_tracker(seed=seed, update_on=(), adapt=False)
    many = make_tracker(store_url, seed=seed, update_on=(), adapt=False)
    one_by_one = [one.observe("ann", e[i], m[i], timestamp=1000.0 + i) for i in range(12)]
    batch = many.observe_many("ann", e, m, timestamps=1000.0 + np.arange(12))
    assert len(batch) == 12
    assert {o.state for o in batch} == {State.SEEN, State.NON_ADL, State.UNSEEN, State.ATYPICAL}
    # D_min comes from a GEMV one by one and a GEMM in a batch: the last bits may differ
    rounded = ("s", "d_min", "score", "off_span")
    for a, b in zip(one_by_one, batch, strict=True):
        same = {name: getattr(a, name) for name in rounded}
        assert a == dataclasses.replace(b, id=a.id, **same)
        for name in rounded:
            if getattr(a, name) is None:  # gated: no score at all, in both
                assert getattr(b, name) is None
            else:
                assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-12)
    assert list(batch.states) == [o.state.value for o in one_by_one]
    with pytest.raises(ParameterError, match="nan"):
        many.observe_many("ann", e[:2], m[:2], timestamps=np.array([1.0, np.nan]))
    assert len(many.history("ann")) == 12


def test_a_seed_of_named_subjects_decides_alike_reopened(make_tracker, durable_url) -> None:
    """The subjects stored with the seed: a reopened tracker (SQLite or PostgreSQL)
    calibrates few-shot centres and the user's own classes within subjects, as the
    writer did, and decides bit for bit alike."""
    rng = np.random.default_rng(8)
    centres = rng.normal(size=(3, 12)) * 20
    subjects = rng.normal(size=(5, 3, 12)) * 2
    rows = np.concatenate(
        [centres[j] + subjects[s, j] + rng.normal(size=(6, 12)) for s in range(5) for j in range(3)]
    )
    labels = [f"adl_{j}" for s in range(5) for j in range(3) for _ in range(6)]
    groups = [f"subject {4 - s}" for s in range(5) for _ in range(18)]
    motions = np.exp(rng.normal(0, 0.1, size=(len(labels), 19)))
    user = centres + rng.normal(size=(3, 12)) * 2
    plan = [(f"adl_{j}", user[j] + rng.normal(size=12)) for _ in range(8) for j in range(3)]
    plan += [
        (None, user[j] + rng.normal(size=12) * (1 + i % 3)) for i in range(30) for j in (i % 3,)
    ]

    def run(tracker, steps):
        return [
            tracker.observe("ann", e, motions[0], label=label, timestamp=float(t))
            for t, (label, e) in steps
        ]

    steps = list(enumerate(plan))
    reference = make_tracker(seed=False)
    reference.seed(labels, rows, motions, groups=groups)
    expected = run(reference, steps)
    first = make_tracker(durable_url, seed=False)
    first.seed(labels, rows, motions, groups=groups)
    got = run(first, steps[:30])
    first.close()
    got += run(make_tracker(durable_url, seed=False), steps[30:])
    anonymous = make_tracker(seed=False)
    anonymous.seed(labels, rows, motions)
    # own classes from the ninth trial on: calibrated otherwise without the subjects
    assert any(
        a.t_atypical != b.t_atypical
        for a, b in zip(expected[24:], run(anonymous, steps)[24:], strict=True)
    )
    for a, b in zip(expected, got, strict=True):
        assert (a.state, a.label, a.score, a.t_unseen, a.t_atypical, a.n_calibration) == (
            b.state,
            b.label,
            b.score,
            b.t_unseen,
            b.t_atypical,
            b.n_calibration,
        )


@pytest.mark.parametrize("personal_min", [5, 2])
def test_reopened_tracker_decides_exactly_as_the_writer(
    make_tracker, durable_url, world, personal_min
) -> None:
    style = world.style(offset=0.5, spread=0.6)
    streams = []
    for label in world.labels:
        e, m = world.performances(label, 12, style)
        streams += [(label, e[i], m[i]) for i in range(12)]
    order = np.random.default_rng(3).permutation(len(streams))
    plan = [streams[i] for i in order]
    seed = world.seed_set(per_class=40)

    reference = make_tracker(seed=seed, personal_min=personal_min)
    expected = []
    for i, (label, e, m) in enumerate(plan):
        given = label if i < 25 else None
        expected.append(reference.observe("ann", e, m, label=given, timestamp=float(i)))

    # not from make_tracker: its store is closed without the flush a close would do
    first = Tracker(durable_url, personal_min=personal_min)
    first.seed(*seed)
    got = [
        first.observe("ann", e, m, label=label if i < 25 else None, timestamp=float(i))
        for i, (label, e, m) in enumerate(plan[:40])
    ]
    first.store.close()  # no flush: the next tracker must cope with stale snapshots
    second = make_tracker(durable_url, seed=False, personal_min=personal_min)
    got += [
        second.observe("ann", e, m, label=None, timestamp=float(i + 40))
        for i, (label, e, m) in enumerate(plan[40:])
    ]
    for a, b in zip(expected, got, strict=True):
        assert (a.state, a.label, a.entered, a.s, a.d_k, a.var_k, a.n_k, a.score, a.t_unseen) == (
            b.state,
            b.label,
            b.entered,
            b.s,
            b.d_k,
            b.var_k,
            b.n_k,
            b.score,
            b.t_unseen,
        )
    second.close()
    third = make_tracker(durable_url, seed=False, personal_min=personal_min)  # snapshots
    e, m = world.performances("adl_01", 1, style)
    assert third.observe("ann", e[0], m[0]).score == reference.observe("ann", e[0], m[0]).score


def test_personal_min_left_to_the_seed_follows_its_subjects_and_reopens_alike(
    make_tracker, durable_url, world
) -> None:
    # 2 where the seed names its subjects (stored with it: a reopened tracker takes
    # the same), 5 where it does not; a personal_min given stays
    labels, embeddings, motions = world.seed_set(per_class=40)
    subjects = [i % 4 for i in range(len(labels))]
    e, m = world.performances("adl_00", 2, world.style(offset=0.5, spread=0.6))
    named = make_tracker(durable_url, seed=False)
    assert named.personal_min == 5  # no seed yet
    named.seed(labels, embeddings, motions, groups=subjects)
    assert named.personal_min == 2
    named.observe_many("ann", e, m, labels=["adl_00"] * 2)
    expected = dataclasses.replace(named.predict("ann", e[0] + 0.1, m[0]), timestamp=None)
    assert next(r for r in named.activity_table("ann") if r["adl"] == "adl_00")["space"] == "own"
    named.close()
    reopened = make_tracker(durable_url, seed=False)
    assert reopened.personal_min == 2
    got = reopened.predict("ann", e[0] + 0.1, m[0])
    assert dataclasses.replace(got, timestamp=None) == expected
    assert make_tracker(durable_url, seed=False, personal_min=5).personal_min == 5
    reopened.seed(labels, embeddings, motions, reseed=True)  # a new version, unnamed
    assert reopened.personal_min == 5
    assert make_tracker(seed=(labels, embeddings, motions)).personal_min == 5
    # subjects named but never repeating an ADL: no repetitions to calibrate on
    alone = make_tracker(seed=False)
    alone.seed(labels, embeddings, motions, groups=list(range(len(labels))))
    assert alone.personal_min == 5
    # one class repeated by a single subject among people who performed it once:
    # its user's classes would be calibrated on draws that mix people
    mixed = list(subjects)
    first = labels.index("adl_00")
    mixed[first : first + 40] = [0, 0, *range(100, 138)]
    once = make_tracker(seed=False)
    once.seed(labels, embeddings, motions, groups=mixed)
    assert once.personal_min == 5


@pytest.mark.parametrize("window", [5, None])
def test_a_users_new_adls_keep_one_order_in_their_space_and_reopen_alike(
    make_tracker, durable_url, world, window
) -> None:
    # A class's place in the space changes the last bits of its distances. New ADLs
    # came into the writer's space in the order they became scorable ("zz" before
    # "aa"; and, windowed, "aa" taken out by copies and put back came last), into a
    # reopened one in the store's order.
    rng = np.random.default_rng(3)
    (e, m), (other, _) = world.novel(1), world.novel(1)  # two new ADLs
    first = rng.normal(size=(4, DIM)) * 0.3 + e[0]
    second = rng.normal(size=(3, DIM)) * 0.3 + other[0]
    writer = make_tracker(durable_url, seed=world.seed_set(per_class=40), habit_window=window)
    for label, rows in (("zz", second), ("aa", first[:3])):
        writer.observe_many(
            "ann", rows, np.repeat(m[:1], 3, axis=0), labels=[label] * 3, new_activity=True
        )
    if window is not None:
        observe_copies(writer, first[2], m[0], "aa", 5)
        assert "aa" not in writer._user("ann", create=False).space
    writer.observe("ann", first[3], m[0], label="aa")  # a distinct one: in the space
    probes = np.concatenate([first, second] * 8) + rng.normal(size=(56, DIM)) * 0.5
    expected = [writer.predict("ann", q, m[0]) for q in probes]
    assert {o.label for o in expected} >= {"aa", "zz"}
    writer.close()
    reopened = make_tracker(durable_url, seed=False, habit_window=window)
    got = [reopened.predict("ann", q, m[0]) for q in probes]
    assert [(o.state, o.label, o.score, o.d_min) for o in got] == [
        (o.state, o.label, o.score, o.d_min) for o in expected
    ]


def test_a_habit_window_decides_on_the_latest_performances_and_reopens_alike(
    make_tracker, durable_url, world
) -> None:
    window = 20
    seed = world.seed_set(per_class=40)
    before, after = world.style(offset=0.0, spread=0.5), world.style(offset=1.5, spread=0.5)
    old_e, old_m = world.performances("adl_00", 40, before)
    new_e, new_m = world.performances("adl_00", 30, after)
    e, m = np.concatenate([old_e, new_e]), np.concatenate([old_m, new_m])
    more_e, more_m = world.performances("adl_00", 15, after)
    labels = ["adl_00"] * e.shape[0]

    reference = make_tracker(seed=seed, habit_window=window)
    reference.observe_many("ann", e, m, labels=labels, timestamps=np.arange(70.0))
    expected = [
        reference.observe("ann", more_e[i], more_m[i], timestamp=100.0 + i) for i in range(15)
    ]

    first = make_tracker(durable_url, seed=seed, habit_window=window)
    first.observe_many("ann", e, m, labels=labels, timestamps=np.arange(70.0))
    got = [first.observe("ann", more_e[i], more_m[i], timestamp=100.0 + i) for i in range(5)]
    user_id = first.store.user_id("ann")
    # D_k of the class a performance met: eq. 8 over the last 20 stored members
    _, stored = first.store.members(user_id, "adl_00", DIM)
    kept = stored[-window - 1 : -1].astype(np.float64)
    distances = np.linalg.norm(kept - kept.mean(axis=0), axis=1)
    assert got[-1].n_k == window
    assert got[-1].d_k == pytest.approx(float(distances.mean()), rel=1e-12)
    first.close()
    # a snapshot is of the whole class: a windowed tracker writes none
    assert first_snapshots(durable_url, user_id) == {}

    second = make_tracker(durable_url, seed=False, habit_window=window)
    got += [second.observe("ann", more_e[i], more_m[i], timestamp=100.0 + i) for i in range(5, 15)]
    assert [dataclasses.replace(o, id=0) for o in got] == [
        dataclasses.replace(o, id=0) for o in expected
    ]
    second.close()
    # the log keeps every member: without the window the class is all 85 of them
    lifetime = make_tracker(durable_url, seed=False)
    assert lifetime.observe("ann", more_e[0], more_m[0]).n_k == 85


def space_of(tracker: Tracker, adl: str) -> str:
    """Where ann's space takes ``adl`` from (activity_table's "space")."""
    return next(row["space"] for row in tracker.activity_table("ann") if row["adl"] == adl)


def observe_copies(tracker: Tracker, embedding, motion, label: str, copies: int) -> None:
    """ann's performance (embedding, motion) sent ``copies`` times, labelled."""
    tracker.observe_many(
        "ann",
        np.repeat(embedding[None], copies, axis=0),
        np.repeat(motion[None], copies, axis=0),
        labels=[label] * copies,
    )


@pytest.mark.parametrize(("window", "copies"), [(2, 2), (None, 5000)])
def test_copies_of_one_performance_are_not_the_users_class_and_reopen_alike(
    make_tracker, durable_url, world, window, copies
) -> None:
    # personal_min 2: two distinct enrolments make the class the user's; copies of
    # one performance after them (filling a window of 2, or swamping the two) leave
    # it without a spread of its own, and it goes back to a few-shot centre, in the
    # writer as in a reopened tracker (which reads the window, or a snapshot)
    seed = world.seed_set(per_class=40)
    e, m = world.performances("adl_00", 6)
    first = make_tracker(durable_url, seed=seed, personal_min=2, habit_window=window)

    first.observe_many("ann", e[:2], m[:2], labels=["adl_00"] * 2)
    assert space_of(first, "adl_00") == "own"
    observe_copies(first, e[2], m[2], "adl_00", copies)
    assert space_of(first, "adl_00") == "population"
    expected = [first.predict("ann", e[i], m[i]) for i in range(3, 6)]
    assert all(math.isfinite(o.score) for o in expected)
    first.close()
    second = make_tracker(durable_url, seed=False, personal_min=2, habit_window=window)
    got = [second.predict("ann", e[i], m[i]) for i in range(3, 6)]
    assert [(o.state, o.score, o.t_unseen, o.d_k) for o in got] == [
        (o.state, o.score, o.t_unseen, o.d_k) for o in expected
    ]


@pytest.mark.parametrize(("window", "copies"), [(5, 5), (None, 20000)])
def test_copies_of_one_performance_take_a_new_adl_out_of_the_space_and_reopen_alike(
    make_tracker, durable_url, world, window, copies
) -> None:
    # three distinct performances make a new ADL scorable; copies of one after them
    # (filling a window of 5, or swamping the three) leave it without a spread, and
    # it leaves the user's space, in the writer as in a reopened tracker
    seed = world.seed_set(per_class=40)
    e, m = world.novel(6)
    first = make_tracker(durable_url, seed=seed, habit_window=window)

    first.observe_many("ann", e[:3], m[:3], labels=["arm exercises"] * 3, new_activity=True)
    assert space_of(first, "arm exercises") == "own"
    assert first.predict("ann", e[3], m[3]).label == "arm exercises"
    observe_copies(first, e[2], m[2], "arm exercises", copies)
    assert space_of(first, "arm exercises") == "none"
    expected = [first.predict("ann", e[i], m[i]) for i in range(3, 6)]
    assert all(o.label != "arm exercises" and o.state is State.UNSEEN for o in expected)
    first.close()
    second = make_tracker(durable_url, seed=False, habit_window=window)
    got = [second.predict("ann", e[i], m[i]) for i in range(3, 6)]
    assert [(o.state, o.label, o.score, o.t_unseen, o.d_k) for o in got] == [
        (o.state, o.label, o.score, o.t_unseen, o.d_k) for o in expected
    ]


def first_snapshots(url: str, user_id: int) -> dict[str, object]:
    from adlstate.store import Store

    store = Store(url)
    try:
        return dict(store.class_stats(user_id))
    finally:
        store.close()


def test_discovery_and_naming_a_new_activity(tracker, world) -> None:
    novel_e, novel_m = world.novel(15)
    for i in range(15):
        tracker.observe("ann", novel_e[i], novel_m[i])
    candidates = tracker.discover("ann")
    assert candidates and candidates[0].size >= 12
    best = candidates[0]
    assert set(best.representatives) <= set(best.observation_ids)
    tracker.name_activity("ann", best, "arm exercises")
    more_e, more_m = world.novel(0)  # same generator state would give another ADL; reuse centre
    fresh = best.centroid + np.random.default_rng(0).normal(size=DIM) * world.spreads.mean() * 0.8
    result = tracker.observe("ann", fresh, novel_m[0])
    assert result.label == "arm exercises" and result.state is State.SEEN
    # The named performances left the unseen pool: no later candidate holds one of them.
    remaining = {i for c in tracker.discover("ann") for i in c.observation_ids}
    assert not remaining & set(best.observation_ids)
    with pytest.raises(ParameterError, match="discover"):
        tracker.name_activity("ann", best, "again")
    del more_e, more_m


def test_naming_refuses_a_missing_label_or_a_foreign_candidate_by_name(tracker, world) -> None:
    novel_e, novel_m = world.novel(6)
    tracker.observe_many("ann", novel_e, novel_m)
    best = tracker.discover("ann")[0]
    before = len(tracker.history("ann"))
    with pytest.raises(ParameterError, match="'label' parameter must be a str; got NoneType"):
        tracker.name_activity("ann", best, None)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="must be a Candidate of discover\\(\\); got str"):
        tracker.name_activity("ann", "arm exercises", "stretching")  # type: ignore[arg-type]
    forged = dataclasses.replace(best, observation_ids=[*best.observation_ids[:-1], 10**9])
    with pytest.raises(ParameterError, match="no longer matches"):
        tracker.name_activity("ann", forged, "stretching")
    assert len(tracker.history("ann")) == before
    assert "stretching" not in tracker.activities("ann")


def test_naming_for_the_population_adds_a_seed_version(tracker, world) -> None:
    novel_e, novel_m = world.novel(10)
    for i in range(10):
        tracker.observe("ann", novel_e[i], novel_m[i])
    version = tracker.seed_version
    tracker.name_activity("ann", tracker.discover("ann")[0], "stretching", population=True)
    assert tracker.seed_version == version + 1 and "stretching" in tracker.labels
    probe = novel_e[:3].mean(axis=0)
    assert tracker.observe("bob", probe, novel_m[0]).label == "stretching"


def test_naming_for_the_population_keeps_the_seeds_subjects(make_tracker, world) -> None:
    # was: the new version named no subjects, so it lost the within-subject
    # calibration, and a personal_min left to the seed fell from 2 to 5
    labels, embeddings, motions = world.seed_set(per_class=40)
    tracker = make_tracker(seed=False)
    tracker.seed(labels, embeddings, motions, groups=[i % 4 for i in range(len(labels))])
    novel_e, novel_m = world.novel(10)
    tracker.observe_many("ann", novel_e, novel_m)
    tracker.name_activity("ann", tracker.discover("ann")[0], "stretching", population=True)
    population = tracker._require_population()
    assert population.groups is not None and tracker.personal_min == 2
    named = population.groups["stretching"]
    assert np.unique(named).size == 1  # the user, one more subject
    assert named[0] not in set(np.concatenate([population.groups[k] for k in world.labels]))
    np.testing.assert_array_equal(population.groups["adl_00"], np.arange(40) * 5 % 4)


def test_small_seed_classes_pool_their_calibration(make_tracker, world) -> None:
    # 12 members give 12 leave-one-out scores: no finite threshold at 0.05.
    labels, embeddings, motions = world.seed_set(per_class=12)
    novel_e, novel_m = world.novel(1)
    by_class = make_tracker(seed=(labels, embeddings, motions), calibration="class")
    alone = by_class.observe("ann", novel_e[0], novel_m[0])
    assert alone.state is State.SEEN and alone.n_calibration == 12
    assert alone.t_unseen == float("inf")
    pooled = make_tracker(seed=(labels, embeddings, motions))  # "auto" pools these classes
    made = pooled.observe("ann", novel_e[0], novel_m[0])
    assert made.state is State.UNSEEN
    assert made.n_calibration == 12 * world.n_adls and made.t_unseen < float("inf")
    # classes large enough to calibrate themselves are not pooled under "auto"
    large = make_tracker(world=world, per_class=40)
    e, m = world.performances("adl_01", 1)
    assert large.observe("ann", e[0], m[0]).n_calibration == calibration_size(40, 40)


def test_calibration_mode_is_checked() -> None:
    with pytest.raises(ParameterError, match=r"'calibration'.*'per-class'"):
        Tracker(":memory:", calibration="per-class")


def test_closing_twice_does_nothing_the_second_time(make_tracker, world) -> None:
    tracker = make_tracker(world=world)
    e, m = world.performances("adl_00", 3)
    tracker.observe_many("ann", e, m)
    tracker.store.delete_user("ann")  # behind the tracker's back: its snapshot is left stale
    tracker.close()
    tracker.close()  # was: a flush against the closed in-memory store, StoreError


def _decisions(transform, seed: int) -> list[tuple[str, float | None]]:
    """The states and r of one user's mixed performances (known, new) after an
    enrolment, in world ``seed`` (drawn afresh), every embedding through ``transform``."""
    world = World(dim=12, n_adls=4, seed=seed)
    rng = np.random.default_rng(seed)
    labels, embeddings, motions = world.seed_set(per_class=40)
    tracker = Tracker(":memory:")
    try:
        tracker.seed(labels, transform(embeddings), motions)
        for label in world.labels:
            e, m = world.performances(label, 3)
            tracker.observe_many("ann", transform(e), m, labels=[label] * 3)
        parts = [world.performances(label, 8) for label in world.labels] + [world.novel(12)]
        e = np.concatenate([p[0] for p in parts])
        m = np.concatenate([p[1] for p in parts])
        order = rng.permutation(len(e))
        made = [tracker.observe("ann", transform(e[i]), m[i]) for i in order]
        return [(o.state.value, o.score) for o in made]
    finally:
        tracker.close()


@settings(max_examples=6, deadline=None)
# up to 2**30: the embeddings here reach about 10, and values beyond VALUE_MAX (1e13)
# are refused (their squared distances would overflow float32)
@given(seed=st.integers(0, 10**6), power=st.integers(-40, 30))
def test_decisions_do_not_depend_on_the_embeddings_unit_origin_or_orientation(seed, power):
    # r is scale-free and every distance is measured from the class's own members:
    # a power of two scales every stored value exactly, so every r is the same bits;
    # an origin or a rotation moves the float32 rounding, and with it an r by an ulp
    base = _decisions(lambda x: x, seed)
    assert _decisions(lambda x: x * 2.0**power, seed) == base
    turn = np.linalg.qr(np.random.default_rng(seed).normal(size=(12, 12)))[0]
    for transform in (lambda x: x + 300.0, lambda x: x @ turn):
        moved = _decisions(transform, seed)
        assert sum(a[0] != b[0] for a, b in zip(moved, base, strict=True)) <= 1
        scores = [(a[1], b[1]) for a, b in zip(moved, base, strict=True) if a[1] is not None]
        assert all(abs(a - b) <= 1e-4 * abs(b) for a, b in scores)


def test_observe_many_reads_each_generator_once(tracker, world) -> None:
    # was: the timestamps were checked from their generator, then read from it again,
    # empty: "got 5, 5 and 0"
    label = world.labels[0]
    e, m = world.performances(label, 5)
    made = tracker.observe_many(
        (name for name in ["ann"] * 5),
        e,
        m,
        timestamps=(1e9 + i for i in range(5)),
        labels=(x for x in [label] * 5),
    )
    assert made.column("timestamp").tolist() == [1e9 + i for i in range(5)]
    assert [(o.user, o.given_label) for o in made] == [("ann", label)] * 5


@pytest.mark.parametrize(
    ("label", "says"),
    [
        (
            "adl_zz",
            r"Seed 1 is damaged: .* at least 3 members; the stored seed has \{'adl_zz': 1\}",
        ),
        (
            "adl_00\x00",
            r"'label' of seed 1 position 0 is 'adl_00\\x00', which breaks the name rule",
        ),
    ],
    ids=["a-class-of-one", "a-nul"],
)
def test_a_seed_changed_outside_adlstate_is_refused_at_open(tmp_path, world, label, says) -> None:
    # was: KeyError ('b', label, 1) from the calibration, which seed() never made for
    # a class it refuses
    import sqlalchemy as sa

    from adlstate.store.schema import seed_embeddings

    path = tmp_path / "seed.db"
    with Tracker(path) as tracker:
        tracker.seed(*world.seed_set(per_class=20))
    engine = sa.create_engine(f"sqlite:///{path}")
    with engine.begin() as connection:
        connection.execute(
            sa.update(seed_embeddings).where(seed_embeddings.c.position == 0).values(label=label)
        )
    engine.dispose()
    with pytest.raises(CorruptDataError, match=says) as refused:
        Tracker(path)
    assert refused.value.value[0] == "label"
