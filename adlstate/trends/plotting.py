"""Plots of trends: what a clinician reads, every axis with its unit."""

from __future__ import annotations

import os
import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np

from adlstate.errors import ParameterError, UnknownLabelError
from adlstate.trends.metrics import METRICS, Trend
from adlstate.validation import check_path, check_sequence, check_text

__all__ = ["axis_label", "plot"]


#: What each metric's axis reads, with its unit; rates are drawn in percent.
_AXIS_LABELS = {
    "count": "count (performances per window)",
    "s_mean": "mean S (eq. 6, no unit)",
    "s_p10": "10th percentile of S (eq. 6, no unit)",
    "s_p50": "median S (eq. 6, no unit)",
    "s_p90": "90th percentile of S (eq. 6, no unit)",
    "mean_motion": "mean motion (joint path length per window, skeleton units)",
    "drift": "drift (typical spreads: baseline D_k)",
}


def _is_rate(metric: str) -> bool:
    return metric.endswith("_rate")


def axis_label(metric: str) -> str:
    """The y-axis label of ``metric`` in :func:`plot`, with its unit.

    >>> axis_label("atypical_rate")
    'atypical rate (% of performances)'
    >>> axis_label("drift")
    'drift (typical spreads: baseline D_k)'
    """
    if not isinstance(metric, str):
        raise UnknownLabelError(
            f"Unknown metric {metric!r}; choose one of {', '.join(METRICS)}.", metric
        )
    if _is_rate(metric):
        return f"{metric.removesuffix('_rate').replace('_', '-')} rate (% of performances)"
    if metric not in _AXIS_LABELS:
        raise UnknownLabelError(
            f"Unknown metric {metric!r}; choose one of {', '.join(METRICS)}.", metric
        )
    return _AXIS_LABELS[metric]


def _panel_title(item: Trend) -> str:
    who = ", ".join(item.users) if len(item.users) <= 3 else f"{len(item.users)} users"
    return f"{who}: {item.adl or 'all ADLs'}"


def plot(
    trends: Trend | Sequence[Trend], metric: str, path: Any, *, title: str | None = None
) -> Any:
    """Draw ``metric`` over time, one panel per trend, and save it to ``path``.

    Each panel is titled with its user(s) and activity and shows the series,
    the baseline period (shaded), the baseline's usual range (its mean +- 2
    standard deviations, clipped to the metric's possible values) and the
    detected change points (dashed lines); the legend, beside the panel so
    that it covers no data, names every mark. Rates are drawn in percent on
    [0, 100]; every axis says its unit (:func:`axis_label`). Needs
    matplotlib (the ``plot`` extra). Returns the figure.
    """
    try:
        import matplotlib
    except ImportError as error:
        raise ImportError(
            f"trends.plot needs matplotlib ({error}): pip install 'adlstate[plot]'"
        ) from None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [trends] if isinstance(trends, Trend) else check_sequence(trends, "trends")
    if not panels:
        raise ParameterError("plot needs at least one trend.", trends)
    if not all(isinstance(item, Trend) for item in panels):
        raise ParameterError(
            "The 'trends' parameter must be a Trend or a sequence of them; got "
            f"{', '.join(sorted({type(item).__name__ for item in panels}))}.",
            trends,
        )
    if isinstance(path, (str, os.PathLike)):
        path = check_path(path, "path")
    elif not hasattr(path, "write"):
        raise ParameterError(
            f"The 'path' parameter must be a file path or a binary file; got "
            f"{type(path).__name__} {path!r}.",
            path,
        )
    if title is not None:
        title = check_text(title, "title")
    ylabel = axis_label(metric)
    rate = _is_rate(metric)
    figure, axes = plt.subplots(
        len(panels), 1, figsize=(11, 3.0 * len(panels) + 0.8), sharex=True, squeeze=False
    )
    for axis, item in zip(axes[:, 0], panels, strict=True):
        values = item.values(metric) * (100.0 if rate else 1.0)
        axis.plot(
            item.starts,
            values,
            marker="o",
            markersize=3,
            linewidth=1.4,
            color="#1f5fa8",
            label=f"{ylabel.split(' (')[0]}, by {item.by}",
            zorder=3,
        )
        top = float(np.nanmax(values)) if np.isfinite(values).any() else 1.0
        if item.baseline is not None and item.baseline[0] < item.baseline[1]:
            axis.axvspan(
                item.baseline[0],
                item.baseline[1],
                color="#bbbbbb",
                alpha=0.3,
                label="baseline period",
                zorder=1,
            )
            in_base = np.array([item.baseline[0] <= s < item.baseline[1] for s in item.starts])
            reference = values[in_base & ~np.isnan(values)]
            if reference.shape[0] >= 2:
                centre, spread = float(reference.mean()), float(reference.std(ddof=1))
                low = max(centre - 2 * spread, 0.0)  # every metric is >= 0
                high = min(centre + 2 * spread, 100.0) if rate else centre + 2 * spread
                axis.axhspan(
                    low, high, color="#9bbf85", alpha=0.35, label="baseline mean +- 2 sd", zorder=2
                )
                top = max(top, high)
        styles = {"up": ("--", "change point (CUSUM): up"), "down": (":", "change point: down")}
        for change in item.changes:
            if change.metric == metric:
                linestyle, label = styles[change.direction]
                axis.axvline(
                    change.when,
                    color="#c0392b",
                    linestyle=linestyle,
                    linewidth=1.4,
                    label=label,
                    zorder=4,
                )
        axis.set_ylim(0.0, 100.0 if rate else max(top, 1e-9) * 1.08)
        axis.set_title(_panel_title(item), fontsize=10, loc="left")
        axis.set_ylabel(textwrap.fill(ylabel, 30), fontsize=9)  # two lines fit a short panel
        axis.grid(alpha=0.3)
        handles, labels = axis.get_legend_handles_labels()
        unique = dict(zip(labels, handles, strict=True))  # one entry per kind of mark
        axis.legend(
            unique.values(),
            unique.keys(),
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            fontsize=8,
            borderaxespad=0.0,
        )
    axes[-1, 0].set_xlabel(f"window start (UTC; one point per {panels[0].by})")
    figure.suptitle(
        title
        or f"{ylabel.split(' (')[0]} by {panels[0].by}: "
        + "; ".join(_panel_title(p) for p in panels),
        fontsize=11,
    )
    figure.autofmt_xdate()
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return figure
