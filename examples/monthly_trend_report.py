"""A clinician's monthly report: is her hand-washing drifting from last spring?

Run: python examples/monthly_trend_report.py   (writes monthly-report.png here)
"""

from __future__ import annotations

import tempfile
from datetime import UTC, datetime
from pathlib import Path

from adlstate import Tracker, trends
from adlstate.simulate import World, history

world = World(dim=32, n_adls=5, seed=9)
world.labels = ["wash hands", "brush teeth", "drink water", "put on jacket", "eat with fork"]
with tempfile.TemporaryDirectory() as folder:
    tracker = Tracker(Path(folder) / "clinic.db")
    tracker.seed(*world.seed_set(per_class=150))
    style = world.style(offset=0.5, spread=0.6)
    stamps, _, embeddings, motions = history(
        world,
        style,
        days=365,
        per_day=5,
        start=datetime(2026, 1, 1, tzinfo=UTC).timestamp(),
        decline={"wash hands": 1.2},
    )
    tracker.observe_many("maria", embeddings, motions, timestamps=stamps)
    spring = (datetime(2026, 3, 1, tzinfo=UTC), datetime(2026, 6, 1, tzinfo=UTC))
    report = tracker.trend(
        "maria", adl="wash hands", by="month", baseline=spring, detect=["drift"], per_joint=True
    )
    print("month     performances  atypical  drift from spring (typical spreads)")
    for start, count, atypical, drift in zip(
        report.starts,
        report.values("count"),
        report.values("atypical_rate"),
        report.values("drift"),
        strict=True,
    ):
        print(f"{start:%Y-%m}   {count:>10.0f}  {atypical:>8.0%}  {drift:5.2f}")
    # The habit follows a slow decline (seen performances join it), so single
    # decisions stay "seen"; drift from a fixed baseline is what shows it.
    weekly = tracker.trend("maria", adl="wash hands", by="week", baseline=spring, detect=["drift"])
    for change in weekly.changes:
        print(
            f"change point: drift went {change.direction} from the week of {change.when:%Y-%m-%d}"
        )
    hands = [
        trends.trend(tracker.store, "maria", adl=adl, by="month", baseline=spring, detect=["drift"])
        for adl in ("wash hands", "brush teeth")
    ]
    trends.plot(hands, "drift", "monthly-report.png", title="maria: drift from spring")
    print("plot written to monthly-report.png")
    tracker.close()
