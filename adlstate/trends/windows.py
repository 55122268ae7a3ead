"""Calendar windows: UTC days, weeks (from Monday), months, or any fixed span."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import ParameterError
from adlstate.store.trend_reads import Windows
from adlstate.validation import check_timestamp

__all__ = [
    "as_datetime",
    "covering",
    "default_baseline",
    "in_period",
    "just_after",
    "window_starts",
    "windows_of",
]

_FIXED = {"day": timedelta(days=1), "week": timedelta(days=7)}
#: The most windows one trend computes: every day a store can hold a time of
#: (1970 to 9999: 2,932,897 days), so only a window shorter than a day can reach it.
MAX_WINDOWS = 3_000_000


def as_datetime(value: Any, name: str) -> datetime:
    """``value`` (a datetime, naive meaning UTC, or epoch seconds) as an aware datetime.

    Either must be a time a store can hold (:func:`check_timestamp`: 1970 to
    9999 UTC); a datetime keeps its time zone, in which its windows start.
    """
    seconds = check_timestamp(value, name)
    if isinstance(value, datetime):
        return value if value.tzinfo else value.replace(tzinfo=UTC)
    return datetime.fromtimestamp(seconds, tz=UTC)


def window_starts(start: datetime, end: datetime, by: str | timedelta) -> list[datetime]:
    """The starts of the windows ``by`` that cover ``[start, end)``."""
    if isinstance(by, timedelta):
        if by <= timedelta(0):
            raise ParameterError(f"The 'by' window must be positive; got {by!r}.", by)
        step, first = by, start
    elif not isinstance(by, str) or by not in ("day", "week", "month"):
        raise ParameterError(
            f"The 'by' parameter must be 'day', 'week', 'month' or a timedelta; got "
            f"{type(by).__name__} {by!r}.",
            by,
        )
    elif by == "day":
        step, first = _FIXED["day"], start.replace(hour=0, minute=0, second=0, microsecond=0)
    elif by == "week":
        midnight = start.replace(hour=0, minute=0, second=0, microsecond=0)
        step, first = _FIXED["week"], midnight - timedelta(days=midnight.weekday())
    else:  # month
        starts = []
        current = start.replace(day=1, hour=0, minute=0, second=0, microsecond=0)
        while current < end:
            starts.append(current)
            current = current.replace(
                year=current.year + current.month // 12, month=current.month % 12 + 1
            )
        return starts
    count = max(0, -((first - end) // step))  # ceil, in whole microseconds
    if count > MAX_WINDOWS:
        raise ParameterError(
            f"{count:,} windows of {step} from {start} to {end}; at most {MAX_WINDOWS:,} "
            "(choose a longer window or a shorter period).",
            count,
        )
    return [first + i * step for i in range(count)]


def windows_of(starts: list[datetime], low: float, high: float, by: str | timedelta) -> Windows:
    """The store's description of the windows ``starts`` over ``[low, high)``, UTC
    epoch seconds as asked (a datetime holds only microseconds: the period's own
    bounds, not theirs, say which observations are in it)."""
    if by == "month":
        return Windows(low, high, first_year=starts[0].year, first_month=starts[0].month)
    width = (_FIXED[by] if isinstance(by, str) else by).total_seconds()
    return Windows(low, high, origin=starts[0].timestamp(), width=width)


def covering(low: float, high: float, start: Any, end: Any) -> tuple[datetime, datetime]:
    """``start`` and ``end`` (as :func:`as_datetime` reads them) moved out to the
    microsecond that covers ``[low, high)``, their epoch seconds: a time between
    microseconds rounds to the nearer, and rounded in it would leave the period's
    first or last observation outside every window."""
    first, last = as_datetime(start, "start"), as_datetime(end, "end")
    if first.timestamp() > low:
        first -= timedelta(microseconds=1)
    if last.timestamp() < high:
        last += timedelta(microseconds=1)
    return first, last


def just_after(newest: float) -> float:
    """The end of a period whose newest time is ``newest``: the least float after it
    by a microsecond or more (beyond a few thousand years a float's step is larger
    than a microsecond, and ``newest + 1e-6`` would be ``newest``)."""
    return max(newest + 1e-6, math.nextafter(newest, math.inf))


def default_baseline(
    starts: list[datetime], end: datetime, baseline_windows: int
) -> tuple[datetime, datetime]:
    """The first ``baseline_windows`` windows, but never more than half of them.

    A baseline as long as the series would leave nothing to compare with it
    (six monthly windows under the old default of eight had no change point
    however the series moved). With one window the baseline is empty.
    """
    if isinstance(baseline_windows, bool) or not isinstance(baseline_windows, int):
        raise ParameterError(
            f"The 'baseline_windows' parameter must be an int >= 1; got {baseline_windows!r}.",
            baseline_windows,
        )
    if baseline_windows < 1:
        raise ParameterError(
            f"The 'baseline_windows' parameter must be an int >= 1; got {baseline_windows!r}.",
            baseline_windows,
        )
    n = min(baseline_windows, len(starts) // 2)
    return starts[0], (starts[n] if n < len(starts) else end)


def in_period(starts: list[datetime], period: tuple[datetime, datetime]) -> NDArray[np.bool_]:
    """Which windows start inside ``period``."""
    return np.array([period[0] <= s < period[1] for s in starts], dtype=bool)
