"""The store's speed against raw sqlite3 doing the same inserts (issue 4).

Run: python benchmarks/bench_store.py  [--million] [--history-only] [--postgres]
(a few minutes; --million adds the 1,000,000-observation open test, several
minutes more; --history-only runs only the observe-against-history figures;
--postgres only durable observe on PostgreSQL at 127.0.0.1:5432, against raw
psycopg one-row transactions with the same insert, in scratch databases)

Raw sqlite3 inserts the same rows (same columns, same float32 blobs) into
the same schema (made by adlstate, same indexes), in WAL mode, measured in
the same run. Ours includes everything observe does: validation, scoring
against the user's space, the decision, the class update and the commit.
The tracker runs in steady state: one user with their own class for each
of 11 ADLs (about 300 members each), performing the ADLs in turn. The
history figures take one user with ~100, ~2,000 and ~20,000 members in each
of 3 classes, measured in turn in each round against the same raw inserts,
and the same ~20,000 with ``habit_window=200`` (classes of the latest 200).
Each series of timed runs starts with the set-up's dirty pages written
back (``settled``), and synchronous FULL, whose commits wait on the disk,
is taken in 40 short alternating turns on one raw connection, as
PostgreSQL is. The *floor* is raw's one-row transactions with an
``EmbeddingSpace``'s score and add of each row between them (the nearest
class and eq. 5-8 alone: no decision, no checks, no tracker), against raw
alone, at ~300 members/class and at each history size: what an observe
built on this core's statistics could reach at best, since the work
between two commits also slows the commits.
"""

from __future__ import annotations

import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import sqlalchemy as sa

from adlstate import EmbeddingSpace, Tracker
from adlstate.simulate import World
from adlstate.store import Store
from adlstate.store.codec import encode
from adlstate.store.schema import metadata, observations

COLUMNS = [c.name for c in observations.columns if c.name != "id"]
N_SINGLE = 3000
N_BATCH = 100_000
N_FULL = 2000
FULL_TURNS = 40
PAIRS = 3


def world_and_tracker(path: Path, synchronous: str = "normal"):
    world = World(dim=128, n_adls=11, seed=7)
    labels, embeddings, motions = world.seed_set(per_class=200)
    tracker = Tracker(path, synchronous=synchronous)
    tracker.seed(labels, embeddings, motions)
    warm_e, warm_m = [], []
    for _ in range(300):
        for label in world.labels:
            e, m = world.performances(label, 1)
            warm_e.append(e[0])
            warm_m.append(m[0])
    tracker.observe_many(
        "ann", np.array(warm_e), np.array(warm_m), timestamps=np.arange(len(warm_e)) + 1e9
    )
    return world, tracker


def stream(world: World, n: int):
    embeddings, motions = [], []
    for i in range(n):
        e, m = world.performances(world.labels[i % len(world.labels)], 1)
        embeddings.append(e[0])
        motions.append(m[0])
    return np.array(embeddings), np.array(motions)


def raw_rows(embeddings, motions, labels):
    """The rows observe writes for this stream: its ADLs in turn, decided seen."""
    rows = []
    for i, (e, m) in enumerate(zip(embeddings, motions, strict=True)):
        label = labels[i % len(labels)]
        values = {c: None for c in COLUMNS}
        values.update(
            user_id=1,
            seed_id=1,
            ts=2e9 + i,
            embedding=encode(e),
            motion=encode(m),
            mean_motion=float(m.mean()),
            state=1,
            label=label,
            entered=label,
            s=0.01,
            d_min=1.0,
            d_k=1.0,
            var_k=1.0,
            n_k=300,
            score=1.0,
            p_value=0.5,
            t_unseen=1.3,
            t_atypical=1.2,
            n_calibration=999,
            personal=False,
        )
        rows.append(tuple(values[c] for c in COLUMNS))
    return rows


def raw_connection(path: Path, synchronous: str) -> sqlite3.Connection:
    Store(path).close()  # the same schema and indexes
    connection = sqlite3.connect(path, isolation_level=None)
    connection.execute("PRAGMA journal_mode=WAL")
    connection.execute(f"PRAGMA synchronous={synchronous.upper()}")
    return add_seed_and_user(connection)


def add_seed_and_user(connection: sqlite3.Connection) -> sqlite3.Connection:
    """The seed and user (both id 1) that raw_rows refer to."""
    connection.execute(
        "INSERT INTO seeds (created_at, dim, n_joints, m_min, m_max, note) "
        "VALUES (0, 128, 19, 0.1, 1.0, '')"
    )
    connection.execute("INSERT INTO users (name, created_at) VALUES ('ann', 0)")
    return connection


SQL = f"INSERT INTO observations ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})"


#: CPU seconds per call of each raw_single and ours_single run, in order: on a
#: shared machine the wall-clock ratio moves with the load, the CPU one far less.
CPU: list[float] = []


def settled() -> None:
    """Write back every dirty page before a series of timed runs: otherwise the
    kernel's writeback of what a set-up wrote (ext4 orders data before the
    journal commit) lands in whichever run's next fsync comes; under
    synchronous FULL it measured several times the commit itself. Once per
    series, not per run: on PostgreSQL a sync before each turn of 50 made
    every commit's fsync 5-10 times slower (raw 250-600 commits/s against
    1,500-3,000) and the ratio fsync-bound (0.96 against 0.51 without)."""
    os.sync()


def raw_rate(connection: sqlite3.Connection, rows, before=None) -> float:
    """One-row transactions per second on ``connection``, inserting ``rows``;
    ``before(i)`` called before the i-th, if given."""
    start, cpu = time.perf_counter(), time.process_time()
    for i, row in enumerate(rows):
        if before is not None:
            before(i)
        connection.execute("BEGIN")
        connection.execute(SQL, row)
        connection.execute("COMMIT")
    rate = len(rows) / (time.perf_counter() - start)
    CPU.append((time.process_time() - cpu) / len(rows))
    return rate


def raw_single(path: Path, rows, synchronous: str) -> float:
    connection = raw_connection(path, synchronous)
    rate = raw_rate(connection, rows)
    connection.close()
    return rate


def floor_space(world: World, per_class: int) -> EmbeddingSpace:
    """A bare space of ``per_class`` members of each of the world's ADLs."""
    space = EmbeddingSpace(world.dim)
    for label in world.labels:
        space.add_many([label] * per_class, world.performances(label, per_class)[0])
    return space


def raw_with_space(path: Path, rows, space: EmbeddingSpace, embeddings, labels) -> float:
    """Raw's one-row transactions with ``space.score`` and ``space.add`` of each row
    between them: eq. 5-8 and the nearest class alone, without the decision, the
    checks or the tracker. No store doing that work in this core can be faster."""

    def score_and_add(i: int) -> None:
        space.score(embeddings[i])
        space.add(labels[i % len(labels)], embeddings[i])

    connection = raw_connection(path, "normal")
    rate = raw_rate(connection, rows, score_and_add)
    connection.close()
    return rate


def floor_pairs(folder: Path, world: World, per_class: int, embeddings, rows):
    """``PAIRS`` (floor, raw alone) rates: :func:`raw_with_space` on a fresh space of
    ``per_class`` members of each ADL, and :func:`raw_single`, on the same ``rows``."""
    pairs = []
    for k in range(PAIRS):
        raw = raw_single(folder / f"raw_alone_{per_class}_{k}.db", rows, "normal")
        space = floor_space(world, per_class)
        path = folder / f"raw_floor_{per_class}_{k}.db"
        pairs.append((raw_with_space(path, rows, space, embeddings, world.labels), raw))
    return pairs


def raw_memory_connection() -> sqlite3.Connection:
    """An in-memory raw connection with the store's tables and indexes."""
    connection = sqlite3.connect(":memory:", isolation_level=None)
    engine = sa.create_engine("sqlite://", creator=lambda: connection, poolclass=sa.pool.StaticPool)
    metadata.create_all(engine)
    return add_seed_and_user(connection)


def raw_many(path: Path | None, rows) -> float:
    """Rows per second of one executemany transaction (``path`` None: in memory)."""
    connection = raw_memory_connection() if path is None else raw_connection(path, "normal")
    settled()
    start = time.perf_counter()
    connection.execute("BEGIN")
    connection.executemany(SQL, rows)
    connection.execute("COMMIT")
    rate = len(rows) / (time.perf_counter() - start)
    connection.close()
    return rate


def ours_single(tracker: Tracker, embeddings, motions, start: float = 2e9) -> float:
    began, cpu = time.perf_counter(), time.process_time()
    for i in range(embeddings.shape[0]):
        tracker.observe("ann", embeddings[i], motions[i], timestamp=start + i)
    CPU.append((time.process_time() - cpu) / embeddings.shape[0])
    return embeddings.shape[0] / (time.perf_counter() - began)


def cpu_pairs(count: int) -> str:
    """The last ``count`` (raw, ours) CPU figures of CPU, as text."""
    pairs = list(zip(CPU[-2 * count :: 2], CPU[-2 * count + 1 :: 2], strict=True))
    return "CPU per call, ours / raw: " + ", ".join(
        f"{o * 1e6:.0f} / {r * 1e6:.0f} us ({r / o:.2f})" for r, o in pairs
    )


def report(
    name: str, pairs: list[tuple[float, float]], target: float, baseline: str = "raw sqlite3"
) -> None:
    """Print each (ours, raw) pair's rates and ratio; the target is judged on the median."""
    ratios = [ours / raw for ours, raw in pairs]
    median = float(np.median(ratios))
    print(
        f"{name:<40} ours {' '.join(f'{o:7,.0f}' for o, _ in pairs)} /s;  {baseline} "
        f"{' '.join(f'{r:7,.0f}' for _, r in pairs)} /s;  ratios "
        f"{' '.join(f'{x:.2f}' for x in ratios)}, median {median:.2f}  target >= {target}  "
        f"{'OK' if median >= target else 'MISSED'}"
    )


def regime(pairs: list[tuple[float, float]]) -> str:
    """The raw transaction's median time and ours beyond it: where each commit waits
    on an fsync, the ratio moves with the disk's latency more than with our code."""
    raw = float(np.median([1 / r for _, r in pairs]))
    extra = float(np.median([1 / o - 1 / r for o, r in pairs]))
    return (
        f"raw one-row transaction {raw * 1e3:.2f} ms (median), ours {extra * 1e3:+.2f} ms beyond it"
    )


#: (members per class, habit window)
HISTORY_CASES = ((100, None), (2_000, None), (20_000, None), (20_000, 200))
HISTORY_ADLS = 3
N_HISTORY = 300


def enrol(tracker: Tracker, world: World, user: str, per_class: int) -> None:
    """``per_class`` labelled performances of each of the world's ADLs for ``user``."""
    embeddings, motions = [], []
    for label in world.labels:
        e, m = world.performances(label, per_class)
        embeddings.append(e)
        motions.append(m)
    tracker.observe_many(
        user,
        np.concatenate(embeddings),
        np.concatenate(motions),
        timestamps=np.arange(per_class * len(world.labels)) + 1e9,
        labels=[label for label in world.labels for _ in range(per_class)],
    )


def history_tracker(
    path: Path, per_class: int, habit_window: int | None = None
) -> tuple[World, Tracker]:
    """A tracker whose user 'ann' has about ``per_class`` members in each class."""
    world = World(dim=128, n_adls=HISTORY_ADLS, seed=13)
    tracker = Tracker(path, habit_window=habit_window)
    tracker.seed(*world.seed_set(per_class=200))
    enrol(tracker, world, "ann", per_class)
    return world, tracker


def history(folder: Path) -> None:
    """Durable observe against raw one-row transactions as the class grows."""
    trackers = {
        case: history_tracker(folder / f"h_{case[0]}_{case[1]}.db", *case) for case in HISTORY_CASES
    }
    streams = {case: stream(world, N_HISTORY) for case, (world, _) in trackers.items()}
    pairs: dict[tuple[int, int | None], list[tuple[float, float]]] = {c: [] for c in HISTORY_CASES}
    cpu: dict[tuple[int, int | None], list[float]] = {c: [] for c in HISTORY_CASES}
    members = {case: [case[0]] for case in HISTORY_CASES}
    settled()
    for k in range(PAIRS):
        for case, (world, tracker) in trackers.items():
            embeddings, motions = streams[case]
            rows = raw_rows(embeddings, motions, world.labels)
            raw = raw_single(folder / f"raw_history_{case[0]}_{case[1]}_{k}.db", rows, "normal")
            start = 2e9 + k * N_HISTORY
            ours = ours_single(tracker, embeddings, motions, start=start)
            pairs[case].append((ours, raw))
            cpu[case] += CPU[-2:]
    for case, (_, tracker) in trackers.items():
        members[case].append(len(tracker.history("ann")) // HISTORY_ADLS)
    for case in HISTORY_CASES:
        size, window = case
        target = 0.5 if size <= 100 else 0.4
        first, last = members[case]
        name = f"durable observe, {first:,.0f}-{last:,.0f} members/class"
        report(name if window is None else f"{name}, window {window}", pairs[case], target)
        CPU.extend(cpu[case])
        print("    " + cpu_pairs(PAIRS))
        if window is None:
            world = trackers[case][0]
            embeddings, motions = streams[case]
            rows = raw_rows(embeddings, motions, world.labels)
            floor = floor_pairs(folder, world, size, embeddings, rows)
            report(f"    floor at {size:,} members/class", floor, target, baseline="raw alone")
    for _, tracker in trackers.values():
        tracker.close()


def million(folder: Path) -> None:
    path = folder / "million.db"
    world = World(dim=128, n_adls=10, seed=11)
    tracker = Tracker(path)
    tracker.seed(*world.seed_set(per_class=100))
    start = time.perf_counter()
    for user in range(100):
        embeddings, motions = [], []
        for label in world.labels:
            e, m = world.performances(label, 1000)
            embeddings.append(e)
            motions.append(m)
        tracker.observe_many(
            f"user_{user:03d}",
            np.concatenate(embeddings),
            np.concatenate(motions),
            timestamps=np.arange(10_000) * 9000.0 + 1.6e9,
        )
    tracker.close()
    print(
        f"\nbuilt a store of {100 * 10_000:,} observations in {time.perf_counter() - start:.0f} s"
    )
    start = time.perf_counter()
    reopened = Tracker(path)
    opened = time.perf_counter() - start
    e, m = world.performances("adl_03", 1)
    start = time.perf_counter()
    reopened.observe("user_042", e[0], m[0])
    first = time.perf_counter() - start
    print(
        f"open: {opened * 1e3:.0f} ms (target <= 1000 ms) {'OK' if opened <= 1 else 'MISSED'}; "
        f"first observe of a user with 10,000 observations: {first * 1e3:.0f} ms "
        "(their class statistics come from snapshots, not the log)"
    )
    reopened.close()


POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432"
N_POSTGRES = 2000
POSTGRES_TURNS = 40


def postgres() -> None:
    """Durable observe on PostgreSQL against raw psycopg one-row transactions."""
    import psycopg

    admin = psycopg.connect(f"{POSTGRES.replace('+psycopg', '')}/postgres", autocommit=True)
    names = ("adlstate_bench_ours", "adlstate_bench_raw")
    for name in names:
        admin.execute(f"DROP DATABASE IF EXISTS {name}")
        admin.execute(f"CREATE DATABASE {name}")
    try:
        world, tracker = world_and_tracker(f"{POSTGRES}/{names[0]}")  # type: ignore[arg-type]
        Store(f"{POSTGRES}/{names[1]}").close()  # the same schema and indexes
        raw = psycopg.connect(f"{POSTGRES.replace('+psycopg', '')}/{names[1]}")
        raw.execute(
            "INSERT INTO seeds (created_at, dim, n_joints, m_min, m_max, note) "
            "VALUES (0, 128, 19, 0.1, 1.0, '')"
        )
        raw.execute("INSERT INTO users (name, created_at) VALUES ('ann', 0)")
        raw.commit()
        embeddings, motions = stream(world, N_POSTGRES)
        rows = raw_rows(embeddings, motions, world.labels)
        insert = SQL.replace("?", "%s")
        cursor = raw.cursor()
        # Short turns taken in alternation: the commit's fsync dominates both,
        # and its latency drifts with the machine's other disk traffic.
        pairs = []
        turns = POSTGRES_TURNS
        turn = N_POSTGRES // turns
        settled()
        for k in range(turns):
            chunk = slice(k * turn, (k + 1) * turn)
            start = time.perf_counter()
            for row in rows[chunk]:  # BEGIN, INSERT, COMMIT: psycopg's one-row transaction
                cursor.execute(insert, row)
                raw.commit()
            raw_rate = turn / (time.perf_counter() - start)
            ours = ours_single(tracker, embeddings[chunk], motions[chunk], start=2e9 + k * turn)
            pairs.append((ours, raw_rate))
        report("PostgreSQL durable observe", pairs, 0.7, "raw psycopg")
        print(f"    {regime(pairs)}")
        tracker.close()
        raw.close()
    finally:
        for name in names:
            admin.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
        admin.close()


def main() -> None:
    print(
        f"{PAIRS} interleaved pairs of runs each (raw first, then ours); the first of a process "
        "pays for fresh memory pages that later ones reuse, so every pair is printed"
    )
    with tempfile.TemporaryDirectory() as folder_name:
        folder = Path(folder_name)
        if "--postgres" in sys.argv:
            postgres()
            return
        history(folder)
        if "--history-only" in sys.argv:
            return
        world, tracker = world_and_tracker(folder / "ours.db")
        embeddings, motions = stream(world, N_SINGLE)
        rows = raw_rows(embeddings, motions, world.labels)
        pairs = []
        settled()
        for k in range(PAIRS):
            raw = raw_single(folder / f"raw_{k}.db", rows, "normal")
            pairs.append((ours_single(tracker, embeddings, motions, start=2e9 + k * N_SINGLE), raw))
        report("durable observe, one transaction each", pairs, 0.5)
        print("    " + cpu_pairs(PAIRS))
        tracker.close()
        settled()
        pairs = floor_pairs(folder, world, 300, embeddings, rows)
        report("floor: raw + EmbeddingSpace score and add", pairs, 0.5, baseline="raw alone")
        print(
            "    the floor is raw's transactions with eq. 5-8 of each row between them (~300 "
            "members/class, no decision): an observe in this core is at most as fast"
        )

        batch_e, batch_m = stream(world, N_BATCH)
        batch_rows = raw_rows(batch_e, batch_m, world.labels)
        pairs = []
        for k in range(PAIRS):
            raw = raw_many(folder / f"raw_many_{k}.db", batch_rows)
            _, many_tracker = world_and_tracker(folder / f"ours_many_{k}.db")
            settled()
            start = time.perf_counter()
            many_tracker.observe_many("ann", batch_e, batch_m, timestamps=np.arange(N_BATCH) + 2e9)
            pairs.append((N_BATCH / (time.perf_counter() - start), raw))
            many_tracker.close()
        report("observe_many 100,000 in one transaction", pairs, 0.6)

        _, full_tracker = world_and_tracker(folder / "ours_full.db", "full")
        # Short turns taken in alternation, as on PostgreSQL: each commit waits on
        # an fsync whose latency drifts several-fold with the disk's other traffic.
        pairs = []
        turn = N_FULL // FULL_TURNS
        raw_full = raw_connection(folder / "raw_full.db", "full")
        settled()
        for k in range(FULL_TURNS):
            chunk = slice(k * turn, (k + 1) * turn)
            raw = raw_rate(raw_full, rows[chunk])
            ours = ours_single(
                full_tracker, embeddings[chunk], motions[chunk], start=2e9 + k * turn
            )
            pairs.append((ours, raw))
        raw_full.close()
        report("durable observe, synchronous FULL", pairs, 0.8)
        print(f"    {regime(pairs)}")
        cpu_ours, cpu_raw = (
            np.median(CPU[-2 * FULL_TURNS + 1 :: 2]),
            np.median(CPU[-2 * FULL_TURNS :: 2]),
        )
        print(
            f"    CPU per call, medians: ours {cpu_ours * 1e6:.0f} us, raw {cpu_raw * 1e6:.0f} us"
        )
        full_tracker.close()
        if "--million" in sys.argv:
            million(folder)


if __name__ == "__main__":
    main()
