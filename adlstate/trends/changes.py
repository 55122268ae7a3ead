"""Change detection: a two-sided CUSUM on any series, against its baseline."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np

from adlstate.errors import ParameterError
from adlstate.validation import as_float_array, check_finite_number, check_sequence

__all__ = ["Change", "check_cusum", "detect_changes"]


@dataclass(frozen=True)
class Change:
    """A point where a series departed from its baseline (CUSUM alarm)."""

    when: datetime
    index: int
    metric: str
    direction: str  # "up" or "down"
    statistic: float


def check_cusum(k: Any, h: Any, names: tuple[str, str] = ("k", "h")) -> tuple[float, float]:
    """CUSUM's allowance ``k`` (>= 0) and threshold ``h`` (> 0) as floats, else
    :class:`~adlstate.ParameterError` naming them as ``names`` (the caller's
    parameters)."""
    k, h = check_finite_number(k, names[0]), check_finite_number(h, names[1])
    if not (k >= 0 and h > 0):
        raise ParameterError(
            f"CUSUM needs {names[0]} >= 0 and {names[1]} > 0; got {names[0]}={k!r}, "
            f"{names[1]}={h!r}.",
            (k, h),
        )
    return k, h


def detect_changes(
    values: Any,
    times: Sequence[datetime],
    *,
    metric: str = "value",
    baseline: Any = None,
    k: float = 0.75,
    h: float = 6.0,
) -> list[Change]:
    """Two-sided CUSUM alarms on a series, against its baseline.

    The series is standardised by the mean and standard deviation of its
    baseline windows (``baseline``: a boolean mask, by default the first
    quarter), and the windows after the baseline are monitored; with z_t
    the standardised value,

        S+_t = max(0, S+_{t-1} + z_t - k),   S-_t = max(0, S-_{t-1} - z_t - k),

    and an alarm is raised when either exceeds h. The alarm's window is
    reported as the change point; the reference level then moves to the
    mean of the run that raised it and both sums reset, so a lasting shift
    is reported once, not at every window after it. Windows without data
    (NaN) are skipped. A baseline without variation is given a tenth of
    the whole series' standard deviation.

    The defaults k = 0.75, h = 6 are set for baselines estimated from a few
    dozen windows (an estimated baseline raises far more false alarms than
    the textbook run lengths, which assume a known one). Measured on
    standard normal series with a 37-window baseline: about 1.2 false
    alarms per 1,000 windows, and a lasting shift of 1.5 standard
    deviations found after a median of 6 windows.

    Returns the alarms, each with its window start and direction.
    """
    series = as_float_array(values, "values", ndim=1, finite=False)  # NaN: no data
    moments = check_sequence(times, "times")
    if series.shape[0] != len(moments):
        raise ParameterError(
            f"The 'values' ({series.shape[0]}) and 'times' ({len(moments)}) must have the same "
            "length.",
            (series.shape[0], len(moments)),
        )
    k, h = check_cusum(k, h)
    if baseline is None:
        mask = np.arange(series.shape[0]) < max(2, series.shape[0] // 4)
    else:
        try:
            mask = np.asarray(baseline)
        except ValueError:  # ragged nested lists
            mask = np.empty(0, dtype=object)
        if mask.dtype != np.bool_ or mask.shape != series.shape:
            raise ParameterError(
                f"The 'baseline' must be a boolean mask of the {series.shape[0]} windows; got "
                f"{type(baseline).__name__} of shape {mask.shape} and dtype {mask.dtype}.",
                mask.shape,
            )
    reference = series[mask & ~np.isnan(series)]
    if reference.shape[0] < 2:
        return []
    # only what comes after the baseline is monitored against it
    after = int(np.flatnonzero(mask)[-1]) + 1
    centre = float(reference.mean())
    spread = float(reference.std(ddof=1))
    if spread == 0.0:
        overall = series[~np.isnan(series)]
        spread = 0.1 * float(overall.std()) if overall.shape[0] > 1 else 0.0
        if spread == 0.0:
            return []
    upper = lower = 0.0
    run: list[float] = []
    alarms = []
    for i, value in enumerate(series):
        if i < after or np.isnan(value):
            continue
        z = (value - centre) / spread
        upper = max(0.0, upper + z - k)
        lower = max(0.0, lower - z - k)
        run = [] if upper == 0.0 and lower == 0.0 else [*run, float(value)]
        if upper > h or lower > h:
            direction = "up" if upper > h else "down"
            statistic = upper if direction == "up" else lower
            alarms.append(Change(moments[i], i, metric, direction, float(statistic)))
            centre = float(np.mean(run))
            upper = lower = 0.0
            run = []
    return alarms
