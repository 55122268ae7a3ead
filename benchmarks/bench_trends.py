"""Trend queries on a store of 1,000,000 observations (issues 5 and 17).

Run: python benchmarks/bench_trends.py [STORE]   (builds the store first, a few
minutes; with STORE, a file kept for the next run)

100 users x 10 ADLs x 3 years (about 9 performances a day each). Every
figure is compared with the same figures computed by hand, run in the same
process on the same file and the same indexes (the store's own): raw
sqlite3 statements, and for percentiles and drift the fewest numpy
operations that finish them (one sorted read of S; one read of the
embeddings).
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
from _timing import interleaved, per_call

from adlstate import Tracker, trends
from adlstate.simulate import World

START = datetime(2023, 1, 2, tzinfo=UTC)  # a Monday
DAYS = 3 * 365
USERS, PER_USER = 100, 10_000
WEEK, DAY = 604800.0, 86400.0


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


AGGREGATE = """
SELECT CAST((ts - :origin) / :width AS INTEGER) AS w, count(*), sum(state = 0), sum(state = 1),
       sum(state = 2), sum(state = 3), avg(s), avg(mean_motion)
FROM observations WHERE {where} ts >= :low AND ts < :high GROUP BY w
"""
S_SORTED = """
SELECT CAST((ts - :origin) / :width AS INTEGER) AS w, s FROM observations
WHERE {where} ts >= :low AND ts < :high AND s IS NOT NULL ORDER BY w, s
"""
EMBEDDINGS = """
SELECT CAST((ts - :origin) / :width AS INTEGER) AS w, ts, embedding FROM observations
WHERE user_id = :user AND label = :adl AND state IN (1, 3) AND ts >= :low AND ts < :high
ORDER BY ts, id
"""
ONE_ADL = "user_id = :user AND label = :adl AND"


def hand_percentiles(rows: list[tuple[int, float]], windows: int) -> np.ndarray:
    """10th/50th/90th percentiles per window of (window, S) rows sorted by both."""
    table = np.array(rows, dtype=np.float64).reshape(len(rows), 2)
    index = table[:, 0].astype(np.intp)
    first = np.flatnonzero(np.r_[True, index[1:] != index[:-1]])
    counts = np.diff(np.r_[first, len(index)])
    out = np.full((3, windows), np.nan)
    for row, q in enumerate((0.1, 0.5, 0.9)):
        position = (counts - 1) * q
        low = np.floor(position).astype(np.intp)
        high = np.minimum(low + 1, counts - 1)
        a, b = table[first + low, 1], table[first + high, 1]
        out[row, index[first]] = a + (b - a) * (position - low)
    return out


def hand_drift(rows: list[tuple[int, float, bytes]], windows: int, base_end: float) -> np.ndarray:
    """Each window's centroid distance from the baseline centroid, in baseline D_k."""
    index = np.array([r[0] for r in rows], dtype=np.intp)
    stamps = np.array([r[1] for r in rows])
    vectors = np.frombuffer(b"".join(r[2] for r in rows), "<f4").reshape(len(rows), -1)
    vectors = vectors.astype(np.float64)
    reference = vectors[stamps < base_end]
    centre = reference.mean(axis=0)
    spread = np.linalg.norm(reference - centre, axis=1).mean()
    sums = np.zeros((windows, vectors.shape[1]))
    np.add.at(sums, index, vectors)
    counts = np.bincount(index, minlength=windows)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.linalg.norm(sums / counts[:, None] - centre, axis=1) / spread


def ratio_line(what: str, ours: float, hand: float, target: float) -> str:
    ratio = ours / hand
    verdict = "OK" if ratio <= target else "MISSED"
    return (
        f"{what}: ours {ours * 1e3:.2f} ms, by hand {hand * 1e3:.2f} ms, ratio {ratio:.2f} "
        f"(target <= {target}) {verdict}"
    )


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(folder) / "trends.db"
        if not path.exists():
            began = time.perf_counter()
            build(path)
            print(
                f"store of {USERS * PER_USER:,} observations built in "
                f"{time.perf_counter() - began:.0f} s"
            )
        raw = sqlite3.connect(path)
        raw.execute("ANALYZE")
        tracker = Tracker(path)
        store = tracker.store
        end = START + timedelta(days=DAYS)
        one = {
            "user": store.user_id("user_042"),
            "adl": "adl_03",
            "origin": START.timestamp(),
            "width": WEEK,
            "low": START.timestamp(),
            "high": end.timestamp(),
        }
        weeks = (DAYS + 6) // 7
        base_end = START.timestamp() + 8 * WEEK
        sql_one = AGGREGATE.format(where=ONE_ADL)
        s_one = S_SORTED.format(where=ONE_ADL)

        def hand_defaults() -> object:
            aggregate = raw.execute(sql_one, one).fetchall()
            spread = hand_percentiles(raw.execute(s_one, one).fetchall(), weeks)
            drift = hand_drift(raw.execute(EMBEDDINGS, one).fetchall(), weeks, base_end)
            return aggregate, spread, drift

        def ours_defaults() -> object:
            return trends.trend(store, "user_042", adl="adl_03", start=START, end=end)

        got = ours_defaults()
        expected = hand_defaults()
        # the same figures: the check that the two sides compute one thing
        assert np.allclose(got.values("s_p50"), expected[1][1], equal_nan=True)
        ours, hand = interleaved(ours_defaults, hand_defaults, calls=20, rounds=5)
        print(
            ratio_line(
                "one user, one ADL, weekly over 3 years, defaults (S percentiles, drift)",
                ours,
                hand,
                2.0,
            )
        )

        def hand_counts() -> object:
            return raw.execute(sql_one, one).fetchall()

        def ours_counts() -> object:
            return trends.trend(
                store,
                "user_042",
                adl="adl_03",
                start=START,
                end=end,
                drift=False,
                percentiles=False,
            )

        ours, hand = interleaved(ours_counts, hand_counts, calls=40, rounds=5)
        print(
            ratio_line(
                "one user, one ADL, weekly over 3 years, counts and means only", ours, hand, 2.0
            )
        )

        month_start = START + timedelta(days=400)
        month_end = month_start + timedelta(days=30)
        cohort = {
            "origin": month_start.timestamp(),
            "width": DAY,
            "low": month_start.timestamp(),
            "high": month_end.timestamp(),
        }
        sql_all, s_all = AGGREGATE.format(where=""), S_SORTED.format(where="")

        def hand_cohort() -> object:
            aggregate = raw.execute(sql_all, cohort).fetchall()
            return aggregate, hand_percentiles(raw.execute(s_all, cohort).fetchall(), 30)

        def ours_cohort() -> object:
            return trends.trend(store, None, start=month_start, end=month_end, by="day")

        ours, hand = interleaved(ours_cohort, hand_cohort, calls=5, rounds=5)
        print(
            ratio_line("cohort of every user, one 30-day window by day, defaults", ours, hand, 1.5)
        )
        plan = raw.execute("EXPLAIN QUERY PLAN " + sql_all, cohort).fetchall()
        print(f"  hand-written plan: {[row[-1] for row in plan]}")

        full = dict(cohort, low=START.timestamp(), high=end.timestamp(), origin=START.timestamp())
        hand = per_call(lambda: raw.execute(sql_all, full).fetchall(), min_time=1.0, repeats=3)
        ours = per_call(
            lambda: trends.trend(store, None, start=START, end=end, by="day", percentiles=False),
            min_time=1.0,
            repeats=3,
        )
        print(
            ratio_line(
                "cohort daily aggregate over 3 years, all users, no percentiles", ours, hand, 1.5
            )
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
