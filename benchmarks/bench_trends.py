"""Trend queries on a store of 1,000,000 observations (issue 5).

Run: python benchmarks/bench_trends.py   (builds the store first: about a minute)

100 users x 10 ADLs x 3 years (about 9 performances a day each). Every
figure is compared with the same aggregate written by hand in SQL, run in
the same process on the same file, with a covering index built for it.
"""

from __future__ import annotations

import sqlite3
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import per_call

from adlstate import Tracker, trends
from adlstate.simulate import World

START = datetime(2023, 1, 2, tzinfo=UTC)  # a Monday
DAYS = 3 * 365
USERS, PER_USER = 100, 10_000


def build(path: Path) -> None:
    world = World(dim=32, n_adls=10, seed=8)
    tracker = Tracker(path)
    tracker.seed(*world.seed_set(per_class=100))
    rng = np.random.default_rng(8)
    for user in range(USERS):
        style = world.style(offset=0.5, spread=0.6)
        labels = rng.integers(world.n_adls, size=PER_USER)
        noise = rng.normal(size=(PER_USER, world.dim)) * world.spreads[labels, None] * style.spread
        embeddings = world.centres[labels] + style.offset + noise
        motions = world.motion_profiles[labels] * np.exp(rng.normal(0, 0.15, (PER_USER, 19)))
        stamps = np.sort(START.timestamp() + rng.random(PER_USER) * DAYS * 86400)
        tracker.observe_many(f"user_{user:03d}", embeddings, motions, timestamps=stamps)
    tracker.close()


WEEKLY = """
SELECT CAST((ts - ?) / 604800.0 AS INTEGER) AS w, count(*), sum(state = 1), sum(state = 3),
       sum(state = 2), sum(state = 0), avg(s), avg(mean_motion)
FROM observations WHERE user_id = ? AND label = ? AND ts >= ? AND ts < ? GROUP BY w
"""
DAILY = """
SELECT CAST((ts - ?) / 86400.0 AS INTEGER) AS d, count(*), sum(state = 1), sum(state = 3),
       sum(state = 2), sum(state = 0), avg(s), avg(mean_motion)
FROM observations WHERE ts >= ? AND ts < ? GROUP BY d
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "trends.db"
        began = time.perf_counter()
        build(path)
        print(
            f"store of {USERS * PER_USER:,} observations built in "
            f"{time.perf_counter() - began:.0f} s"
        )
        raw = sqlite3.connect(path)
        raw.execute(
            "CREATE INDEX bench_cover_user ON observations "
            "(user_id, label, ts, state, s, mean_motion)"
        )
        raw.execute("CREATE INDEX bench_cover_ts ON observations (ts, state, s, mean_motion)")
        raw.execute("ANALYZE")
        tracker = Tracker(path)
        store = tracker.store
        end = START + timedelta(days=DAYS)
        user_id = store.user_id("user_042")
        args = (START.timestamp(), user_id, "adl_03", START.timestamp(), end.timestamp())
        plan = raw.execute("EXPLAIN QUERY PLAN " + WEEKLY, args).fetchall()
        hand = per_call(lambda: raw.execute(WEEKLY, args).fetchall(), min_time=0.5)
        ours = per_call(
            lambda: trends.trend(
                store,
                "user_042",
                adl="adl_03",
                start=START,
                end=end,
                by="week",
                drift=False,
                percentiles=False,
            ),
            min_time=0.5,
        )
        print(
            f"\none user, one ADL, weekly over 3 years: ours {ours * 1e3:.1f} ms, by hand "
            f"{hand * 1e3:.1f} ms, ratio {ours / hand:.2f} (target <= 2) "
            f"{'OK' if ours / hand <= 2 else 'MISSED'}"
        )
        print(f"  hand-written plan: {plan}")
        args = (START.timestamp(), START.timestamp(), end.timestamp())
        hand = per_call(lambda: raw.execute(DAILY, args).fetchall(), min_time=1.0, repeats=3)
        ours = per_call(
            lambda: trends.trend(store, None, start=START, end=end, by="day", percentiles=False),
            min_time=1.0,
            repeats=3,
        )
        print(
            f"cohort daily aggregate, all users: ours {ours * 1e3:.0f} ms, by hand "
            f"{hand * 1e3:.0f} ms, ratio {ours / hand:.2f} (target <= 1.5) "
            f"{'OK' if ours / hand <= 1.5 else 'MISSED'}"
        )
        drift = per_call(
            lambda: trends.trend(store, "user_042", adl="adl_03", start=START, end=end, by="month"),
            min_time=0.5,
        )
        print(
            f"centroid drift, one user and ADL, by month over 3 years: {drift * 1e3:.1f} ms "
            f"(target < 100 ms) {'OK' if drift < 0.1 else 'MISSED'}"
        )
        tracker.close()
        raw.close()


if __name__ == "__main__":
    main()
