from __future__ import annotations

import re
import warnings
from decimal import Decimal
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from adlstate import NonFiniteError, ParameterError, ShapeError
from adlstate.validation import (
    VALUE_MAX,
    as_float_array,
    as_stored,
    check_in_range,
    check_positive_number,
    check_sequence,
)

FLOAT32_MAX = float(np.finfo(np.float32).max)


def storable(array: np.ndarray) -> bool:
    return bool((np.abs(array) <= VALUE_MAX).all())


@given(
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=1, max_dims=2, max_side=6),
        elements=st.one_of(
            st.floats(allow_nan=True, allow_infinity=True),
            st.sampled_from(
                [
                    VALUE_MAX,
                    -VALUE_MAX,
                    float(np.nextafter(VALUE_MAX, np.inf)),
                    2e19,
                    FLOAT32_MAX,
                    3.5e38,
                    1e155,
                    -1e200,
                ]
            ),
        ),
    )
)
def test_as_stored_takes_exactly_the_values_within_the_bound(array):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning escapes either way
        if storable(array):
            stored = as_stored(array, "x")
            assert np.array_equal(stored, array.astype(np.float32).astype(np.float64))
            assert np.isfinite(stored).all()
        else:
            with pytest.raises(NonFiniteError) as raised:
                as_stored(array, "x")
            first = tuple(np.argwhere(~(np.abs(array) <= VALUE_MAX))[0])
            assert raised.value.args[0].count("'x'") == 1
            assert f"at index {tuple(int(i) for i in first)}" in str(raised.value)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        (np.nan, "must be finite; got nan"),
        (-np.inf, "must be finite; got -inf"),
        (1e39, "at most 1e\\+13 in magnitude .*float32.*; got 1e\\+39"),
        (2e13, "at most 1e\\+13 in magnitude .*float32.*; got 20000000000000.0"),
    ],
)
def test_as_stored_names_the_kind_of_value(value, says):
    array = np.ones(128)
    array[7] = value
    with pytest.raises(NonFiniteError, match=f"{says}.* at index \\(7,\\)"):
        as_stored(array, "embedding")


# -- a table test of the public functions against bad values (issue 15) ------

import math  # noqa: E402
import tempfile  # noqa: E402
from datetime import UTC, datetime  # noqa: E402
from pathlib import Path  # noqa: E402

from adlstate import (  # noqa: E402
    AdlStateError,
    EmbeddingSpace,
    FeatureEncoder,
    MotionGate,
    Store,
    Tracker,
    mean_motion,
    motion_embedding,
    skeleton,
    trends,
)
from adlstate.features import N_FEATURES  # noqa: E402
from adlstate.simulate import World  # noqa: E402

DIM = 8
_WORLD = World(dim=DIM, n_adls=3, seed=2)
_SEED = _WORLD.seed_set(per_class=20)

#: Values no parameter of the public API takes.
BAD = {
    "None": None,
    "str": "x",
    "empty-str": "",
    "bytes": b"\x00",
    "negative": -1,
    "nan": math.nan,
    "inf": math.inf,
    "huge": 1e200,
    "huge-int": 2**70,
    "complex": 1 + 2j,
    "bool": True,
    "empty-list": [],
    "dict": {"a": 1},
    "object": object(),
    "complex-array": np.ones(DIM) * 1j,
    "nan-array": np.full(DIM, np.nan),
    "huge-array": np.full(DIM, 1e200),
    "0-d": np.float64(1.0),
    "3-d": np.ones((2, 2, 2)),
    "str-array": np.array(["1"] * DIM),
    # was: a raw numpy ValueError where a caller looked at np.asarray(x).ndim first
    "ragged": [[1.0] * DIM, [1.0]],
    # was: taken as 0 and 1, and as the values under the mask
    "bool-array": np.ones(DIM, dtype=bool),
    "masked-array": np.ma.masked_array(np.ones(DIM), mask=[True] + [False] * (DIM - 1)),
    # within float32's range, beyond VALUE_MAX
    "huge-array-1e30": np.full(DIM, 1e30),
    # was: np.asarray dropped the masks of the elements
    "list-of-masked": [np.ma.masked_array(np.ones(DIM), mask=[True] + [False] * (DIM - 1))] * 2,
    # was: object arrays were converted as they came, "1.5" parsed and bools taken as 0 and 1
    "object-str": np.array(["1.5"] * DIM, dtype=object),
    "object-bool": np.array([True, False] * (DIM // 2), dtype=object),
}


@pytest.fixture(scope="module")
def seeded_tracker():
    tracker = Tracker(":memory:")
    tracker.seed(*_SEED)
    e, m = _WORLD.performances("adl_00", 4)
    tracker.observe_many("ann", e, m, timestamps=[1e9, 1e9 + 10, 2e9, 2e9 + 10])
    yield tracker
    tracker.close()


def _space() -> EmbeddingSpace:
    space = EmbeddingSpace(DIM)
    labels, embeddings, _ = _SEED
    space.add_many(labels, embeddings)
    return space


_E, _M = _WORLD.performances("adl_00", 2)
_JOINTS = np.random.default_rng(3).normal(size=(8, 19, 3))
_STATE = (np.zeros(N_FEATURES), np.ones(N_FEATURES), np.ones((N_FEATURES, 2)))
_ENCODER = FeatureEncoder(*_STATE)
_EXPORT = Path(tempfile.gettempdir()) / "adlstate-test-validation-export.jsonl"
_PLOT = Path(tempfile.gettempdir()) / "adlstate-test-validation-plot.png"
_TIMES = [datetime(2026, 1, day, tzinfo=UTC) for day in (1, 2, 3)]

#: "x" is a valid user name (and label, note, path) where these are asked for.
NAME = {"str"}

#: (name, the set of bad-value keys valid for it, call(tracker, bad)).
CALLS = [
    ("Tracker(url)", {"str"}, lambda t, bad: Tracker(bad)),  # "x" is a path
    ("Tracker(alpha_unseen)", {"0-d"}, lambda t, bad: Tracker(alpha_unseen=bad)),
    ("Tracker(personal_min)", {"None"}, lambda t, bad: Tracker(personal_min=bad)),
    ("Tracker(update_on)", {"empty-list"}, lambda t, bad: Tracker(update_on=bad)),
    ("Tracker(calibration)", set(), lambda t, bad: Tracker(calibration=bad)),
    ("Tracker(synchronous)", set(), lambda t, bad: Tracker(synchronous=bad)),
    ("Tracker(adapt)", {"bool"}, lambda t, bad: Tracker(adapt=bad)),
    ("Tracker(register_users)", {"bool"}, lambda t, bad: Tracker(register_users=bad)),
    ("Store(url)", {"str"}, lambda t, bad: Store(bad)),
    ("Store(busy_timeout)", {"0-d"}, lambda t, bad: Store(busy_timeout=bad)),
    ("observe(user)", NAME, lambda t, bad: t.observe(bad, _E[0], _M[0])),
    ("observe(embedding)", set(), lambda t, bad: t.observe("ann", bad, _M[0])),
    ("observe(motion)", set(), lambda t, bad: t.observe("ann", _E[0], bad)),
    (
        "observe(timestamp)",
        {"None", "0-d"},
        lambda t, bad: t.observe("ann", _E[0], _M[0], timestamp=bad),
    ),
    ("observe(label)", {"None", "str"}, lambda t, bad: t.observe("ann", _E[0], _M[0], label=bad)),
    (
        "observe(new_activity)",
        {"bool"},
        lambda t, bad: t.observe("ann", _E[0], _M[0], label="new one", new_activity=bad),
    ),
    ("observe_many(user)", NAME, lambda t, bad: t.observe_many(bad, _E, _M)),
    ("observe_many(embeddings)", set(), lambda t, bad: t.observe_many("ann", bad, _M)),
    ("observe_many(motions)", set(), lambda t, bad: t.observe_many("ann", _E, bad)),
    (
        "observe_many(timestamps)",
        {"None"},
        lambda t, bad: t.observe_many("ann", _E, _M, timestamps=bad),
    ),
    ("observe_many(labels)", {"None"}, lambda t, bad: t.observe_many("ann", _E, _M, labels=bad)),
    (
        "observe_many(timestamps[i])",
        {"None", "0-d"},
        lambda t, bad: t.observe_many("ann", _E, _M, timestamps=[1e9, bad]),
    ),
    (
        "observe_many(labels[i])",
        {"None", "str"},
        lambda t, bad: t.observe_many("ann", _E, _M, labels=["adl_00", bad]),
    ),
    ("seed(labels)", set(), lambda t, bad: Tracker().seed(bad, _SEED[1], _SEED[2])),
    ("seed(embeddings)", set(), lambda t, bad: Tracker().seed(_SEED[0], bad, _SEED[2])),
    ("seed(motions)", set(), lambda t, bad: Tracker().seed(_SEED[0], _SEED[1], bad)),
    ("seed(note)", {"str", "empty-str"}, lambda t, bad: Tracker().seed(*_SEED, note=bad)),
    ("seed(gate)", {"None"}, lambda t, bad: Tracker().seed(*_SEED, gate=bad)),
    ("seed(reseed)", {"bool"}, lambda t, bad: Tracker().seed(*_SEED, reseed=bad)),
    ("name_activity(candidate)", set(), lambda t, bad: t.name_activity("ann", bad, "new one")),
    ("register(user)", NAME, lambda t, bad: t.register(bad)),
    ("history(user)", NAME, lambda t, bad: t.history(bad)),
    ("delete_user(user)", NAME, lambda t, bad: t.delete_user(bad)),
    ("discover(user)", NAME, lambda t, bad: t.discover(bad)),
    ("discover(min_size)", set(), lambda t, bad: t.discover("ann", min_size=bad)),
    ("discover(max_groups)", set(), lambda t, bad: t.discover("ann", max_groups=bad)),
    ("trend(users)", {"None", "empty-list"}, lambda t, bad: t.trend(bad)),
    ("trend(percentiles)", {"bool"}, lambda t, bad: t.trend("ann", percentiles=bad)),
    ("trend(drift)", {"bool"}, lambda t, bad: t.trend("ann", adl="adl_00", drift=bad)),
    ("trend(per_joint)", {"bool"}, lambda t, bad: t.trend("ann", per_joint=bad)),
    ("trend(adl)", {"None"}, lambda t, bad: t.trend("ann", adl=bad)),
    ("trend(start)", {"None", "0-d"}, lambda t, bad: t.trend("ann", start=bad)),
    ("trend(end)", {"None"}, lambda t, bad: t.trend("ann", end=bad)),
    ("trend(by)", set(), lambda t, bad: t.trend("ann", by=bad)),
    ("trend(baseline)", {"None"}, lambda t, bad: t.trend("ann", baseline=bad)),
    ("trend(detect)", {"empty-list"}, lambda t, bad: t.trend("ann", detect=bad)),
    ("history().column(name)", set(), lambda t, bad: t.history("ann").column(bad)),
    (
        "similar_episodes(embedding)",
        set(),
        lambda t, bad: trends.similar_episodes(t.store, bad, users="ann"),
    ),
    ("trend_per_user(users)", {"None"}, lambda t, bad: trends.trend_per_user(t.store, bad)),
    (
        "trend_per_user(users[i])",
        NAME,
        lambda t, bad: trends.trend_per_user(t.store, ["ann", bad]),
    ),
    (
        "trend_per_user(percentiles)",
        {"bool"},
        lambda t, bad: trends.trend_per_user(t.store, ["ann"], percentiles=bad),
    ),
    ("trend_per_user(adl)", {"None"}, lambda t, bad: trends.trend_per_user(t.store, adl=bad)),
    ("trend().values(metric)", set(), lambda t, bad: t.trend("ann").values(bad)),
    ("axis_label(metric)", set(), lambda t, bad: trends.axis_label(bad)),
    ("plot(trends)", set(), lambda t, bad: trends.plot(bad, "count", _PLOT)),
    ("plot(path)", {"str"}, lambda t, bad: trends.plot(t.trend("ann"), "count", bad)),
    (
        "plot(title)",
        {"None", "str", "empty-str"},
        lambda t, bad: trends.plot(t.trend("ann"), "count", _PLOT, title=bad),
    ),
    ("detect_changes(values)", set(), lambda t, bad: trends.detect_changes(bad, _TIMES[:1])),
    ("detect_changes(times)", set(), lambda t, bad: trends.detect_changes(np.ones(3), bad)),
    (
        "detect_changes(k)",
        {"0-d", "huge", "huge-int"},
        lambda t, bad: trends.detect_changes(np.ones(3), _TIMES, k=bad),
    ),
    (
        "detect_changes(h)",
        {"0-d", "huge", "huge-int"},
        lambda t, bad: trends.detect_changes(np.ones(3), _TIMES, h=bad),
    ),
    (
        "detect_changes(baseline)",
        {"None"},
        lambda t, bad: trends.detect_changes(np.ones(3), _TIMES, baseline=bad),
    ),
    ("store.export_user(name)", NAME, lambda t, bad: t.store.export_user(bad, _EXPORT)),
    ("store.export_user(path)", {"str"}, lambda t, bad: t.store.export_user("ann", bad)),
    ("store.import_user(path)", set(), lambda t, bad: t.store.import_user(bad)),
    ("store.user_id(name)", NAME, lambda t, bad: t.store.user_id(bad)),
    ("store.rows(ids)", {"empty-list"}, lambda t, bad: t.store.rows(bad)),
    ("store.rows(ids[i])", set(), lambda t, bad: t.store.rows([1, bad])),
    ("store.log(user_id)", set(), lambda t, bad: t.store.log(bad)),
    ("store.log(after)", set(), lambda t, bad: t.store.log(1, after=bad)),
    ("store.history(user_id)", set(), lambda t, bad: t.store.history(bad)),
    ("store.members(user_id)", set(), lambda t, bad: t.store.members(bad, "adl_00", DIM)),
    ("store.members(label)", NAME, lambda t, bad: t.store.members(1, bad, DIM)),
    ("store.seed_data(seed_id)", set(), lambda t, bad: t.store.seed_data(bad)),
    ("EmbeddingSpace(dim)", set(), lambda t, bad: EmbeddingSpace(bad)),
    ("EmbeddingSpace(search)", set(), lambda t, bad: EmbeddingSpace(DIM, search=bad)),
    ("space.add(embedding)", set(), lambda t, bad: _space().add("adl_00", bad)),
    ("space.score(embedding)", set(), lambda t, bad: _space().score(bad)),
    ("space.score_many(embeddings)", set(), lambda t, bad: _space().score_many(bad)),
    ("MotionGate.is_adl(motion)", set(), lambda t, bad: MotionGate(0.1, 5.0).is_adl(bad)),
    ("MotionGate.fit(motions)", set(), lambda t, bad: MotionGate.fit(bad)),
    ("mean_motion(motion)", set(), lambda t, bad: mean_motion(bad)),
    ("motion_embedding(joints)", set(), lambda t, bad: motion_embedding(bad)),
    ("skeleton.from_kinect_v2(joints)", set(), lambda t, bad: skeleton.from_kinect_v2(bad)),
    (
        "skeleton.convert(mirrored)",
        {"None", "bool"},
        lambda t, bad: skeleton.convert(np.ones((2, 25, 3)), layout="kinect_v2", mirrored=bad),
    ),
    ("skeleton.resample(joints)", set(), lambda t, bad: skeleton.resample(bad, 4)),
    (
        "skeleton.resample(frames)",
        set(),
        lambda t, bad: skeleton.resample(np.ones((3, 19, 3)), bad),
    ),
    (
        "skeleton.prepare(centring)",
        set(),
        lambda t, bad: skeleton.prepare(np.ones((3, 19, 3)), centring=bad),
    ),
    ("skeleton.adjacency(self_loops)", {"bool"}, lambda t, bad: skeleton.adjacency(self_loops=bad)),
    ("FeatureEncoder.load(path)", set(), lambda t, bad: FeatureEncoder.load(bad)),
    ("skeleton.convert(joints)", set(), lambda t, bad: skeleton.convert(bad, layout="nuitrack")),
    ("skeleton.prepare(joints)", set(), lambda t, bad: skeleton.prepare(bad)),
    ("skeleton.body_unit(joints)", set(), lambda t, bad: skeleton.body_unit(bad)),
    ("skeleton.outlier_frames(joints)", set(), lambda t, bad: skeleton.outlier_frames(bad)),
    (
        "skeleton.outlier_frames(span)",
        set(),
        lambda t, bad: skeleton.outlier_frames(_JOINTS, span=bad),
    ),
    ("skeleton.repair(joints)", set(), lambda t, bad: skeleton.repair(bad)),
    ("MotionGate.explain(motion)", set(), lambda t, bad: MotionGate(0.1, 5.0).explain(bad)),
    ("MotionGate.fit(width)", {"0-d"}, lambda t, bad: MotionGate.fit(_SEED[2], width=bad)),
    ("FeatureEncoder(mean)", set(), lambda t, bad: FeatureEncoder(bad, *_STATE[1:])),
    ("FeatureEncoder(scale)", set(), lambda t, bad: FeatureEncoder(_STATE[0], bad, _STATE[2])),
    ("FeatureEncoder(projection)", set(), lambda t, bad: FeatureEncoder(*_STATE[:2], bad)),
    ("FeatureEncoder.encode(joints)", set(), lambda t, bad: _ENCODER.encode(bad)),
    ("FeatureEncoder.encode_many(clips)", set(), lambda t, bad: _ENCODER.encode_many(bad)),
    # "x" would be written in the working directory: a valid path
    ("FeatureEncoder.save(path)", {"str"}, lambda t, bad: _ENCODER.save(bad)),
]


@pytest.mark.parametrize("bad_key", sorted(BAD))
@pytest.mark.parametrize(("name", "valid", "call"), CALLS, ids=[c[0] for c in CALLS])
def test_every_public_function_refuses_bad_values_with_an_adlstate_error(
    seeded_tracker, name, valid, call, bad_key
) -> None:
    if bad_key in valid:
        pytest.skip(f"{bad_key} is a valid value of {name}")
    before = seeded_tracker.store.count()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the refusal is what is tested, not warnings
        with pytest.raises(AdlStateError):
            call(seeded_tracker, BAD[bad_key])
    assert seeded_tracker.store.count() == before


def test_a_search_at_the_bound_finds_its_episodes_and_beyond_it_is_refused() -> None:
    # was: |x| up to 3.4e38 was taken, but float32 squared distances overflow
    # from |x| ~ 1.8e19 on: similar_episodes silently found nothing
    with Tracker(":memory:") as tracker:
        tracker.seed(*_SEED)
        e, m = _WORLD.performances("adl_00", 3)
        e[0, 0] = VALUE_MAX
        tracker.observe_many("ann", e, m, timestamps=[1e9, 2e9, 3e9])
        query = e[1].copy()
        query[0] = -VALUE_MAX
        assert len(trends.similar_episodes(tracker.store, query, users="ann", k=3)) == 3
        query[0] = 2e19
        with pytest.raises(
            NonFiniteError, match=r"'embedding'.*1e\+13.*got 2e\+19 at index \(0,\)"
        ):
            trends.similar_episodes(tracker.store, query, users="ann", k=3)
        e[1, 3] = -3e38
        with pytest.raises(NonFiniteError, match=r"got -3e\+38 at index \(1, 3\)"):
            tracker.observe_many("ann", e, m, timestamps=[4e9, 5e9, 6e9])
        assert tracker.store.count() == 3


@pytest.mark.parametrize("search", ["numpy", "faiss"])
def test_a_class_at_the_bound_keeps_finite_statistics(search) -> None:
    # was: enrolment values of +-3e38 gave a class D_k 1.2e39 and var_k 1.4e78
    space = EmbeddingSpace(DIM, search=search)
    space.add_many(["far"] * 2, [np.full(DIM, VALUE_MAX), np.full(DIM, -VALUE_MAX)])
    score = space.score_many(np.stack([np.full(DIM, -VALUE_MAX), np.zeros(DIM)]))
    assert np.isfinite(score.d_min).all() and np.isfinite(score.s).all()
    assert math.isfinite(space.mean_distance("far")) and math.isfinite(space.variance("far"))
    with pytest.raises(NonFiniteError, match="1e\\+13"):
        space.add("far", np.full(DIM, 3e38))


_MASKED = np.ma.masked_array(np.arange(4.0), mask=[False, True, False, True])


@pytest.mark.parametrize(
    ("value", "ndim", "says"),
    [
        # was: "must be a 1-d array; got shape ()", and with ndim=None "must be finite; got nan"
        (None, 1, "got None\\.$"),
        (None, None, "got None\\.$"),
        # was: taken with the masks dropped
        ([_MASKED, _MASKED], 2, "list of masked arrays with 4 masked value.* index \\(0, 1\\)"),
        ((np.ones(4), _MASKED), None, "tuple of masked .* 2 masked value.* index \\(1, 1\\)"),
        ([[_MASKED], [_MASKED]], 3, "4 masked value.* index \\(0, 0, 1\\)"),
        # was: taken as [[[[1.0, 2.0]]]], lists below the second level not looked into
        (
            [[[np.ma.masked_array([1.0, 2.0], mask=[False, True])]]],
            4,
            "list of masked arrays with 1 masked value.* index \\(0, 0, 0, 1\\)",
        ),
        ([(([1.0], np.ma.masked),)], None, "1 masked value.* index \\(0, 0, 1\\)"),
        ([1.0, np.ma.masked], 1, "1 masked value.* index \\(1,\\)"),
        # was: "1.5" parsed, True taken as 1, None as NaN
        (np.array([2.0, "1.5"], dtype=object), 1, "'1.5' \\(str\\) at index \\(1,\\)"),
        (np.array([[1, b"2"]], dtype=object), None, "b'2' \\(bytes\\) at index \\(0, 1\\)"),
        (np.array([1.0, True], dtype=object), 1, "True \\(bool\\) at index \\(1,\\)"),
        (np.array([np.bool_(False)], dtype=object), 1, "False_? \\(bool_?\\) at index \\(0,\\)"),
        ([1.0, None], None, "None \\(NoneType\\) at index \\(1,\\)"),
    ],
    ids=[
        "none",
        "none-any-ndim",
        "list-of-masked",
        "tuple-with-masked",
        "nested-list-of-masked",
        "list-of-list-of-list-of-masked",
        "masked-constant-three-down",
        "masked-constant",
        "object-str",
        "object-bytes",
        "object-bool",
        "object-numpy-bool",
        "object-none",
    ],
)
def test_as_float_array_refuses_values_numpy_would_take_wrongly(value, ndim, says) -> None:
    start = "^The 'x' parameter must be a real numeric array; "
    with pytest.raises(ShapeError, match=f"{start}.*{says}"):
        as_float_array(value, "x", ndim=ndim, finite=False)


def test_as_float_array_takes_numbers_as_objects_and_unmasked_lists() -> None:
    objects = np.array([1, 2.5, np.float32(3.0), np.int64(4), Decimal("0.5")], dtype=object)
    assert as_float_array(objects, "x", ndim=1).tolist() == [1.0, 2.5, 3.0, 4.0, 0.5]
    clean = np.ma.masked_array(np.ones(3), mask=False)
    assert as_float_array([clean, np.zeros(3)], "x", ndim=2).tolist() == [[1.0] * 3, [0.0] * 3]


@st.composite
def _nested_with_one_masked(draw: st.DrawFn) -> tuple[Any, tuple[int, ...], np.ndarray]:
    """(nested lists and tuples, 1 to 4 deep, of equal float rows; the path of
    the one row that is a masked array; its mask)."""
    widths = draw(st.lists(st.integers(1, 3), min_size=1, max_size=4))
    length = draw(st.integers(1, 5))
    mask = draw(hnp.arrays(np.bool_, length))
    path = tuple(draw(st.integers(0, width - 1)) for width in widths)
    kinds = [draw(st.sampled_from([list, tuple])) for _ in widths]
    rows = draw(st.sampled_from(["ndarray", "list"]))

    def build(level: int, where: tuple[int, ...]) -> Any:
        if level == len(widths):
            data = np.arange(length, dtype=np.float64) + len(where)
            if where == path:
                return np.ma.masked_array(data, mask=mask)
            return data if rows == "ndarray" else data.tolist()
        return kinds[level](build(level + 1, (*where, i)) for i in range(widths[level]))

    return build(0, ()), path, mask


@given(_nested_with_one_masked())
def test_a_masked_array_at_any_depth_is_refused_and_an_unmasked_one_taken(drawn) -> None:
    value, path, mask = drawn
    if mask.any():
        first = (*path, int(np.flatnonzero(mask)[0]))
        says = (
            f"^The 'x' parameter must be a real numeric array; got a {type(value).__name__} of "
            f"masked arrays with {int(mask.sum())} masked value\\(s\\), the first at index "
            f"{re.escape(str(first))}, whose masks would be dropped"
        )
        with pytest.raises(ShapeError, match=says) as raised:
            as_float_array(value, "x", ndim=None)
        assert raised.value.value == first
    else:
        # as before: a mask that masks nothing is taken, values and all
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            taken = as_float_array(value, "x", ndim=len(path) + 1)
        assert taken.tolist() == np.asarray(value).tolist()


def test_masked_arrays_in_a_list_held_many_times_are_all_counted() -> None:
    row = [_MASKED]
    with pytest.raises(ShapeError, match=r"with 6 masked value.* index \(0, 0, 1\)"):
        as_float_array([row, row, [_MASKED]], "x", ndim=3)
    # 2**40 paths through 40 distinct lists: walked once each, not once a path
    shared: list[Any] = [np.ma.masked_array([1.0], mask=[True])]
    for _ in range(40):
        shared = [shared, shared]
    with pytest.raises(ShapeError, match=f"with {2**40} masked value"):
        as_float_array(shared, "x", ndim=None)


def test_a_list_that_holds_itself_is_refused() -> None:
    # was: np.asarray ran until memory ran out
    looped: list[Any] = []
    looped.extend([looped, looped])
    with pytest.raises(ShapeError, match=r"'x' parameter .* where a list holds itself"):
        as_float_array(looped, "x", ndim=None)


@pytest.mark.parametrize("levels", [63, 64, 70])
def test_a_loop_through_many_lists_is_refused(levels) -> None:
    # was: from 64 lists on the walk stopped looking, and numpy ran out of memory
    root: list[Any] = []
    current = root
    for _ in range(levels - 1):
        inner: list[Any] = []
        current.extend([inner, inner])
        current = inner
    current.extend([root, root])
    with pytest.raises(ShapeError, match=r"'x' parameter .* (holds itself|nested 64 or more)"):
        as_float_array(root, "x", ndim=None)


@pytest.mark.parametrize(
    ("value", "unit", "error", "says"),
    [
        (0.0, "", ParameterError, "The 'x' parameter must be > 0; got 0.0."),
        (-1, " seconds", ParameterError, "The 'x' parameter must be > 0 seconds; got -1."),
        (math.nan, "", NonFiniteError, "The 'x' parameter must be finite; got nan instead."),
        (math.inf, "", NonFiniteError, "The 'x' parameter must be finite; got inf instead."),
        ("5", "", ParameterError, "The 'x' parameter must be a real number; got '5' instead."),
        (True, "", ParameterError, "The 'x' parameter must be a real number; got True instead."),
        (None, "", ParameterError, "The 'x' parameter must be a real number; got None instead."),
    ],
)
def test_check_positive_number_refuses_what_is_not_a_number_above_zero(
    value, unit, error, says
) -> None:
    with pytest.raises(error) as caught:
        check_positive_number(value, "x", unit=unit)
    assert str(caught.value) == says and caught.value.value is value


def test_check_positive_number_takes_numbers_above_zero_as_floats() -> None:
    for value in (1, 1e-300, np.float32(2.5), np.int64(3), VALUE_MAX * 10):
        number = check_positive_number(value, "x")
        assert type(number) is float and number == float(value)


@pytest.mark.parametrize(
    ("value", "bounds", "error", "says"),
    [
        (1.0, {"high_open": True}, ParameterError, "parameter of f must be a float in [0, 1)"),
        (0.0, {"low_open": True}, ParameterError, "parameter of f must be a float in (0, 1]"),
        (-0.5, {}, ParameterError, "parameter of f must be a float in [0, 1]; got -0.5."),
        (math.nan, {}, NonFiniteError, "must be finite; got nan"),
        ("0.5", {}, ParameterError, "must be a real number; got '0.5'"),
        (-1, {"high": math.inf}, ParameterError, "must be a float >= 0; got -1."),
        (0, {"high": math.inf, "low_open": True}, ParameterError, "must be a float > 0; got 0."),
    ],
)
def test_check_in_range_refuses_by_name_and_range(value, bounds, error, says) -> None:
    high = bounds.pop("high", 1.0)
    with pytest.raises(error) as caught:
        check_in_range(value, "x", 0.0, high, where="f", **bounds)
    assert says in str(caught.value) and "'x'" in str(caught.value)


@given(st.floats(0.0, 1.0), st.booleans(), st.booleans())
def test_check_in_range_takes_every_number_inside_its_range(value, low_open, high_open) -> None:
    inside = (value > 0 if low_open else True) and (value < 1 if high_open else True)
    if inside:
        assert check_in_range(value, "x", 0.0, 1.0, low_open=low_open, high_open=high_open) == value
    else:
        with pytest.raises(ParameterError, match="'x' parameter must be a float in"):
            check_in_range(value, "x", 0.0, 1.0, low_open=low_open, high_open=high_open)


@pytest.mark.parametrize(
    ("value", "says"),
    [
        # was: taken by type, then a raw TypeError ("iteration over a 0-d array")
        (np.array("pose"), r"got ndarray array\('pose'"),
        ("pose", "got str 'pose'"),
        # the repr is cut short: a model's runs to pages
        (
            type("Big", (), {"__iter__": None, "__repr__": lambda self: "x" * 5000})(),
            r"got Big x+\.\.\.x+ instead",
        ),
    ],
)
def test_check_sequence_refuses_what_cannot_be_walked_by_name(value, says) -> None:
    with pytest.raises(ParameterError, match=says) as caught:
        check_sequence(value, "parts")
    assert len(str(caught.value)) < 200
