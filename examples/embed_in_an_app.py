"""Embedding adlstate in an app: observe, and react to atypical and unseen ADLs.

Run: python examples/embed_in_an_app.py
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from adlstate import Tracker
from adlstate.simulate import World

world = World(dim=32, n_adls=6, seed=4)
with tempfile.TemporaryDirectory() as folder:
    tracker = Tracker(Path(folder) / "home.db", alpha_unseen=0.01, alpha_atypical=0.02)
    tracker.seed(*world.seed_set(per_class=150))
    style = world.style(offset=0.8, spread=0.6)
    for label in world.labels:  # five enrolment trials per ADL, labelled by a caregiver
        e, m = world.performances(label, 5, style)
        tracker.observe_many("nora", e, m, labels=[label] * 5)

    def react(made) -> str:
        if made.state == "atypical":
            return f"gently check in: {made.label} looked unusual today"
        if made.state == "unseen":
            return "something new: ask what she is doing, maybe name it later"
        if made.state == "seen":
            return f"offer the usual help with {made.label}"
        return "nothing to do"

    stream = [
        world.performances("adl_02", 1, style),
        world.performances("adl_02", 1, style, displacement=1.5),
        world.novel(1, style),
        world.stillness(1),
    ]
    for embedding, motion in stream:
        made = tracker.observe("nora", embedding[0], motion[0])
        print(f"{made.state.value:<9} -> {react(made)}")
    tracker.close()
