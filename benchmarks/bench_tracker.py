"""The tracker in a simulated household, and its speed (issue 3).

Run: python benchmarks/bench_tracker.py [--residents-only | --fleet]   (a few minutes)

Part 1 follows the paper's HRI protocol: a population seed of 11 ADLs;
users with a personal style (an offset from the population and a tighter
spread); each user's first 5 trials per ADL, labelled, build their space;
then streams of seen ADLs, unseen ADLs of two kinds (features unlike any
known class, and blends of two known classes, like "setting the table"),
atypical performances, and non-ADL motion. Success rates are printed beside
the paper's Table 4, and false-alarm rates beside alpha.

Part 2 times observe against one EmbeddingSpace.score plus one add, the
decision of one row against one score, and observe_many against score_many,
measured in the same run.

Part 3 (issue 17) touches many users of a store once each, with and
without a bound on resident users, and prints the memory each touched but
idle user holds, close() time, and a cold user's first observe.

Part 4 (issue 17, ``--fleet``, a few minutes more): a store of 100,000
users, each with a few observations, reopened with the default bound on
resident users; every user observed once. Prints the process's peak
resident memory (target <= 2 GB) and the rate of the last 1,000 users'
first observes against the first 1,000's (each user is loaded from the
store when first observed: the cost must not grow with the users touched).
"""

from __future__ import annotations

import gc
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_store
from _timing import interleaved, per_call

from adlstate import EmbeddingSpace, Tracker
from adlstate.simulate import World

WORLD = {"dim": 32, "n_adls": 11, "separation": 4.0, "seed": 3}
SEED_PER_CLASS = 200
USERS = 6
STYLE = {"offset": 1.0, "spread": 0.6}
DISPLACEMENT = 1.5  # atypical: this many of the user's typical distances off their habit
ROUNDS = 10
ALPHAS = {"alpha_unseen": 0.01, "alpha_atypical": 0.02}
PAPER = {"seen": 0.800, "unseen": 0.800, "atypical": 0.867}


def household() -> None:
    world = World(**WORLD)
    tracker = Tracker(":memory:", **ALPHAS)
    tracker.seed(*world.seed_set(per_class=SEED_PER_CLASS))
    outcomes: dict[str, list[bool]] = {}
    alarms = {"unseen": 0, "atypical": 0, "typical": 0}

    def record(kind: str, ok: bool) -> None:
        outcomes.setdefault(kind, []).append(bool(ok))

    for u in range(USERS):
        style = world.style(**STYLE)
        name = f"user_{u}"
        for label in world.labels:
            embeddings, motions = world.performances(label, 5, style)
            for i in range(5):
                tracker.observe(name, embeddings[i], motions[i], label=label)
        for _ in range(ROUNDS):
            for label in world.labels:
                e, m = world.performances(label, 1, style)
                made = tracker.observe(name, e[0], m[0])
                record("seen", made.state == "seen" and made.label == label)
                alarms["typical"] += 1
                alarms["unseen"] += made.state == "unseen"
                alarms["atypical"] += made.state == "atypical"
                e, m = world.performances(label, 1, style, displacement=DISPLACEMENT)
                made = tracker.observe(name, e[0], m[0])
                record("atypical", made.state == "atypical" and made.label == label)
            for _ in range(3):
                e, m = world.novel(1, style)
                record("unseen (new features)", tracker.observe(name, e[0], m[0]).state == "unseen")
                first, second = world.rng.choice(world.labels, 2, replace=False)
                e, m = world.blend(str(first), str(second), 1, style)
                record("unseen (blend of two)", tracker.observe(name, e[0], m[0]).state == "unseen")
            e, m = world.stillness(3)
            for i in range(3):
                record("non_adl", tracker.observe(name, e[i], m[i]).state == "non_adl")

    print("World:", WORLD, f"seed {SEED_PER_CLASS} per ADL; {USERS} users, style {STYLE};")
    print(f"  atypical = displaced {DISPLACEMENT} typical distances; tracker {ALPHAS}")
    print(f"{'state':<24}{'trials':>8}{'success':>10}{'paper (Table 4)':>18}")
    unseen_all = outcomes["unseen (new features)"] + outcomes["unseen (blend of two)"]
    rows = [
        ("seen", outcomes["seen"], PAPER["seen"]),
        ("unseen (all)", unseen_all, PAPER["unseen"]),
        ("  unseen (new features)", outcomes["unseen (new features)"], None),
        ("  unseen (blend of two)", outcomes["unseen (blend of two)"], None),
        ("atypical", outcomes["atypical"], PAPER["atypical"]),
        ("non_adl", outcomes["non_adl"], None),
    ]
    for name, results, paper in rows:
        paper_text = f"{paper:.1%}" if paper is not None else "-"
        print(f"{name:<24}{len(results):>8}{np.mean(results):>10.1%}{paper_text:>18}")
    typical = alarms["typical"]
    print(
        f"false alarms on {typical} typical performances: unseen "
        f"{alarms['unseen'] / typical:.2%} (alpha_unseen {ALPHAS['alpha_unseen']:.0%}), "
        f"atypical {alarms['atypical'] / typical:.2%} "
        f"(alpha_atypical {ALPHAS['alpha_atypical']:.0%})"
    )
    goals = (
        np.mean(outcomes["seen"]) >= 0.95,
        np.mean(unseen_all) >= 0.90,
        np.mean(outcomes["atypical"]) >= 0.90,
    )
    print(
        "goals (seen >= 95%, unseen >= 90%, atypical >= 90%):",
        "met" if all(goals) else f"MISSED {goals}",
    )


def speed() -> None:
    world = World(dim=128, n_adls=11, seed=5)
    labels, embeddings, motions = world.seed_set(per_class=200)
    tracker = Tracker(":memory:")
    tracker.seed(labels, embeddings, motions)
    stream, stream_motion = world.performances("adl_03", 4096)
    state = {"i": 0}

    def observe():
        i = state["i"] % 4096
        state["i"] += 1
        return tracker.observe("ann", stream[i], stream_motion[i], timestamp=1e9 + state["i"])

    space = EmbeddingSpace(128)
    space.add_many(labels, embeddings)
    single = {"i": 0}

    def score_and_add():
        i = single["i"] % 4096
        single["i"] += 1
        space.score(stream[i])
        space.add("adl_03", stream[i])

    for _ in range(300):  # the user's own class exists, as in a running tracker
        observe()
        score_and_add()
    # Both grow their class with every call and a class's D_k costs more as it
    # grows: the same number of calls each, interleaved, keeps them comparable.
    ours, base = interleaved(observe, score_and_add, calls=400, rounds=5)
    print(
        f"\nobserve (in-memory store): {ours * 1e6:.1f} us; score + add: {base * 1e6:.1f} us "
        "(the same 2,000 calls each, interleaved); "
        f"ratio {ours / base:.2f} (target <= 3) {'OK' if ours / base <= 3 else 'MISSED'}"
    )

    # Deciding alone, one row as observe decides it (the decider is not public:
    # reached through the tracker); the baseline scores the same row.
    decider = tracker._require_decider()
    profile = tracker._user("ann", create=False)
    one, one_mean = stream[7][None, :], stream_motion[7][None, :].mean(axis=1)
    deciding = per_call(lambda: decider.decide(profile, one, one_mean))
    scoring = per_call(lambda: space.score(one[0]))
    print(
        f"decide of one row: {deciding * 1e6:.1f} us; EmbeddingSpace.score of the row: "
        f"{scoring * 1e6:.1f} us; ratio {deciding / scoring:.1f}"
    )

    batch, batch_motion = world.performances("adl_05", 100_000)
    batch_space = EmbeddingSpace(128)
    batch_space.add_many(labels, embeddings)
    many = Tracker(":memory:")
    many.seed(labels, embeddings, motions)
    start = time.perf_counter()
    many.observe_many("bob", batch, batch_motion, timestamps=np.arange(100_000) + 1e9)
    observe_many_time = time.perf_counter() - start
    score_many_time = per_call(lambda: batch_space.score_many(batch), min_time=1.0, repeats=3)
    ratio = score_many_time / observe_many_time
    print(
        f"observe_many 100,000: {100_000 / observe_many_time:,.0f}/s; score_many "
        f"{100_000 / score_many_time:,.0f}/s; throughput ratio {ratio:.2f} (target >= 0.5) "
        f"{'OK' if ratio >= 0.5 else 'MISSED'}"
    )
    # What storing alone costs: raw sqlite3 inserting the same rows (same schema,
    # same indexes), no deciding at all, in memory like this tracker and in a file.
    rows = bench_store.raw_rows(batch, batch_motion, world.labels)
    with tempfile.TemporaryDirectory() as folder:
        for where, path in (("in memory", None), ("in a WAL file", Path(folder) / "raw.db")):
            raw = bench_store.raw_many(path, rows)
            print(
                f"  raw sqlite3 executemany of the same 100,000 rows {where}: {raw:,.0f}/s, so "
                f"any observe_many that stores each row there is at most "
                f"{raw * score_many_time / 100_000:.2f}x score_many"
            )


RESIDENT_USERS = 600
RESIDENT_BOUND = 100
ENROLLED_PER_CLASS = 10
COLD_PER_CLASS = 100
#: Cold users timed; a median of a handful moved by 2x between runs of one machine.
COLD_USERS = 9


def build_store(path: Path, world: World) -> None:
    """RESIDENT_USERS users with ENROLLED_PER_CLASS labelled performances of each
    ADL, and COLD_USERS 'cold_<i>' users with COLD_PER_CLASS."""
    tracker = Tracker(path)
    tracker.seed(*world.seed_set(per_class=100))
    names = [f"user_{u:04d}" for u in range(RESIDENT_USERS)] + [
        f"cold_{u}" for u in range(COLD_USERS)
    ]
    for name in names:
        per_class = COLD_PER_CLASS if name.startswith("cold") else ENROLLED_PER_CLASS
        bench_store.enrol(tracker, world, name, per_class)
    tracker.close()


def touch_all(path: Path, world: World, bound: int | None) -> None:
    """One observe of every user, then close; prints memory and close() time."""
    e, m = world.performances(world.labels[0], RESIDENT_USERS)
    tracker = Tracker(path, max_resident_users=bound)
    tracker.observe("user_0000", e[0], m[0], timestamp=2e9)  # population and imports loaded
    gc.collect()
    tracemalloc.start()
    marks = []
    for u in range(RESIDENT_USERS):
        if u == RESIDENT_BOUND:
            gc.collect()
            marks.append(tracemalloc.get_traced_memory()[0])
        tracker.observe(f"user_{u:04d}", e[u], m[u], timestamp=2e9 + 1 + u)
    gc.collect()
    marks.append(tracemalloc.get_traced_memory()[0])
    tracemalloc.stop()
    per_user = (marks[1] - marks[0]) / (RESIDENT_USERS - RESIDENT_BOUND)
    start = time.perf_counter()
    tracker.close()
    closing = time.perf_counter() - start
    print(
        f"max_resident_users={bound}: memory per touched-but-idle user beyond the first "
        f"{RESIDENT_BOUND}: {per_user / 1e3:,.1f} kB (target <= 32 kB) "
        f"{'OK' if per_user <= 32e3 else 'MISSED'}; close() after {RESIDENT_USERS} touched: "
        f"{closing * 1e3:.1f} ms (target <= 100 ms) {'OK' if closing <= 0.1 else 'MISSED'}"
    )


def cold_first_observe(path: Path, world: World) -> None:
    """The first observe of a user (not resident) with COLD_PER_CLASS per class."""
    e, m = world.performances(world.labels[1], COLD_USERS)
    tracker = Tracker(path, max_resident_users=1)
    tracker.observe("user_0000", e[0], m[0], timestamp=3e9)
    bench_store.settled()  # the store was just written: its writeback is not a read's cost
    times = []
    for u in range(COLD_USERS):
        start = time.perf_counter()
        tracker.observe(f"cold_{u}", e[u], m[u], timestamp=3e9 + 1 + u)
        times.append(time.perf_counter() - start)
        tracker.observe("user_0000", e[u], m[u], timestamp=3e9 + 10 + u)  # evicts cold_<u>
    tracker.close()
    median = float(np.median(times))
    print(
        f"cold user's first observe at {COLD_PER_CLASS} members per class: "
        f"{' '.join(f'{t * 1e3:.1f}' for t in times)} ms, median {median * 1e3:.1f} ms "
        f"(target <= 5 ms) {'OK' if median <= 5e-3 else 'MISSED'}"
    )


def residents() -> None:
    world = World(dim=128, n_adls=11, seed=21)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "users.db"
        start = time.perf_counter()
        build_store(path, world)
        print(
            f"\nstore of {RESIDENT_USERS:,} users x {ENROLLED_PER_CLASS} labelled per ADL "
            f"(11 ADLs, dim 128) built in {time.perf_counter() - start:.0f} s"
        )
        for bound in (RESIDENT_BOUND, None):
            touch_all(path, world, bound)
        cold_first_observe(path, world)


FLEET_USERS = 100_000


def fleet() -> None:
    world = World(dim=128, n_adls=11, seed=22)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "fleet.db"
        start = time.perf_counter()
        with Tracker(path) as tracker:
            tracker.seed(*world.seed_set(per_class=100))
            batch = 5_000
            for first in range(0, FLEET_USERS, batch):
                e, m = world.performances(world.labels[first // batch % 11], 2 * batch)
                names = [f"u{u:06d}" for u in range(first, first + batch) for _ in range(2)]
                tracker.observe_many(names, e, m, timestamps=1.7e9 + np.arange(2 * batch))
        print(
            f"\nstore of {FLEET_USERS:,} users x 2 observations built in "
            f"{time.perf_counter() - start:.0f} s ({path.stat().st_size / 2**20:,.0f} MiB)"
        )
        e, m = world.performances(world.labels[0], 1000)
        with Tracker(path) as tracker:  # max_resident_users: the default, 1000
            rates = []
            for first in range(0, FLEET_USERS, 1000):
                began = time.perf_counter()
                for u in range(first, first + 1000):
                    tracker.observe(f"u{u:06d}", e[u % 1000], m[u % 1000], timestamp=2e9 + u)
                rates.append(1000 / (time.perf_counter() - began))
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux: kB
        print(
            f"every one of {FLEET_USERS:,} users observed once (max_resident_users=1000): peak "
            f"resident memory of the process {peak / 2**30:.2f} GB (target <= 2 GB) "
            f"{'OK' if peak <= 2 * 2**30 else 'MISSED'}; observe rate over the last 1,000 users "
            f"{rates[-1]:,.0f}/s against {rates[0]:,.0f}/s over the first 1,000 "
            f"(ratio {rates[-1] / rates[0]:.2f})"
        )


if __name__ == "__main__":
    if "--fleet" in sys.argv:
        fleet()
        sys.exit()
    if "--residents-only" not in sys.argv:
        household()
        speed()
    residents()
