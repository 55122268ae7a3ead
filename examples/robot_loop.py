"""A robot's loop: camera frames -> sampler -> POVNet+ encoder -> tracker.

Run: python examples/robot_loop.py      (needs torch; requires: torch)

The stream is synthetic (a moving person drawn as noise, a skeleton that
waves or stays still) and the encoder untrained, so the decisions are only
as good as that; swap in a trained checkpoint with adlstate_models.load_model.
"""

from __future__ import annotations

import numpy as np

import adlstate_models as am
from adlstate import Tracker, motion_embedding

rng = np.random.default_rng(0)
encoder = am.POVNetEncoder(am.create_model("povnet_plus_tiny"))
sampler = am.MultimodalSampler(video_size=64, image_size=96, hop=8)
body = rng.normal(size=(19, 3)) * 0.3
body[4] = 0.0
body[13], body[16], body[2] = [-0.15, 0, 0], [0.15, 0, 0], [0, 0, 0.5]


def frame(t: int, waving: bool) -> tuple[np.ndarray, np.ndarray]:
    joints = body.copy()
    if waving:
        joints[12] += [0.0, 0.0, 0.3 * np.sin(t / 5)]  # the right hand goes up and down
    joints += rng.normal(scale=0.003, size=joints.shape)
    rgb = rng.integers(0, 255, size=(120, 160, 3), dtype=np.uint8)
    return rgb, joints


# Seed the population from windows of known activities, as training data would.
seed_windows, seed_labels = [], []
for activity, waving in (("wave", True), ("idle arm", False)):
    for start in range(0, 6 * 16 * 12, 6 * 16):
        for t in range(start, start + 6 * 16):
            window = sampler.push(*frame(t, waving))
            if window is not None:
                seed_windows.append(window)
                seed_labels.append(activity)
embeddings = np.stack([encoder.encode_window(w) for w in seed_windows])
motions = np.stack([motion_embedding(w.joints) for w in seed_windows])
tracker = Tracker(":memory:")
tracker.seed(seed_labels, embeddings, motions)
print(f"seeded {len(seed_labels)} windows; gate {tracker.gate}")

for t in range(6 * 16 * 4):
    window = sampler.push(*frame(10_000 + t, waving=t < 6 * 16 * 2))
    if window is None:
        continue
    made = tracker.observe(
        "resident", encoder.encode_window(window), motion_embedding(window.joints)
    )
    label = made.label or "-"
    print(f"frame {window.frame:>6}: {made.state.value:<9} {label:<9} {made.explain()[:70]}")
