"""Users who vary more or less than the seed's people, by trials enrolled (issue 13).

Run: python benchmarks/bench_user_spread.py [worlds] [--ungrouped]
(default 24 worlds; 2 processes, about 4 minutes)

Each world draws (not with ``simulate.World``; class shapes from
``simulate.covariance_root``) a dimension of 32, 64 or 128, 6-13 ADLs of
one family (isotropic, anisotropic, low-rank) and a seed of six people,
each with an offset of their own (0.5-1.5 typical distances, in a random
direction) and a spread of their own (0.6-1.0), ten trials of every ADL
each, named to the tracker (``groups``; ``--ungrouped``: not named). Users
are more such people, of spread 0.4, 0.7, 1.0 or 1.3: the last looser than
every seed subject, the first tighter. Each enrols 1, 2 or 3 labelled
trials per ADL; then, decided against that enrolment (``predict``):
typical trials, trials pushed 3 of the user's spreads along a direction
drawn from the class's covariance, and new ADLs 3 typical distances from
the user's centre. A stream follows: one labelled trial per ADL, then ten
typical trials per ADL observed in turn (joining the user's class when
seen).

Printed, for ``personal_min`` 2 (from the second performance the user's
class, and its spread, is their own) and 5 (the default: the population's
spread stands in up to four), at alpha 0.05:
typical trials flagged (unseen or atypical; of them, atypical by the
motion gate's M_max, which the guarantee adds to alpha), pushes flagged at all and
atypical with the right ADL, new ADLs unseen, and the stream's typical
trials flagged over its five pairs of rounds.
"""

from __future__ import annotations

import multiprocessing
import sys
import time
from collections import defaultdict

import numpy as np

from adlstate import Tracker
from adlstate.simulate import SHAPES, covariance_root

SPREADS = (0.4, 0.7, 1.0, 1.3)
ENROLS = (1, 2, 3)
PERSONAL_MINS = (2, 5)
TYPICAL = 8
ROUNDS = 10
GROUPED = True


def run_world(index: int) -> dict:
    rng = np.random.default_rng(index)
    family = SHAPES[index % 3]
    dim = int(rng.choice([32, 64, 128]))
    k = int(rng.integers(6, 14))
    roots = [covariance_root(rng, family, dim) for _ in range(k)]
    directions = rng.normal(size=(k, dim))
    centres = directions / np.linalg.norm(directions, axis=1, keepdims=True) * 6 * np.sqrt(dim)
    labels = [f"adl_{j:02d}" for j in range(k)]

    def draw(source, j: int, spread: float, n: int) -> np.ndarray:
        return source.normal(size=(n, dim)) @ roots[j].T * spread

    def motions(n: int) -> np.ndarray:
        return np.exp(rng.normal(np.log(0.4), 0.2, size=(n, 19)))

    def offset() -> np.ndarray:
        direction = rng.normal(size=dim)
        return direction / np.linalg.norm(direction) * rng.uniform(0.5, 1.5) * np.sqrt(dim)

    seed_labels, seed_rows, groups = [], [], []
    for subject in range(6):
        own, spread = offset(), float(rng.uniform(0.6, 1.0))
        for j in range(k):
            seed_rows.append(centres[j] + own + draw(rng, j, spread, 10))
            seed_labels += [labels[j]] * 10
            groups += [subject] * 10
    seed_embeddings = np.concatenate(seed_rows)
    table: dict = defaultdict(list)
    for personal_min in PERSONAL_MINS:
        tracker = Tracker(":memory:", personal_min=personal_min)
        tracker.seed(
            seed_labels,
            seed_embeddings,
            motions(len(seed_labels)),
            groups=groups if GROUPED else None,
        )
        for spread in SPREADS:
            key = (family, personal_min, spread)
            for enrol in ENROLS:
                sub = np.random.default_rng([index, int(spread * 10), enrol])
                user, own = f"u{spread}_{enrol}", offset()
                for j in range(k):
                    e = centres[j] + own + draw(sub, j, spread, enrol)
                    tracker.observe_many(user, e, motions(enrol), labels=[labels[j]] * enrol)
                for j in range(k):
                    for row in centres[j] + own + draw(sub, j, spread, TYPICAL):
                        made = tracker.predict(user, row, motions(1)[0])
                        table["typical", *key, enrol].append(made.state.value != "seen")
                        # atypical within t_atypical: the motion gate's call (M >= M_max)
                        table["gate", *key, enrol].append(
                            made.state.value == "atypical" and made.score <= made.t_atypical
                        )
                    g = draw(sub, j, 1.0, 1)[0]
                    push = g / np.linalg.norm(g) * 3 * np.sqrt(dim) * spread
                    e = centres[j] + own + draw(sub, j, spread, 1)[0] + push
                    made = tracker.predict(user, e, motions(1)[0])
                    table["pushed", *key, enrol].append(made.state.value != "seen")
                    table["atypical", *key, enrol].append(
                        made.state.value == "atypical" and made.label == labels[j]
                    )
                    u = sub.normal(size=dim)
                    u *= 3 * np.sqrt(dim) / np.linalg.norm(u)
                    other = int(sub.integers(k))
                    e = centres[j] + own + u + draw(sub, other, spread, 1)[0]
                    made = tracker.predict(user, e, motions(1)[0])
                    table["new", *key, enrol].append(made.state.value == "unseen")
            sub = np.random.default_rng([index, int(spread * 10), 99])
            user, own = f"s{spread}", offset()
            for j in range(k):
                e = centres[j] + own + draw(sub, j, spread, 1)[0]
                tracker.observe(user, e, motions(1)[0], label=labels[j])
            for step in range(ROUNDS):
                for j in range(k):
                    e = centres[j] + own + draw(sub, j, spread, 1)[0]
                    made = tracker.observe(user, e, motions(1)[0])
                    table["stream", *key, step // 2].append(made.state.value != "seen")
        tracker.close()
    return table


def percent(values) -> str:
    return f"{100 * np.mean(values):5.1f}" if values else "    -"


def main() -> None:
    global GROUPED
    arguments = sys.argv[1:]
    if "--ungrouped" in arguments:
        GROUPED = False
        arguments.remove("--ungrouped")
    worlds = int(arguments[0]) if arguments else 24
    table: dict = defaultdict(list)
    start = time.perf_counter()
    # each process reads GROUPED from its own copy of the module: fork keeps it
    with multiprocessing.get_context("fork").Pool(2) as pool:
        for part in pool.imap_unordered(run_world, range(worlds)):
            for key, values in part.items():
                table[key].extend(values)
    print(
        f"{worlds} worlds in {time.perf_counter() - start:.0f} s; seed subjects "
        f"{'named' if GROUPED else 'not named'}; alpha 0.05; user spreads {SPREADS} "
        f"(the seed's people: 0.6-1.0); each cell: {', '.join(map(str, ENROLS))} enrolled"
    )
    rows = (
        ("typical", "typical flagged"),
        ("gate", "of them by M_max"),
        ("pushed", "3-spread push flagged"),
        ("atypical", "push atypical, right ADL"),
        ("new", "new ADL at 3 unseen"),
    )
    for family in SHAPES:
        print(f"\n== {family} ==")
        for personal_min in PERSONAL_MINS:
            for kind, name in rows:
                cells = [
                    " ".join(percent(table[kind, family, personal_min, s, n]) for n in ENROLS)
                    for s in SPREADS
                ]
                print(f"personal_min {personal_min} {name:25s}| " + " | ".join(cells))
            cells = [
                " ".join(
                    percent(table["stream", family, personal_min, s, b]) for b in range(ROUNDS // 2)
                )
                for s in SPREADS
            ]
            name = "stream, typical flagged"
            print(f"personal_min {personal_min} {name:25s}| " + " | ".join(cells))


if __name__ == "__main__":
    main()
