from __future__ import annotations

import itertools
from datetime import UTC, datetime, timedelta
from types import SimpleNamespace

import numpy as np
import pytest

from adlstate import (
    NonFiniteError,
    ParameterError,
    Tracker,
    UnknownLabelError,
    UnknownUserError,
    trends,
)
from adlstate.simulate import World, history
from adlstate.store.codec import CorruptDataError

START = datetime(2026, 1, 1, tzinfo=UTC)


def stored(tracker, name):
    """``name``'s stored observations, oldest first, one namespace of columns per row."""
    columns = tracker.store.history(tracker.store.user_id(name))
    rows = zip(*columns.values(), strict=True)
    return [SimpleNamespace(**dict(zip(columns, row, strict=True))) for row in rows]


@pytest.fixture
def populated(store_url, make_tracker):
    world = World(dim=12, n_adls=4, seed=21)
    tracker = make_tracker(store_url, world=world, per_class=60)
    for name, decline in (("stable", None), ("declining", {"adl_01": 2.5})):
        style = world.style(offset=0.5, spread=0.6)
        for label in world.labels:
            e, m = world.performances(label, 5, style)
            tracker.observe_many(
                name, e, m, labels=[label] * 5, timestamps=[START.timestamp() - 86400] * 5
            )
        stamps, _, e, m = history(
            world, style, days=120, per_day=4, start=START.timestamp(), decline=decline
        )
        tracker.observe_many(name, e, m, timestamps=stamps)
    return tracker, world


def by_hand(tracker, name, adl, starts, ends):
    rows = [r for r in stored(tracker, name) if adl is None or r.label == adl]
    out = []
    for start, end in zip(starts, ends, strict=True):
        # windows are aligned to calendar boundaries; data is that of the period
        low = max(start, START).timestamp()
        inside = [r for r in rows if low <= r.ts < end.timestamp()]
        s = [r.s for r in inside if r.s is not None]
        out.append(
            {
                "count": len(inside),
                "atypical_rate": np.mean([r.state == 3 for r in inside]) if inside else np.nan,
                "seen_rate": np.mean([r.state == 1 for r in inside]) if inside else np.nan,
                "s_mean": np.mean(s) if s else np.nan,
                "s_p10": np.percentile(s, 10) if s else np.nan,
                "s_p90": np.percentile(s, 90) if s else np.nan,
                "mean_motion": np.mean([r.mean_motion for r in inside]) if inside else np.nan,
            }
        )
    return out


@pytest.mark.parametrize("by", ["day", "week", "month", timedelta(days=10)])
def test_sql_aggregates_equal_a_recomputation(populated, by) -> None:
    tracker, _ = populated
    got = trends.trend(
        tracker.store,
        "declining",
        adl="adl_01",
        start=START,
        end=START + timedelta(days=120),
        by=by,
    )
    starts = list(got.starts)
    ends = [*starts[1:], START + timedelta(days=120)]
    expected = by_hand(tracker, "declining", "adl_01", starts, ends)
    metrics = ("count", "atypical_rate", "seen_rate", "s_mean", "s_p10", "s_p90", "mean_motion")
    for metric in metrics:
        np.testing.assert_allclose(
            got.values(metric),
            [e[metric] for e in expected],
            rtol=1e-9,
            equal_nan=True,
            err_msg=metric,
        )
    if by == "week":
        assert all(s.weekday() == 0 for s in got.starts)
    if by == "month":
        assert [s.month for s in got.starts] == [1, 2, 3, 4, 5][: len(got.starts)]


def test_cohort_and_all_adls(populated) -> None:
    tracker, _ = populated
    cohort = trends.trend(
        tracker.store,
        ["stable", "declining"],
        by="month",
        start=START,
        end=START + timedelta(days=120),
    )
    everyone = trends.trend(
        tracker.store, None, by="month", start=START, end=START + timedelta(days=120)
    )
    np.testing.assert_array_equal(cohort.values("count"), everyone.values("count"))
    assert cohort.values("count").sum() == sum(
        len(
            [
                r
                for r in stored(tracker, n)
                if START.timestamp() <= r.ts < (START + timedelta(days=120)).timestamp()
            ]
        )
        for n in ("stable", "declining")
    )
    assert np.nansum(cohort.values("non_adl_rate")) > 0


def test_drift_and_change_detection(populated) -> None:
    tracker, _ = populated
    declining = trends.trend(
        tracker.store, "declining", adl="adl_01", by="week", detect=["drift"], per_joint=True
    )
    stable = trends.trend(tracker.store, "stable", adl="adl_01", by="week", detect=["drift"])
    assert np.nanmean(declining.values("drift")[-4:]) > 2 * np.nanmean(stable.values("drift")[-4:])
    assert declining.changes and declining.changes[0].direction == "up"
    assert not stable.changes
    # drift by hand: window centroid vs baseline centroid, in baseline D_k units
    rows = [r for r in stored(tracker, "declining") if r.label == "adl_01" and r.state in (1, 3)]
    base = np.array(
        [
            r.embedding
            for r in rows
            if declining.baseline[0].timestamp() <= r.ts < declining.baseline[1].timestamp()
        ],
        dtype=np.float64,
    )
    centre = base.mean(axis=0)
    spread = np.linalg.norm(base - centre, axis=1).mean()
    last = declining.starts[-1]  # outside the baseline: against the whole baseline
    window = np.array([r.embedding for r in rows if r.ts >= last.timestamp()], dtype=np.float64)
    assert declining.values("drift")[-1] == pytest.approx(
        np.linalg.norm(window.mean(axis=0) - centre) / spread, rel=1e-9
    )
    assert declining.baseline_mean_distance == pytest.approx(spread, rel=1e-12)
    assert declining.joint_motion.shape == (len(declining.starts), 19)


def test_cusum_keeps_quiet_on_stable_series_and_finds_shifts() -> None:
    rng = np.random.default_rng(0)
    times = [START + timedelta(weeks=i) for i in range(150)]
    false_alarms = sum(len(trends.detect_changes(rng.normal(size=150), times)) for _ in range(200))
    monitored = 200 * (150 - 37)  # windows after each baseline quarter
    assert false_alarms <= 2 * monitored / 1000  # measured ~1.2 per 1,000 (docstring)
    shifted = rng.normal(size=150)
    shifted[90:] -= 2.0
    found = trends.detect_changes(shifted, times)
    assert found and found[0].direction == "down" and 90 <= found[0].index <= 100
    with pytest.raises(ParameterError):
        trends.detect_changes([1.0, 2.0], times)


def test_similar_episodes_match_brute_force(populated) -> None:
    tracker, world = populated
    query = world.centres[2]
    found = trends.similar_episodes(tracker.store, query, users="stable", k=7)
    rows = stored(tracker, "stable")
    distances = sorted(
        (
            float(np.linalg.norm(r.embedding.astype(np.float64) - query.astype(np.float32))),
            r.id,
        )
        for r in rows
    )[:7]
    assert [e.id for e in found] == [i for _, i in distances]
    np.testing.assert_allclose([e.distance for e in found], [d for d, _ in distances], rtol=1e-4)
    adl_only = trends.similar_episodes(tracker.store, query, users="stable", adl="adl_02", k=3)
    assert all(e.label == "adl_02" for e in adl_only)


def test_records_numpy_and_bad_arguments(populated) -> None:
    tracker, _ = populated
    result = trends.trend(tracker.store, "stable", by="week")
    assert result.to_numpy().shape == (len(result.starts), len(trends.METRICS))
    assert result.to_records()[0]["start"].startswith("2025-12-29")
    with pytest.raises(UnknownLabelError, match="atypical_rate"):
        result.values("happiness")
    with pytest.raises(ParameterError, match="'by'"):
        trends.trend(tracker.store, "stable", by="fortnight")
    with pytest.raises(UnknownLabelError, match="atypical_rate") as caught:
        trends.trend(tracker.store, "stable", detect=["happiness"])
    assert caught.value.value == "happiness"
    # a window of 0.1 s over the data's months: counted before any is made
    with pytest.raises(ParameterError, match=r"windows of 0:00:00.100000 .* at most 3,000,000"):
        trends.trend(tracker.store, "stable", by=timedelta(seconds=0.1))
    hourly = trends.trend(tracker.store, "stable", by=timedelta(hours=7), percentiles=False)
    steps = {b - a for a, b in itertools.pairwise(hourly.starts)}
    assert steps == {timedelta(hours=7)}


def test_an_unknown_user_or_adl_is_refused_naming_what_is_known(populated) -> None:
    tracker, world = populated
    store = tracker.store
    known = ", ".join(repr(label) for label in world.labels)
    for options in ({}, {"start": START, "end": START + timedelta(days=30)}):
        with pytest.raises(UnknownLabelError) as caught:
            trends.trend(store, "stable", adl="wash hnds", **options)
        assert str(caught.value) == f"Unknown ADL 'wash hnds'; the ADLs of stable: {known}."
        assert caught.value.value == "wash hnds"
        with pytest.raises(UnknownLabelError, match="the ADLs of stable, declining: "):
            trends.trend_per_user(store, ["stable", "declining"], adl="wash hnds", **options)
        with pytest.raises(UnknownLabelError, match="the ADLs of every user: "):
            trends.trend(store, None, adl="wash hnds", **options)
    with pytest.raises(UnknownUserError) as missing:
        trends.trend(store, ["stable", "nobody"], adl="adl_00")
    assert missing.value.value == "nobody"
    with pytest.raises(UnknownUserError, match="'nobody'"):
        trends.trend_per_user(store, ["nobody", "stable"])
    # a known ADL without observations is no typo: there is just nothing to show
    store.user_id("newcomer", create=True)
    with pytest.raises(ParameterError, match="No observations for users \\('newcomer',\\)"):
        trends.trend(store, "newcomer", adl="adl_00")
    empty = trends.trend(store, "newcomer", adl="adl_00", start=START, end=START + timedelta(7))
    assert empty.values("count").tolist() == [0.0, 0.0]  # the weeks of Dec 29 and Jan 5


def test_a_users_own_adl_is_known_to_the_cohort_not_to_each_user(populated) -> None:
    tracker, world = populated
    e, m = world.performances("adl_02", 6)
    stamps = [START.timestamp() + 86400 * (3 + i) for i in range(6)]
    tracker.observe_many("declining", e, m, labels=["tai chi"] * 6, timestamps=stamps,
                         new_activity=True)  # fmt: skip
    # known to declining (their own class), though no performance was decided nearest to it yet
    with pytest.raises(ParameterError, match="No observations"):
        trends.trend(tracker.store, "declining", adl="tai chi")
    period = {"start": START, "end": START + timedelta(days=14)}
    each = trends.trend_per_user(tracker.store, ["stable", "declining"], adl="tai chi", **period)
    assert [result.values("count").tolist() for result in each.values()] == [[0.0] * 3] * 2
    with pytest.raises(UnknownLabelError, match="'tai chi'; the ADLs of stable: 'adl_00'"):
        trends.trend(tracker.store, "stable", adl="tai chi")


def test_plot_has_the_panels_asked_for(populated, tmp_path) -> None:
    pytest.importorskip("matplotlib")
    tracker, _ = populated
    panels = [
        trends.trend(tracker.store, name, adl="adl_01", by="week", detect=["drift"])
        for name in ("stable", "declining")
    ]
    path = tmp_path / "drift.png"
    figure = trends.plot(panels, "drift", path)
    assert path.stat().st_size > 10_000
    assert len(figure.axes) == 2
    import matplotlib.image

    pixels = matplotlib.image.imread(path)
    assert pixels.std() > 0.05  # not blank


def test_tracker_trend_is_the_same_call(populated) -> None:
    tracker, _ = populated
    direct = trends.trend(tracker.store, "stable", adl="adl_00", by="month")
    through = tracker.trend("stable", adl="adl_00", by="month")
    np.testing.assert_array_equal(direct.to_numpy(), through.to_numpy())


def test_trend_converts_to_a_dataframe(populated) -> None:
    pd = pytest.importorskip("pandas")
    tracker, _ = populated
    result = tracker.trend("stable", adl="adl_00", by="month")
    frame = result.to_dataframe()
    assert isinstance(frame, pd.DataFrame)
    assert list(frame.columns) == list(trends.METRICS) and len(frame) == len(result.starts)
    np.testing.assert_array_equal(frame["count"].to_numpy(), result.values("count"))


def test_trend_per_user_breaks_the_cohort_down_on_common_windows(populated) -> None:
    tracker, _ = populated
    cohort = trends.trend(tracker.store, ["stable", "declining"], adl="adl_01", by="week")
    each = trends.trend_per_user(tracker.store, ["stable", "declining"], adl="adl_01", by="week")
    assert list(each) == ["stable", "declining"]
    for name, result in each.items():
        assert result.users == (name,) and result.starts == cohort.starts
        alone = trends.trend(tracker.store, name, adl="adl_01", by="week")
        assert alone.starts == result.starts
        np.testing.assert_array_equal(alone.values("count"), result.values("count"))
    np.testing.assert_array_equal(
        sum(result.values("count") for result in each.values()), cohort.values("count")
    )
    assert list(trends.trend_per_user(tracker.store, by="month")) == ["declining", "stable"]
    with pytest.raises(ParameterError, match="list of users"):
        trends.trend_per_user(tracker.store, "stable")
    with pytest.raises(TypeError, match="unexpected keyword argument 'users_'"):
        trends.trend_per_user(tracker.store, ["stable"], users_=["declining"])


def test_the_default_baseline_is_at_most_half_the_windows(populated) -> None:
    tracker, _ = populated
    for by, windows in (("month", 5), ("week", 18), (timedelta(days=60), 3)):
        result = trends.trend(tracker.store, "stable", by=by)
        inside = sum(result.baseline[0] <= s < result.baseline[1] for s in result.starts)
        assert len(result.starts) == windows and inside == min(8, windows // 2)
    with pytest.raises(ParameterError, match="baseline_windows"):
        trends.trend(tracker.store, "stable", baseline_windows=0)


def test_window_percentiles_are_np_percentile_bit_for_bit() -> None:
    rng = np.random.default_rng(5)
    windows = 40
    sizes = rng.integers(0, 9, size=windows)
    sizes[:3] = (1, 2, 0)  # one value, two values, an empty window
    index = np.repeat(np.arange(windows), sizes)
    values = rng.normal(size=index.shape[0]).round(rng.integers(0, 3))  # with ties
    order = np.lexsort((values, index))
    index, values = index[order], values[order]
    for q in (10, 50, 90):
        got = trends.metrics.window_percentiles(index, values, windows, q)
        for w in range(windows):
            inside = values[index == w]
            if inside.shape[0] == 0:
                assert np.isnan(got[w])
            else:
                assert got[w] == np.percentile(inside.tolist(), q), (q, w)


def test_to_dict_is_json_ready_and_holds_the_windows_and_changes(tmp_path) -> None:
    import json

    from adlstate.simulate import World

    world = World(dim=4, n_adls=2, seed=0)
    with Tracker(tmp_path / "d.db") as tracker:
        tracker.seed(*world.seed_set(per_class=20))
        e, m = world.performances("adl_00", 8)
        tracker.observe_many("ann", e, m, timestamps=[86400.0 * 7 * d for d in range(8)])
        result = tracker.trend("ann", by="week")
    payload = json.loads(json.dumps(result.to_dict()))
    assert payload["users"] == ["ann"] and payload["by"] == result.by
    assert payload["windows"] == result.to_records()
    assert len(payload["changes"]) == len(result.changes)


@pytest.fixture
def small(make_tracker):
    """A tracker with ten days of ann's adl_00, one performance a day from START."""
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(world=world)
    e, m = world.performances("adl_00", 10)
    stamps = [START.timestamp() + 86400 * day for day in range(10)]
    tracker.observe_many("ann", e, m, timestamps=stamps, labels=["adl_00"] * 10)
    return tracker, world


def test_an_empty_list_of_users_is_refused_naming_the_parameter(small) -> None:
    # was: the SQL compiler's "[POSTCOMPILE_name_1]" syntax error, as a StoreError
    tracker, world = small
    store, e = tracker.store, world.performances("adl_00", 1)[0][0]
    for function, call in (
        ("trend", lambda: trends.trend(store, [])),
        ("trend", lambda: tracker.trend([])),
        ("trend_per_user", lambda: trends.trend_per_user(store, [])),
        ("similar_episodes", lambda: trends.similar_episodes(store, e, users=[])),
        ("similar_episodes", lambda: trends.similar_episodes(store, e, users=iter([]))),
    ):
        with pytest.raises(ParameterError, match=f"'users' parameter of {function} must name"):
            call()


def test_similar_episodes_refuses_an_unknown_adl_as_trend_does(small) -> None:
    # was: [] for an ADL nobody has, where trend raises UnknownLabelError
    tracker, world = small
    e = world.performances("adl_00", 1)[0][0]
    for users in ("ann", ["ann"], None):
        with pytest.raises(UnknownLabelError, match="Unknown ADL 'ghost'; the ADLs of ") as caught:
            trends.similar_episodes(tracker.store, e, users=users, adl="ghost")
        assert caught.value.value == "ghost"
    with pytest.raises(ParameterError, match="'adl'"):
        trends.similar_episodes(tracker.store, e, adl=7)
    # a known ADL without episodes in scope: no typo, just nothing to show
    tracker.register("newcomer")
    assert trends.similar_episodes(tracker.store, e, users="newcomer", adl="adl_00") == []


@pytest.mark.parametrize("days", [-5, 0])
def test_a_baseline_that_is_not_start_before_end_is_refused(small, days) -> None:
    # was: accepted, and every window's drift came out NaN
    tracker, _ = small
    baseline = (START + timedelta(days=5), START + timedelta(days=5 + days))
    for call in (
        lambda: trends.trend(tracker.store, "ann", adl="adl_00", baseline=baseline),
        lambda: trends.trend_per_user(tracker.store, ["ann"], adl="adl_00", baseline=baseline),
    ):
        with pytest.raises(ParameterError, match="'baseline' parameter must have start < end"):
            call()
    kept = trends.trend(tracker.store, "ann", adl="adl_00", by="day", baseline=(START, baseline[0]))
    assert np.isfinite(kept.values("drift")).any()


@pytest.mark.parametrize(
    ("options", "says"),
    [
        ({"cusum_k": -1.0}, "cusum_k >= 0"),
        ({"cusum_h": 0.0}, "cusum_h > 0"),
        ({"cusum_h": float("nan")}, "'cusum_h'"),
        ({"cusum_k": "big"}, "'cusum_k'"),
    ],
)
def test_cusum_parameters_are_checked_whether_or_not_a_metric_is_detected(
    small, options, says
) -> None:
    # was: checked only when detect named a metric
    tracker, _ = small
    refused = (ParameterError, NonFiniteError)
    for detect in ((), ("count",)):
        with pytest.raises(refused, match=says):
            trends.trend(tracker.store, "ann", detect=detect, **options)
        with pytest.raises(refused, match=says):
            trends.trend_per_user(tracker.store, ["ann"], detect=detect, **options)


@pytest.mark.parametrize(
    ("ts", "says"),
    [
        ("1e300", r"is float 1e\+300"),
        ("-1", r"is float -1\.0"),
        ("'yesterday'", "is str 'yesterday'"),
    ],
)
def test_a_stored_time_the_store_never_writes_is_named_not_blamed_on_the_period(
    make_tracker, durable_url, ts, says
) -> None:
    # was: "The 'end' parameter must be ..." for 1e300, though no end was given, and
    # float()'s ValueError for text
    import sqlalchemy as sa

    if ts.startswith("'") and "://" in durable_url:
        pytest.skip("PostgreSQL's float column refuses the text itself")
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 3)
    made = tracker.observe_many("ann", e, m, timestamps=[START.timestamp() + i for i in range(3)])
    engine = sa.create_engine(durable_url if "://" in durable_url else f"sqlite:///{durable_url}")
    with engine.begin() as connection:
        connection.exec_driver_sql(f"UPDATE observations SET ts = {ts} WHERE id = {made[1].id}")
    engine.dispose()
    for call in (
        lambda: trends.trend(tracker.store, "ann"),
        lambda: trends.trend(tracker.store, None, adl="adl_00"),
        lambda: trends.trend_per_user(tracker.store, ["ann"]),
    ):
        with pytest.raises(CorruptDataError, match=f"'ts' of the (oldest|newest) .* {says}"):
            call()
    with pytest.raises(CorruptDataError, match=f"'ts' of row {made[1].id} {says}"):
        trends.similar_episodes(tracker.store, e[0], users="ann")


@pytest.mark.parametrize("by", ["day", "month", timedelta(hours=1)])
def test_a_period_of_the_data_holds_its_first_and_last_observation(make_tracker, store_url, by):
    # was: the oldest observation left out when its time, between microseconds, rounded
    # up in the period's start; the newest left out beyond the year 2255, where
    # newest + 1e-6 is newest
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(store_url, world=world)
    e, m = world.performances("adl_00", 4)
    stamps = {"ann": [1798096346.4483938, 1798103546.4483938], "bob": [2.2e11, 2.2e11 + 3600.5]}
    assert datetime.fromtimestamp(stamps["ann"][0], UTC).timestamp() > stamps["ann"][0]
    assert stamps["bob"][1] + 1e-6 == stamps["bob"][1]
    for name, times in stamps.items():
        tracker.observe_many(name, e[:2], m[:2], timestamps=times)
        counts = trends.trend(tracker.store, name, by=by, percentiles=False).values("count")
        assert counts.sum() == 2 and counts[0] >= 1 and counts[-1] >= 1, (name, counts)
        each = trends.trend_per_user(tracker.store, [name], by=by, percentiles=False)
        assert each[name].values("count").sum() == 2


@pytest.mark.parametrize(
    ("state", "says"),
    [
        ("99", "is int 99"),
        ("-1", "is int -1"),
        ("'dancing'", "is str 'dancing'"),
        ("1.5", "is float 1.5"),
    ],
    ids=["99", "-1", "text", "fraction"],
)
def test_a_stored_state_that_is_no_code_is_named_by_the_aggregate(
    make_tracker, durable_url, state, says
) -> None:
    # was: the row counted in `count` and in no state's rate, so the rates of
    # its window summed to less than 1 and nothing said why
    import sqlalchemy as sa

    if not state.lstrip("-").isdigit() and "://" in durable_url:
        pytest.skip("PostgreSQL's integer column refuses or rounds the value itself")
    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 4)
    made = tracker.observe_many("ann", e, m, timestamps=[START.timestamp() + i for i in range(4)])
    tracker.observe_many("bob", e, m, timestamps=[START.timestamp() + i for i in range(4)])
    engine = sa.create_engine(durable_url if "://" in durable_url else f"sqlite:///{durable_url}")
    with engine.begin() as connection:
        connection.exec_driver_sql(
            f"UPDATE observations SET state = {state} WHERE id = {made[2].id}"
        )
        before = connection.exec_driver_sql("SELECT * FROM observations ORDER BY id").all()
    options = {"drift": False, "percentiles": False}
    for call in (
        lambda: trends.trend(tracker.store, "ann", **options),
        lambda: trends.trend(tracker.store, "ann", adl=made[2].label, by="month", **options),
        lambda: trends.trend(tracker.store, None),
        lambda: trends.trend_per_user(tracker.store, ["ann", "bob"], **options),
    ):
        with pytest.raises(CorruptDataError, match=f"'state' of row {made[2].id} {says}") as caught:
            call()
        assert "changed outside adlstate" in str(caught.value)
        assert caught.value.value[:2] == ("state", made[2].id)
    # bob's windows hold no such row, nor does a period without it
    assert trends.trend(tracker.store, "bob", **options).values("count").sum() == 4
    later = trends.trend(tracker.store, "ann", start=START.timestamp() + 3, **options)
    assert later.values("count").sum() == 1
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT * FROM observations ORDER BY id").all() == before
    engine.dispose()


def test_a_stored_state_that_is_no_code_in_the_drift_baseline_is_named(
    make_tracker, durable_url
) -> None:
    # was: drift reads the performed states alone, so a tampered row in its
    # baseline but outside the period was left out of the baseline unsaid
    import sqlalchemy as sa

    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 8)
    day = 86400.0
    stamps = [START.timestamp() + i * day for i in range(8)]
    made = tracker.observe_many("ann", e, m, timestamps=stamps)
    baseline = (START, START + timedelta(days=4))
    period = {"adl": made[1].label, "start": START + timedelta(days=4), "by": "day"}
    engine = sa.create_engine(durable_url if "://" in durable_url else f"sqlite:///{durable_url}")
    with engine.begin() as connection:
        connection.exec_driver_sql(f"UPDATE observations SET state = 99 WHERE id = {made[1].id}")
    with pytest.raises(CorruptDataError, match=f"'state' of row {made[1].id} is int 99"):
        trends.trend(tracker.store, "ann", baseline=baseline, percentiles=False, **period)
    # the period alone, without drift, holds no such row
    alone = trends.trend(tracker.store, "ann", drift=False, percentiles=False, **period)
    assert alone.values("count").sum() == 4
    engine.dispose()


def test_a_trend_reads_one_snapshot_while_others_write(make_tracker, durable_url) -> None:
    # was: on PostgreSQL (READ COMMITTED) each of a trend's statements saw the
    # rows committed before it, so its period, counts and percentiles could
    # disagree with one another
    from adlstate.store.trend_reads import Scope, open_trend_reads

    world = World(dim=16, n_adls=4, seed=5)
    tracker = make_tracker(durable_url, world=world)
    e, m = world.performances("adl_00", 4)
    tracker.observe_many("ann", e[:2], m[:2], timestamps=[START.timestamp() + i for i in (0, 1)])
    store = tracker.store
    everyone = Scope(user_ids=None, adl=None)
    with open_trend_reads(store.engine, store.dialect, {}) as reads:
        first = reads.period(everyone)
        tracker.observe_many("ann", e[2:], m[2:], timestamps=[START.timestamp() + 99] * 2)
        assert reads.period(everyone) == first
    assert trends.trend(store, "ann", percentiles=False).values("count").sum() == 4
