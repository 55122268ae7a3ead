"""New activities on real skeletons, without a trained model: FeatureEncoder on CITI.

Run: python examples/open_set_on_real_skeletons.py      (numpy only; about 10 s)

Subjects 1-6 of CITI seed the tracker with every moving activity but two
(wave hand and clap, held out); sit still and stand still are left to the
motion gate (eq. 3: too little motion to be an ADL). Subject 7 enrols one
trial of each known activity, then performs the rest of their clips: known
activities should come out seen with the right ADL, the held-out two
unseen, the still ones non-ADL. One pair and one subject: over 21 held-out
pairs and subjects 7-10, ``benchmarks/bench_citi_openset.py`` measures how
often that holds (docs/decisions.md). Set ADLSTATE_CITI_DIR when the data
is not beside the repository.
"""

from __future__ import annotations

import os
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from adlstate import FeatureEncoder, Tracker, motion_embedding, skeleton

CITI = Path(
    os.environ.get("ADLSTATE_CITI_DIR", Path(__file__).resolve().parents[2] / "shared/data/citi")
)
if not (CITI / "citi_data").is_dir():
    print(f"CITI data not found at {CITI}; set ADLSTATE_CITI_DIR to run this example.")
    sys.exit(0)

NAMES = (
    "walk", "sit down", "sit still", "use a TV remote", "stand up", "stand still",
    "pick up books", "carry books", "put down books", "carry a backpack", "drop a backpack",
    "make a phone call", "drink water", "wave hand", "clap",
)  # fmt: skip
HELD_OUT = ("wave hand", "clap")
STILL = ("sit still", "stand still")

actions = np.load(CITI / "citi_labels" / "action_labels.npy").ravel()[:300] - 1
subjects = np.load(CITI / "citi_labels" / "subject_labels.npy").ravel()[:300]
labels = [NAMES[a] for a in actions]
clips = np.stack(  # the 300 clean clips, whole performances resampled to 16 frames
    [
        skeleton.resample(
            skeleton.from_citi(
                np.load(CITI / "citi_data" / f"citi_data_{i:04d}.npy").reshape(-1, 19, 3)
            ),
            16,
        )
        for i in range(1, 301)
    ]
)
motions = np.stack([motion_embedding(clip) for clip in clips])

seed = np.flatnonzero((subjects <= 6) & ~np.isin(labels, HELD_OUT + STILL))
encoder, seed_embeddings = FeatureEncoder.fit_seed(
    clips[seed], [labels[i] for i in seed], subjects[seed].tolist()
)
tracker = Tracker(":memory:")
tracker.seed(
    [labels[i] for i in seed], seed_embeddings, motions[seed], groups=subjects[seed].tolist()
)
print(f"seeded {len(seed)} clips of subjects 1-6 ({encoder}); held out: {', '.join(HELD_OUT)}")

mine = np.flatnonzero(subjects == 7)
enrolled = {}
for i in mine:
    if labels[i] not in HELD_OUT + STILL:
        enrolled.setdefault(labels[i], i)
for label, i in enrolled.items():
    tracker.observe("subject_7", encoder.encode(clips[i]), motions[i], label=label)
outcomes: Counter[str] = Counter()
for i in mine:
    if i in enrolled.values():
        continue
    made = tracker.observe("subject_7", encoder.encode(clips[i]), motions[i])
    kind = "held out" if labels[i] in HELD_OUT else "still" if labels[i] in STILL else "known"
    right = kind == "known" and made.state.value == "seen" and made.label == labels[i]
    outcomes[f"{kind}: {made.state.value}{' (right ADL)' if right else ''}"] += 1
    nearest = f"(nearest: {made.label})" if made.state.value == "unseen" else made.label or ""
    print(f"  {labels[i]:<18} -> {made.state.value:<8} {nearest}")
print("outcomes:", ", ".join(f"{key} {count}" for key, count in sorted(outcomes.items())))
tracker.close()
