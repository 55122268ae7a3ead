"""Corrupted frames in real Kinect recordings: CITI's outlier set (issue 13e).

Run: python benchmarks/bench_citi_outliers.py   (about 20 s on 2 cores)

CITI's clips 301-482 are the source's "actions with outlier frames": real
recordings of an unknown actor with tracking glitches at arbitrary places,
often in long runs. ``adlstate.features.FeatureEncoder`` is fitted on the
clean clips of subjects 1-6 (or all 10), each test clip is named by the
nearest activity centre of the fitted clips' embeddings, and the share
named right is printed on the clean subjects 7-10 and on the outlier set,
for the raw clips and for the clips through ``adlstate.skeleton.repair``
(fitted and tested clips alike), beside how many frames
``outlier_frames`` flags in each set (the baseline, in the same run).
The clips keep the source's 100 frames.

The outlier set's glitches are of the source's making; ``glitched`` makes
known ones (``GLITCHES``: spikes, a limb collapsed onto its root joint, the
left and right arms swapped, each run at a random place) in the clean
subjects 7-10's clips, to measure how much of what they cost the repair
wins back, on glitches whose truth is known (printed as the last rows).

Measured (2 cores): 1.09% of the clean frames flagged, 3.60% of the
outlier set's; nearest-centre accuracy, raw -> repaired: clean 1-6 ->
clean 7-10 0.9500 -> 0.9417, clean 1-6 -> outlier set 0.7802 -> 0.7692,
clean 1-10 -> outlier set 0.7857 -> 0.8132; glitches made in 7-10 (21% of
their frames flagged) 0.6583 -> 0.9417. The repair wins back what glitches
it can see cost, but not the outlier set's gap: its glitches are mostly
long runs of wrong poses with the bones' right lengths (the source fixes
the limbs' lengths), which no test of a window against itself separates
from real motion.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from adlstate import EmbeddingSpace, skeleton
from adlstate.features import FeatureEncoder

CITI = Path(__file__).resolve().parents[2] / "shared" / "data" / "citi"

J = skeleton.joint_index
_ARMS = [(J(f"left_{part}"), J(f"right_{part}")) for part in ("shoulder", "elbow", "wrist", "hand")]
_LIMBS = [
    [J(f"{side}_{part}") for part in parts]
    for side in ("left", "right")
    for parts in (("shoulder", "elbow", "wrist", "hand"), ("hip", "knee", "ankle"))
]
#: The kinds of glitch ``glitched`` makes, one run of each per clip.
GLITCHES = ("spike", "collapse", "swap")


def glitched(window: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A copy of ``window`` (T, 19, 3) with one run of each of ``GLITCHES``:

    * ``spike``: 1-2 frames in which one joint is 1-2 body units off, in a
      random direction;
    * ``collapse``: 5-15 frames in which a limb's joints (an arm from the
      elbow, a leg from the knee) sit on its root (shoulder, hip), as when a
      tracker loses the limb;
    * ``swap``: 5-15 frames with the left and right arms' joints exchanged.
    """
    out = window.copy()
    frames = out.shape[0]
    unit = skeleton.body_unit(window)
    start, length = rng.integers(0, frames - 2), rng.integers(1, 3)
    direction = rng.normal(size=3)
    joint = rng.integers(0, skeleton.N_JOINTS)
    out[start : start + length, joint] += (
        rng.uniform(1.0, 2.0) * unit * direction / np.linalg.norm(direction)
    )
    limb = _LIMBS[rng.integers(0, len(_LIMBS))]
    start, length = rng.integers(0, frames - 15), rng.integers(5, 16)
    out[start : start + length, limb[1:]] = out[start : start + length, limb[:1]]
    start, length = rng.integers(0, frames - 15), rng.integers(5, 16)
    for left, right in _ARMS:
        run = slice(start, start + length)
        out[run, left], out[run, right] = window[run, right].copy(), window[run, left].copy()
    return out


def load(root: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All 482 clips converted (482, 100, 19, 3), their actions and subjects (482,)."""
    labels = root / "citi_labels"
    actions = np.load(labels / "action_labels.npy").ravel().astype(int)
    subjects = np.load(labels / "subject_labels.npy").ravel().astype(int)
    clips = np.stack(
        [
            skeleton.convert(
                np.load(root / "citi_data" / f"citi_data_{i:04d}.npy").reshape(100, 19, 3),
                layout="citi",
            )
            for i in range(1, actions.shape[0] + 1)
        ]
    )
    return clips, actions, subjects


def nearest_centre_accuracy(
    clips: np.ndarray, actions: np.ndarray, train: np.ndarray, test: np.ndarray
) -> float:
    """The share of ``test`` clips whose embedding is nearest their activity's
    centre (the mean embedding of its ``train`` clips: an EmbeddingSpace's nearest
    class, eq. 7), the encoder fitted on ``train``."""
    encoder = FeatureEncoder.fit(clips[train], actions[train])
    space = EmbeddingSpace(encoder.embedding_dim)
    space.add_many([str(a) for a in actions[train]], encoder.encode_many(clips[train]))
    named = space.score_many(encoder.encode_many(clips[test])).labels
    return float(np.mean(named == actions[test].astype(str)))


def main() -> None:
    if not CITI.is_dir():
        sys.exit(f"no CITI data at {CITI}")
    start = time.perf_counter()
    clips, actions, subjects = load(CITI)
    clean = np.arange(300)
    outliers = np.arange(300, clips.shape[0])
    seed, users = clean[subjects[clean] <= 6], clean[subjects[clean] > 6]
    flags = skeleton.outlier_frames(clips)
    print(
        f"frames flagged by outlier_frames: clean {flags[clean].mean():.4f}, "
        f"outlier set {flags[outliers].mean():.4f}; clips with any: clean "
        f"{flags[clean].any(axis=1).mean():.3f}, "
        f"outlier set {flags[outliers].any(axis=1).mean():.3f}"
    )
    repaired = skeleton.repair(clips)
    print("nearest-centre accuracy        raw      repaired")
    for what, train, test in (
        ("clean 1-6 -> clean 7-10", seed, users),
        ("clean 1-6 -> outlier set", seed, outliers),
        ("clean 1-10 -> outlier set", clean, outliers),
    ):
        raw = nearest_centre_accuracy(clips, actions, train, test)
        fixed = nearest_centre_accuracy(repaired, actions, train, test)
        print(f"  {what:<27} {raw:.4f}   {fixed:.4f}   ({len(test)} clips)")
    rng = np.random.default_rng(13)
    broken = clips.copy()
    broken[users] = np.stack([glitched(clips[i], rng) for i in users])
    print(
        f"clean 7-10 with glitches made (GLITCHES, one run of each a clip): frames "
        f"flagged {skeleton.outlier_frames(broken[users]).mean():.4f}"
    )
    for what, fitted, tested in (
        ("raw", clips, broken),
        ("repaired", repaired, skeleton.repair(broken)),
    ):
        data = fitted.copy()
        data[users] = tested[users]
        accuracy = nearest_centre_accuracy(data, actions, seed, users)
        print(f"  clean 1-6 -> glitched 7-10, {what:<9} {accuracy:.4f}   ({len(users)} clips)")
    print(f"{time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
