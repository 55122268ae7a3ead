"""Longitudinal health trends over stored observations.

:func:`trend` aggregates one user's (or a cohort's) observations over
calendar windows: counts, the rates of each decision, the mean and
percentiles of S, the mean motion, each joint's mean motion, and centroid
drift, the distance of each window's centroid of an ADL from a baseline
period's centroid in units of the baseline's mean distance D_k. "Her
hand-washing has drifted 1.8 typical spreads from last spring" is
``trend(store, "her", adl="wash hands", baseline=(spring_start,
spring_end)).values("drift")``.

The package, one module per concept:

* :mod:`~adlstate.trends.windows`: UTC calendar days, weeks (from Monday),
  months, or any fixed :class:`~datetime.timedelta` counted from ``start``;
* :mod:`~adlstate.trends.metrics`: :func:`trend`, :func:`trend_per_user`
  and the :class:`Trend` they return, every metric read by name
  (:data:`METRICS`); the SQL is the store's
  (:mod:`adlstate.store.trend_reads`);
* :mod:`~adlstate.trends.changes`: :func:`detect_changes`, a two-sided
  CUSUM on any series;
* :mod:`~adlstate.trends.episodes`: :func:`similar_episodes`, the stored
  performances nearest to an embedding (through :mod:`adlstate._index`);
* :mod:`~adlstate.trends.plotting`: :func:`plot`, what a clinician reads.
"""

from __future__ import annotations

from adlstate.trends.changes import Change, detect_changes
from adlstate.trends.episodes import Episode, similar_episodes
from adlstate.trends.metrics import METRICS, Trend, trend, trend_per_user
from adlstate.trends.plotting import axis_label, plot

__all__ = [
    "METRICS",
    "Change",
    "Episode",
    "Trend",
    "axis_label",
    "detect_changes",
    "plot",
    "similar_episodes",
    "trend",
    "trend_per_user",
]
