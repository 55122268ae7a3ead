"""Score a performance against a small embedding space, as the paper's eq. 5-8 do.

Run: python examples/score_a_performance.py
"""

from __future__ import annotations

import numpy as np

from adlstate import EmbeddingSpace, MotionGate, RatioScore, mean_motion, motion_embedding

rng = np.random.default_rng(7)

# Three known ADLs, 40 training embeddings each, 128-d.
centres = {name: rng.normal(size=128) * 3 for name in ("wash hands", "drink", "put on jacket")}
space = EmbeddingSpace(128)
for name, centre in centres.items():
    space.add_many([name] * 40, centre + rng.normal(size=(40, 128)))

# A window of 16 frames of 19 joints: the gate decides whether it is an ADL at all.
window = np.cumsum(rng.normal(scale=0.02, size=(16, 19, 3)), axis=0)
motion = motion_embedding(window)
gate = MotionGate.fit(np.exp(rng.normal(np.log(0.2), 0.3, size=(200, 1))) * np.ones((1, 19)))
print(f"mean motion {mean_motion(motion):.3f} m; ADL: {gate.is_adl(motion)} ({gate})")

typical = centres["drink"] + rng.normal(size=128)
unusual = centres["drink"] + 3 * rng.normal(size=128)
for name, embedding in (("typical drink", typical), ("unusual drink", unusual)):
    score = space.score(embedding)
    ratio = RatioScore().score_one(embedding, score.d_min, space.statistics(score.label))
    print(
        f"{name:>14}: nearest {score.label!r}, D_min {score.d_min:.2f}, D_k {score.d_k:.2f}, "
        f"var_k {score.var_k:.1f}, S {score.s:.5f}, D_min/D_k {ratio:.2f}"
    )
