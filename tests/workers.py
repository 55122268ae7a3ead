"""Worker processes for the crash and concurrency tests (run as scripts).

python workers.py observe URL SEED_WORLD COUNT [USERS...]   print each acknowledged id
python workers.py read URL SECONDS                          read histories in a loop
"""

from __future__ import annotations

import sys
import time

import numpy as np

from adlstate import Tracker
from adlstate.simulate import World


def observe(url: str, world_seed: int, count: int, names: list[str]) -> None:
    tracker = Tracker(url)
    world = World(dim=16, n_adls=4, seed=world_seed)
    rng = np.random.default_rng(world_seed)
    for i in range(count):
        label = world.labels[i % len(world.labels)]
        embedding, motion = world.performances(label, 1)
        name = names[int(rng.integers(len(names)))]
        given = label if rng.random() < 0.2 else None
        made = tracker.observe(name, embedding[0], motion[0], timestamp=float(i), label=given)
        print(made.id, flush=True)


def read(url: str, seconds: float) -> None:
    tracker = Tracker(url)
    stop = time.monotonic() + seconds
    reads = 0
    while time.monotonic() < stop:
        for name in tracker.users:
            tracker.history(name)
            reads += 1
    print(reads, flush=True)


if __name__ == "__main__":
    if sys.argv[1] == "observe":
        observe(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), sys.argv[5:])
    else:
        read(sys.argv[2], float(sys.argv[3]))
