"""``adlstate demo``: a simulated household, end to end, on the SQLite default."""

from __future__ import annotations

from collections import Counter
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from adlstate.simulate import World
from adlstate.tracker import Tracker

ADL_NAMES = (
    "wash hands", "brush teeth", "drink water", "eat with fork",
    "put on jacket", "take medication", "fold laundry", "water plants",
)  # fmt: skip


def _say(quiet: bool, text: str = "") -> None:
    if not quiet:
        print(text)


def run(folder: Path, *, days: int = 180, quiet: bool = False) -> dict[str, Any]:
    """Run the demo in ``folder``; returns a summary (printed unless ``quiet``)."""
    folder.mkdir(parents=True, exist_ok=True)
    database = folder / "adlstate.db"
    for leftover in (database, Path(f"{database}-wal"), Path(f"{database}-shm")):
        leftover.unlink(missing_ok=True)
    world = World(dim=32, n_adls=len(ADL_NAMES), separation=4.0, seed=2026)
    world.labels = list(ADL_NAMES)
    tracker = Tracker(database, alpha_unseen=0.01, alpha_atypical=0.02)
    labels, embeddings, motions = world.seed_set(per_class=150)
    tracker.seed(labels, embeddings, motions, note="demo population")
    _say(
        quiet,
        f"Seeded a population of {len(ADL_NAMES)} ADLs ({len(labels)} performances); "
        f"motion gate {tracker.gate}.",
    )

    styles = {
        "ada": world.style(offset=0.8, spread=0.6),
        "ben": world.style(offset=0.8, spread=0.6),
        "cleo": world.style(offset=0.8, spread=0.6),
    }
    declining = ("cleo", "wash hands")
    new_activity = world.novel(200, styles["ben"])  # ben takes up arm exercises
    start = datetime(2026, 1, 5, 8, 0, tzinfo=UTC)
    rng = np.random.default_rng(1)
    plan: list[tuple[datetime, str, Any, Any, str | None, str]] = []
    for name, style in styles.items():  # enrolment: five labelled trials per ADL
        for label in ADL_NAMES:
            e, m = world.performances(label, 5, style)
            plan += [
                (start - timedelta(days=1), name, e[i], m[i], label, "enrol") for i in range(5)
            ]
    for day in range(days):
        for name, style in styles.items():
            for slot in range(6):
                when = start + timedelta(days=day, hours=2 * slot + float(rng.random()))
                label = ADL_NAMES[int(rng.integers(len(ADL_NAMES)))]
                displacement = 0.0
                if (name, label) == declining and day >= days // 3:
                    # after a stable first third, a slow drift away from her habit
                    displacement = 2.0 * (day - days // 3) / max(days - days // 3, 1)
                e, m = world.performances(label, 1, style, displacement=displacement)
                plan.append((when, name, e[0], m[0], None, label))
            if name == "ben" and day % 3 == 0:
                i = day // 3
                plan.append(
                    (
                        start + timedelta(days=day, hours=13),
                        name,
                        new_activity[0][i],
                        new_activity[1][i],
                        None,
                        "new",
                    )
                )
            if rng.random() < 0.5:
                e, m = world.stillness(1)
                plan.append(
                    (start + timedelta(days=day, hours=20), name, e[0], m[0], None, "still")
                )
    plan.sort(key=lambda item: item[0])
    decided: dict[str, Counter[str]] = {name: Counter() for name in styles}
    for when, name, embedding, motion, given, _ in tqdm(
        plan, desc="observing", unit="obs", disable=quiet
    ):
        made = tracker.observe(name, embedding, motion, timestamp=when, label=given)
        if given is None:
            decided[name][made.state.value] += 1

    _say(quiet, f"\nDecisions over {days} days (enrolment excluded):")
    _say(quiet, f"{'user':<8}{'seen':>7}{'atypical':>10}{'unseen':>8}{'non_adl':>9}")
    for name, counts in decided.items():
        _say(
            quiet,
            f"{name:<8}{counts['seen']:>7}{counts['atypical']:>10}{counts['unseen']:>8}"
            f"{counts['non_adl']:>9}",
        )

    from adlstate import trends

    weekly = trends.trend(
        tracker.store, declining[0], adl=declining[1], by="week", detect=["drift"]
    )
    _say(
        quiet,
        f"\n{declining[0]}'s '{declining[1]}' by week: drift from her first "
        f"{min(8, len(weekly.starts))} weeks, in typical spreads, and the share performed "
        "atypically:",
    )
    drift, atypical = weekly.values("drift"), weekly.values("atypical_rate")
    for start_of_week, d, a in zip(weekly.starts, drift, atypical, strict=True):
        bar = "" if np.isnan(d) else "#" * round(10 * d)
        _say(quiet, f"  {start_of_week:%Y-%m-%d}  drift {d:4.2f}  atypical {a:4.0%}  {bar}")
    for change in weekly.changes:
        _say(
            quiet,
            f"  change point: {change.metric} went {change.direction} from the week of "
            f"{change.when:%Y-%m-%d}",
        )
    plot_path: Path | None = folder / "cleo-wash-hands.png"
    try:
        trends.plot(
            [
                weekly,
                trends.trend(tracker.store, "ada", adl=declining[1], by="week", detect=["drift"]),
            ],
            "drift",
            plot_path,
        )
    except ImportError:
        plot_path = None
        _say(quiet, "  (install the 'plot' extra for the plot)")
    series = [None if np.isnan(x) else float(x) for x in drift]

    candidates = tracker.discover("ben")
    named = None
    if candidates:
        best = candidates[0]
        tracker.name_activity("ben", best, "arm exercises")
        named = best.size
        _say(
            quiet,
            f"\nben's unseen performances held {len(candidates)} candidate new ADL(s); the "
            f"largest ({best.size} performances) is now named 'arm exercises'.",
        )
        e, m = new_activity[0][-1], new_activity[1][-1]
        after = tracker.observe("ben", e, m, timestamp=start + timedelta(days=days))
        _say(quiet, f"Next time ben does it: {after.explain()}")
    tracker.close()
    _say(quiet, f"\nThe database is at {database.resolve()}")
    if plot_path is not None:
        _say(quiet, f"The plot is at {plot_path.resolve()}")
    _say(quiet, f"Look at it with: adlstate trend cleo --adl '{declining[1]}' --db {database}")
    return {
        "database": str(database.resolve()),
        "plot": None if plot_path is None else str(plot_path.resolve()),
        "decisions": {name: dict(counts) for name, counts in decided.items()},
        "drift_by_week": series,
        "changes": [
            {"metric": c.metric, "direction": c.direction, "when": c.when.isoformat()}
            for c in weekly.changes
        ],
        "named_activity_size": named,
    }
