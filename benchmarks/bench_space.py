"""Speed of EmbeddingSpace against a bare numpy nearest centroid (issue 2).

Run: python benchmarks/bench_space.py

Every figure is a ratio against a plain numpy baseline measured in the same
run on the same data, d = 128:

* baseline nearest centroid: cached centroid norms, one GEMV (or GEMM for a
  batch), argmin; nothing else (no validation, no exactness recheck, no S);
* memory-read floor: one GEMV over a class's (n, 128) float64 members.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import per_call

from adlstate import EmbeddingSpace
from adlstate.space import FAISS_MIN_BATCH, FAISS_MIN_CLASSES

DIM = 128
rng = np.random.default_rng(0)


def filled_space(n_classes: int, per_class: int, search: str = "auto") -> EmbeddingSpace:
    centres = rng.normal(size=(n_classes, DIM)) * 4
    labels = [f"adl_{k}" for k in range(n_classes) for _ in range(per_class)]
    embeddings = np.repeat(centres, per_class, axis=0) + rng.normal(size=(len(labels), DIM))
    space = EmbeddingSpace(DIM, search=search)
    space.add_many(labels, embeddings)
    for label in space.labels:  # warm the lazy statistics, as a running tracker has them
        space.mean_distance(label)
    return space


def baseline_one(space: EmbeddingSpace):
    centroids = np.array([space.centroid(label) for label in space.labels])
    norms = np.einsum("ij,ij->i", centroids, centroids)

    def nearest(query):
        return int(np.argmin(norms - 2.0 * (centroids @ query)))

    return centroids, norms, nearest


def report(name: str, ours: float, base: float, target: str, ok: bool) -> None:
    print(
        f"{name:<58} ours {ours * 1e6:10.1f} us  baseline {base * 1e6:10.1f} us  "
        f"ratio {ours / base:5.2f}  target {target:<8} {'OK' if ok else 'MISSED'}"
    )


def main() -> None:
    print(f"d = {DIM}; times are per call, best of 5 runs")
    # 1. one score, 11 classes
    space = filled_space(11, 200)
    _, _, nearest = baseline_one(space)
    query = rng.normal(size=DIM) * 4
    ours, base = per_call(lambda: space.score(query)), per_call(lambda: nearest(query))
    report("score, 11 classes", ours, base, "<= 2.5x", ours / base <= 2.5)

    # 2. score_many of 100,000, 11 classes (throughput ratio)
    centroids, norms, _ = baseline_one(space)
    batch = rng.normal(size=(100_000, DIM)) * 4

    def baseline_many():
        return np.argmin(norms - 2.0 * (batch @ centroids.T), axis=1)

    ours = per_call(lambda: space.score_many(batch), min_time=1.0, repeats=3)
    base = per_call(baseline_many, min_time=1.0, repeats=3)
    print(
        f"{'score_many 100,000 x 11 classes':<58} ours {100_000 / ours:10.0f} /s  baseline "
        f"{100_000 / base:10.0f} /s  throughput ratio {base / ours:5.2f}  target >= 0.5 "
        f"{'OK' if base / ours >= 0.5 else 'MISSED'}"
    )

    # 3. one score, 10,000 classes, and the numpy/faiss switch point
    print(
        f"\nswitch point: 'auto' uses faiss for batches of >= {FAISS_MIN_BATCH} rows from "
        f"{FAISS_MIN_CLASSES} classes on, numpy for single scores"
    )
    queries = rng.normal(size=(2000, DIM)) * 4
    for n_classes in (64, 256, 1024, 4096, 10_000):
        single, batch = {}, {}
        for search in ("numpy", "faiss"):
            big = filled_space(n_classes, 2, search)
            single[search] = per_call(lambda big=big: big.score(query), min_time=0.2, repeats=3)
            batch[search] = per_call(
                lambda big=big: big.score_many(queries), min_time=0.2, repeats=3
            )
        _, _, nearest = baseline_one(big)
        base = per_call(lambda nearest=nearest: nearest(query), min_time=0.2, repeats=3)
        print(
            f"  {n_classes:6d} classes: one score numpy {single['numpy'] * 1e6:7.1f} us, faiss "
            f"{single['faiss'] * 1e6:7.1f} us (bare {base * 1e6:7.1f} us); score_many 2,000: "
            f"numpy {batch['numpy'] * 1e3:6.1f} ms, faiss {batch['faiss'] * 1e3:6.1f} ms"
        )
    big = filled_space(10_000, 2)
    _, _, nearest = baseline_one(big)
    ours, base = per_call(lambda: big.score(query)), per_call(lambda: nearest(query))
    report("score, 10,000 classes (search='auto')", ours, base, "<= 1.5x", ours / base <= 1.5)

    # 4. add one embedding, then score against its class, 100,000 members
    members = rng.normal(size=(100_000, DIM))
    space = EmbeddingSpace(DIM)
    space.add_many(["wash"] * 100_000, members)
    space.add_many(["other"] * 10, rng.normal(size=(10, DIM)) + 50)
    space.mean_distance("wash")
    reading = members.copy()
    vector = rng.normal(size=DIM)
    fresh = rng.normal(size=(64, DIM)) * 0.5

    state = {"i": 0}

    def add_then_score():
        row = fresh[state["i"] % 64]
        state["i"] += 1
        space.add("wash", row)
        return space.score(row)

    ours = per_call(add_then_score, min_time=0.5)
    base = per_call(lambda: reading @ vector, min_time=0.5)
    report(
        "add + score, class of 100,000 (vs one read of it)", ours, base, "<= 2x", ours / base <= 2.0
    )


if __name__ == "__main__":
    main()
