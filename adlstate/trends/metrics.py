"""The windowed metrics of a user or cohort: :func:`trend` and its :class:`Trend`.

Counts, state rates and means come from one SQL aggregate grouped by window
(:mod:`adlstate.store.trend_reads`, over an index that leads on the user or
on time); percentiles of S from one sorted read of S; per-joint motion and
drift from the blobs of the asked user and ADL only. Every column is read
by name.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import ParameterError, UnknownLabelError
from adlstate.store import Store
from adlstate.store.schema import STATE_CODES
from adlstate.store.trend_reads import Scope, TrendReads, Windows
from adlstate.trends.changes import Change, check_cusum, detect_changes
from adlstate.trends.windows import (
    as_datetime,
    covering,
    default_baseline,
    in_period,
    just_after,
    window_starts,
    windows_of,
)
from adlstate.validation import check_bool, check_name, check_sequence, check_timestamp

__all__ = [
    "METRICS",
    "Trend",
    "check_adl",
    "check_users",
    "trend",
    "trend_per_user",
    "window_percentiles",
]

#: The series a :class:`Trend` holds.
METRICS = (
    "count",
    "seen_rate",
    "atypical_rate",
    "unseen_rate",
    "non_adl_rate",
    "s_mean",
    "s_p10",
    "s_p50",
    "s_p90",
    "mean_motion",
    "drift",
)
_PERCENTILES = (10, 50, 90)
#: The states of a performance of the ADL (what drift is measured on).
_PERFORMED = (STATE_CODES["seen"], STATE_CODES["atypical"])


def _unknown_metric(metric: str) -> UnknownLabelError:
    return UnknownLabelError(
        f"Unknown metric {metric!r}; choose one of {', '.join(METRICS)}.", metric
    )


@dataclass(frozen=True)
class Trend:
    """Windows of one user's or cohort's observations, one ADL or all.

    ``starts`` are the windows' starts (UTC); every metric of
    :data:`METRICS` is a (W,) float64 array through :meth:`values`, NaN for
    a window without data. ``joint_motion`` is (W, J) when asked for.
    """

    users: tuple[str, ...]
    adl: str | None
    by: str
    starts: tuple[datetime, ...]
    series: dict[str, NDArray[np.float64]]
    joint_motion: NDArray[np.float64] | None = None
    baseline: tuple[datetime, datetime] | None = None
    baseline_mean_distance: float | None = None
    changes: tuple[Change, ...] = field(default=())

    def values(self, metric: str) -> NDArray[np.float64]:
        """The (W,) series of ``metric``."""
        if not isinstance(metric, str) or metric not in self.series:
            raise _unknown_metric(metric)
        return self.series[metric]

    def to_numpy(self) -> NDArray[np.float64]:
        """A (W, len(METRICS)) array, columns in :data:`METRICS` order."""
        return np.column_stack([self.series[m] for m in METRICS])

    def to_records(self) -> list[dict[str, Any]]:
        """One dict per window: its start and every metric (None for NaN)."""
        out = []
        for i, start in enumerate(self.starts):
            row: dict[str, Any] = {"start": start.isoformat()}
            for metric in METRICS:
                value = float(self.series[metric][i])
                row[metric] = None if math.isnan(value) else value
            out.append(row)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The trend as JSON-ready values: users, adl, by, the baseline period,
        :meth:`to_records` as ``windows`` and each change point (times in ISO 8601)."""
        return {
            "users": list(self.users),
            "adl": self.adl,
            "by": self.by,
            "baseline": [moment.isoformat() for moment in self.baseline or ()],
            "windows": self.to_records(),
            "changes": [
                {"when": c.when.isoformat(), "metric": c.metric, "direction": c.direction}
                for c in self.changes
            ],
        }

    def to_dataframe(self) -> Any:
        """A pandas DataFrame indexed by window start (needs pandas)."""
        import pandas as pd

        return pd.DataFrame(
            {m: self.series[m] for m in METRICS}, index=pd.Index(self.starts, name="start")
        )


def window_percentiles(
    index: NDArray[np.intp], values: NDArray[np.float64], windows: int, q: float
) -> NDArray[np.float64]:
    """The ``q``-th percentile of each window's values, NaN for an empty window.

    ``values`` are sorted by (``index``, value). Linear interpolation between
    the closest ranks, with the arithmetic of ``np.percentile``'s default
    method (the same bits), for every window at once.
    """
    out = np.full(windows, np.nan)
    keep = (index >= 0) & (index < windows)
    index, values = index[keep], values[keep]
    if index.shape[0] == 0:
        return out
    first = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])
    counts = np.diff(np.r_[first, index.shape[0]])
    virtual = (counts - 1) * (q / 100)
    previous = np.floor(virtual)
    above = virtual >= counts - 1
    low = np.where(above, counts - 1, previous).astype(np.intp)
    high = np.where(above, counts - 1, previous + 1).astype(np.intp)
    gamma = virtual - np.where(above, -1.0, previous)
    a, b = values[first + low], values[first + high]
    diff = b - a
    result = np.where(gamma >= 0.5, b - diff * (1 - gamma), a + diff * gamma)
    out[index[first]] = result
    return out


def _window_sums(
    index: NDArray[np.intp], values: NDArray[np.float64], windows: int, keep: NDArray[np.bool_]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Per-window sums (windows, D) and counts (windows,) of the kept rows of ``values``."""
    sums = np.zeros((windows, values.shape[1]))
    np.add.at(sums, index[keep], values[keep])
    return sums, np.bincount(index[keep], minlength=windows)


def _per_joint(reads: TrendReads, scope: Scope, windows: Windows, n: int) -> NDArray[np.float64]:
    index, _, motion = reads.blobs_by_window(scope, windows, "motion")
    if index.shape[0] == 0:
        return np.full((n, 0), np.nan)
    sums, counts = _window_sums(index, motion.astype(np.float64), n, (index >= 0) & (index < n))
    with np.errstate(invalid="ignore"):
        return np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], np.nan)


def _drift(
    reads: TrendReads,
    scope: Scope,
    windows: Windows,
    n: int,
    base: tuple[datetime, datetime],
) -> tuple[NDArray[np.float64], float | None]:
    """Each window's centroid distance from the baseline's, in baseline D_k units."""
    low, high = base[0].timestamp(), base[1].timestamp()
    # one read covers the period and the baseline, wherever the baseline lies
    span = replace(windows, low=min(windows.low, low), high=max(windows.high, high))
    index, stamps, matrix = reads.blobs_by_window(scope, span, "embedding", _PERFORMED)
    # the read takes the performed states alone: a tampered state in the
    # baseline, outside the period the aggregate checks, would be dropped unsaid
    for before, after in ((span.low, windows.low), (windows.high, span.high)):
        if before < after:
            reads.refuse_unknown_states(scope, replace(span, low=before, high=after))
    drift = np.full(n, np.nan)
    in_reference = (stamps >= low) & (stamps < high)
    if index.shape[0] == 0 or np.count_nonzero(in_reference) < 2:
        return drift, None
    embeddings = matrix.astype(np.float64)
    reference = embeddings[in_reference]
    centre = reference.mean(axis=0)
    mean_distance = float(np.linalg.norm(reference - centre, axis=1).mean())
    keep = (stamps >= windows.low) & (stamps < windows.high) & (index >= 0) & (index < n)
    if not keep.any():
        return drift, mean_distance
    sums, counts = _window_sums(index, embeddings, n, keep)
    # A baseline window is measured against the baseline without its own
    # performances, so that its drift carries the same noise as any other's.
    base_sums, base_counts = _window_sums(index, embeddings, n, keep & in_reference)
    rest = reference.shape[0] - base_counts
    measured = (counts > 0) & (rest > 0)
    if mean_distance > 0 and measured.any():
        own = base_counts[measured, None]
        reference_centres = np.where(
            own > 0, (reference.sum(axis=0) - base_sums[measured]) / rest[measured, None], centre
        )
        offsets = sums[measured] / counts[measured, None] - reference_centres
        drift[measured] = np.sqrt(np.einsum("ij,ij->i", offsets, offsets)) / mean_distance
    return drift, mean_distance


def _aggregate_series(
    reads: TrendReads, scope: Scope, windows: Windows, n: int
) -> dict[str, NDArray[np.float64]]:
    series = {metric: np.full(n, np.nan) for metric in METRICS}
    series["count"] = np.zeros(n)
    table = reads.aggregates(scope, windows)
    index = table["bucket"].astype(np.intp)
    inside = (index >= 0) & (index < n)
    index = index[inside]
    counts = table["count"][inside]
    series["count"][index] = counts
    for state in STATE_CODES:
        series[f"{state}_rate"][index] = table[state][inside] / counts
    series["s_mean"][index] = table["s_mean"][inside]
    series["mean_motion"][index] = table["mean_motion"][inside]
    return series


def check_users(users: Any, function: str) -> list[str] | None:
    """The names of ``users``, a parameter of ``function``: one name or a non-empty
    sequence of names (a list), or None for every user.

    An empty sequence is refused: it would ask for nobody's trend, which is
    no more than an error made elsewhere.
    """
    if users is None:
        return None
    names = [users] if isinstance(users, str) else check_sequence(users, "users")
    if not names:
        raise ParameterError(
            f"The 'users' parameter of {function} must name at least one user, or be None for "
            f"every user; got {users!r} instead.",
            users,
        )
    return [check_name(name, "users") for name in names]


def trend(
    store: Store,
    users: str | Sequence[str] | None = None,
    *,
    adl: str | None = None,
    start: Any = None,
    end: Any = None,
    by: str | timedelta = "week",
    baseline: tuple[Any, Any] | None = None,
    baseline_windows: int = 8,
    per_joint: bool = False,
    drift: bool = True,
    percentiles: bool = True,
    detect: Sequence[str] = (),
    cusum_k: float = 0.75,
    cusum_h: float = 6.0,
) -> Trend:
    """Aggregate observations by window (see :mod:`adlstate.trends`).

    Parameters
    ----------
    store:
        The store.
    users:
        One user, several (a cohort: not an empty list), or None for every user.
    adl:
        One ADL: observations decided nearest to it (seen, atypical or
        unseen); None for all observations, non-ADL included.
    start, end:
        The period (datetimes, naive meaning UTC, or epoch seconds); by
        default that of the data.
    by:
        ``"day"``, ``"week"``, ``"month"`` or a timedelta.
    baseline:
        The baseline period for drift and change detection (start < end), taken
        as given;
        by default the first ``baseline_windows`` windows, but never more
        than half of the windows (so a short series keeps windows to compare
        with its baseline).
    baseline_windows:
        The default baseline's length in windows (8), at most half of them.
    per_joint:
        Also each joint's mean motion per window (reads motion blobs).
    drift:
        Compute centroid drift when ``adl`` is given (reads embedding blobs).
    percentiles:
        The 10th, 50th and 90th percentiles of S per window (reads S of
        every row in scope, from the index).
    detect:
        Metrics to run :func:`~adlstate.trends.detect_changes` on.
    cusum_k, cusum_h:
        Its ``k`` (>= 0) and ``h`` (> 0), checked whether or not ``detect``
        names a metric.

    Raises
    ------
    UnknownUserError
        A user is not in the store.
    UnknownLabelError
        ``adl`` is none of the users' ADLs (the population's or their own,
        listed in the message), or a metric of ``detect`` is unknown.
    ParameterError
        No observations to take the period from, an empty list of users, or
        a bad period, window, baseline or CUSUM parameter.
    """
    adl, checked = _checked_options(
        adl,
        {
            "baseline": baseline,
            "detect": detect,
            "per_joint": per_joint,
            "drift": drift,
            "percentiles": percentiles,
            "cusum_k": cusum_k,
            "cusum_h": cusum_h,
        },
    )
    baseline, detect = checked["baseline"], checked["detect"]
    per_joint, drift, percentiles = checked["per_joint"], checked["drift"], checked["percentiles"]
    cusum_k, cusum_h = checked["cusum_k"], checked["cusum_h"]
    names = check_users(users, "trend")
    # one connection and one read transaction (one snapshot) for every query
    with store.trend_reads() as reads:
        if names is None:
            user_names, scope = reads.user_names(), Scope(None, adl)
        else:
            user_names, scope = tuple(names), Scope(reads.user_ids(names), adl)
        whose = "every user" if names is None else ", ".join(names)
        period = _checked_period(reads, scope, whose, start is None or end is None)
        return _trend(
            reads,
            user_names,
            scope,
            period=period,
            start=start,
            end=end,
            by=by,
            baseline=baseline,
            baseline_windows=baseline_windows,
            per_joint=per_joint,
            drift=drift,
            percentiles=percentiles,
            detect=detect,
            cusum_k=cusum_k,
            cusum_h=cusum_h,
        )


#: The options of :func:`trend` besides ``adl``, with their defaults (read
#: from its signature, so that :func:`trend_per_user` cannot drift from it).
_OPTIONS = {
    name: parameter.default
    for name, parameter in inspect.signature(trend).parameters.items()
    if parameter.kind is inspect.Parameter.KEYWORD_ONLY and name != "adl"
}


def _checked_options(adl: Any, options: dict[str, Any]) -> tuple[str | None, dict[str, Any]]:
    """``adl`` and ``options`` (of :func:`trend`) with the ADL's name, the flags,
    the metrics to detect, the CUSUM's parameters (whether or not a metric is
    detected: a bad one is an error either way) and the baseline checked; the
    rest as given."""
    checked = dict(options)
    for flag in ("per_joint", "drift", "percentiles"):
        checked[flag] = check_bool(checked[flag], flag)
    checked["detect"] = check_sequence(checked["detect"], "detect")
    _check_metrics(checked["detect"])
    checked["cusum_k"], checked["cusum_h"] = check_cusum(
        checked["cusum_k"], checked["cusum_h"], ("cusum_k", "cusum_h")
    )
    if checked["baseline"] is not None:
        checked["baseline"] = _check_baseline(checked["baseline"])
    return (None if adl is None else check_name(adl, "adl")), checked


def _check_baseline(baseline: Any) -> tuple[datetime, datetime]:
    """``baseline`` as its (start, end) pair of aware datetimes, start < end."""
    pair = check_sequence(baseline, "baseline")
    if len(pair) != 2:
        raise ParameterError(
            f"The 'baseline' parameter must be a (start, end) pair; got {baseline!r}.", baseline
        )
    start, end = as_datetime(pair[0], "baseline"), as_datetime(pair[1], "baseline")
    if not start < end:
        # an empty or reversed baseline has no centroid: every drift would be NaN
        raise ParameterError(
            f"The 'baseline' parameter must have start < end; got {start} and {end}.",
            (pair[0], pair[1]),
        )
    return start, end


def _check_metrics(detect: Sequence[str]) -> None:
    for metric in detect:
        if not isinstance(metric, str) or metric not in METRICS:
            raise _unknown_metric(metric)


def _checked_period(
    reads: TrendReads, scope: Scope, whose: str, needed: bool
) -> tuple[float, float] | None:
    """The scope's period (None when it has no observations, or is not ``needed`` and
    not read), once its ADL is known to be one of its users': the population's, one
    of their own, or one their observations are nearest to (an older seed's). An ADL
    with observations in scope needs no other question; UnknownLabelError otherwise."""
    adl = scope.adl
    if adl is None and not needed:
        return None
    found = reads.period(scope)
    if adl is None or found is not None:
        return found
    check_adl(reads, scope, whose)
    return None


def check_adl(reads: TrendReads, scope: Scope, whose: str) -> None:
    """Raise :class:`~adlstate.UnknownLabelError` unless the scope's ADL is one of its
    users' (``whose``, for the message): the population's or one of their own.

    For a scope without observations of the ADL: one with them knows it.
    """
    adl = scope.adl
    known = reads.seed_adls() | reads.own_adls(scope.user_ids)
    if adl is not None and adl not in known:
        raise UnknownLabelError(
            f"Unknown ADL {adl!r}; the ADLs of {whose}: "
            f"{', '.join(repr(label) for label in sorted(known)) or 'none'}.",
            adl,
        )


def _trend(
    reads: TrendReads,
    user_names: tuple[str, ...],
    scope: Scope,
    *,
    period: tuple[float, float] | None,
    start: Any,
    end: Any,
    by: str | timedelta,
    baseline: tuple[datetime, datetime] | None,
    baseline_windows: int,
    per_joint: bool,
    drift: bool,
    percentiles: bool,
    detect: Sequence[str],
    cusum_k: float,
    cusum_h: float,
) -> Trend:
    """:func:`trend` of ``scope`` on ``reads``, its ADL and metrics checked
    (every option as :func:`trend` has it, defaults applied), ``period`` the
    scope's (:func:`_checked_period`; read only when ``start`` or ``end`` is None)."""
    adl = scope.adl
    oldest = newest = 0.0
    if start is None or end is None:
        if period is None:
            raise ParameterError(f"No observations for users {user_names} and ADL {adl!r}.", adl)
        oldest, newest = period
    start = oldest if start is None else start
    end = just_after(newest) if end is None else end
    low, high = check_timestamp(start, "start"), check_timestamp(end, "end")
    first, last = covering(low, high, start, end)
    if not low < high:
        raise ParameterError(
            f"The period must have start < end; got {first} and {last}.", (first, last)
        )
    starts = window_starts(first, last, by)
    windows = windows_of(starts, low, high, by)
    n = len(starts)
    series = _aggregate_series(reads, scope, windows, n)
    if percentiles:
        index, s = reads.s_by_window(scope, windows)
        for q in _PERCENTILES:
            series[f"s_p{q}"] = window_percentiles(index, s, n, q)
    joint_motion = _per_joint(reads, scope, windows, n) if per_joint else None
    base = default_baseline(starts, last, baseline_windows) if baseline is None else baseline
    baseline_distance = None
    if adl is not None and drift:
        series["drift"], baseline_distance = _drift(reads, scope, windows, n, base)
    in_base = in_period(starts, base)
    changes: list[Change] = []
    for metric in detect:
        changes += detect_changes(
            series[metric], starts, metric=metric, baseline=in_base, k=cusum_k, h=cusum_h
        )
    return Trend(
        users=user_names,
        adl=adl,
        by=by if isinstance(by, str) else str(by),
        starts=tuple(starts),
        series=series,
        joint_motion=joint_motion,
        baseline=base,
        baseline_mean_distance=baseline_distance,
        changes=tuple(changes),
    )


def trend_per_user(
    store: Store, users: Sequence[str] | None = None, **options: Any
) -> dict[str, Trend]:
    """:func:`trend` of each user on their own, over one common period.

    The per-user breakdown of a cohort: ``users`` is a list of names, or
    None for every user; ``options`` are those of :func:`trend`. Unless
    ``start`` and ``end`` are given, the period is that of the cohort's data
    (of ``adl``, when given), so that every user's windows start on the
    same dates and can be compared side by side; a user without data then
    has windows of count 0. ``adl`` must be an ADL of the cohort (the
    population's or one user's own), not of each user; every trend is read
    in one read transaction. Raises as :func:`trend` does.

    Example
    -------
    >>> from adlstate import Tracker
    >>> from adlstate.simulate import World
    >>> world = World(dim=4, n_adls=2, seed=0)
    >>> tracker = Tracker()
    >>> tracker.seed(*world.seed_set(per_class=20))
    1
    >>> for i, name in enumerate(["ann", "bob"]):
    ...     e, m = world.performances("adl_00", 4)
    ...     _ = tracker.observe_many(name, e, m, timestamps=[86400.0 * (i + d) for d in range(4)])
    >>> each = trend_per_user(tracker.store, by="day", drift=False, percentiles=False)
    >>> {name: result.values("count").tolist() for name, result in each.items()}
    {'ann': [1.0, 1.0, 1.0, 1.0, 0.0], 'bob': [0.0, 1.0, 1.0, 1.0, 1.0]}
    """
    if isinstance(users, str):
        raise ParameterError(
            "The 'users' parameter of trend_per_user must be a list of users or None; got "
            f"{users!r} (use trend() for one user).",
            users,
        )
    adl = options.pop("adl", None)
    unknown = sorted(set(options) - set(_OPTIONS))
    if unknown:
        raise TypeError(f"trend_per_user() got an unexpected keyword argument {unknown[0]!r}")
    adl, settings = _checked_options(adl, {**_OPTIONS, **options})
    users = check_users(users, "trend_per_user")
    start, end = settings.pop("start"), settings.pop("end")
    # one read transaction: every user's windows from one snapshot of the log
    with store.trend_reads() as reads:
        names = list(reads.user_names()) if users is None else list(users)
        if not names:
            raise ParameterError(
                "trend_per_user needs at least one user; the store has none.", names
            )
        ids = reads.user_ids(names)
        # the cohort's ADL: a user without data of it gets windows of count 0
        found = _checked_period(
            reads,
            Scope(ids, adl),
            "every user" if users is None else ", ".join(names),
            start is None or end is None,
        )
        if start is None or end is None:
            if found is None:
                raise ParameterError(
                    f"No observations for users {tuple(names)} and ADL {adl!r}.", adl
                )
            start = found[0] if start is None else start
            end = just_after(found[1]) if end is None else end
        return {
            name: _trend(
                reads, (name,), Scope((uid,), adl), period=None, start=start, end=end, **settings
            )
            for name, uid in zip(names, ids, strict=True)
        }
