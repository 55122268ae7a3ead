"""The tracker in a simulated household, and its speed (issue 3).

Run: python benchmarks/bench_tracker.py   (about a minute)

Part 1 follows the paper's HRI protocol: a population seed of 11 ADLs;
users with a personal style (an offset from the population and a tighter
spread); each user's first 5 trials per ADL, labelled, build their space;
then streams of seen ADLs, unseen ADLs of two kinds (features unlike any
known class, and blends of two known classes, like "setting the table"),
atypical performances, and non-ADL motion. Success rates are printed beside
the paper's Table 4, and false-alarm rates beside alpha.

Part 2 times observe against one EmbeddingSpace.score plus one add, and
observe_many against score_many, measured in the same run.
"""

from __future__ import annotations

import sys
import tempfile
import time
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


if __name__ == "__main__":
    household()
    speed()
