"""New activities against a trained encoder's embedding: the open set of a model that
knows more activities than the seed (issue 13).

Run: python benchmarks/bench_trained_open_set.py [--embeddings FILE]
(needs torch; about 2 minutes on 2 idle cores; seconds from saved embeddings)

A user of the shipped encoder seeds the tracker with its embeddings of
some activities and meets others: the encoder was trained to tell them
all apart, and the seed's classes vary mostly towards one another. Here
``povnet_plus_pose`` is trained with the library's small-data schedule on
every CITI activity of subjects 1-6 (as the shipped weights are on all of
CITI) and seeded with its embeddings of their walk, sit down, stand up,
pick up books and carry books (in-sample, as a user of the shipped
encoder would seed from CITI), naming the subjects (then without).
Subjects 7-10 enrol their first clip of each seeded activity, then
perform every other clip: the second clip of each seeded activity should
come out seen with the right ADL, the 64 clips of the other eight moving
activities unseen (the target of issue 14's outside check: at least 50%),
sit still and stand still non-ADL. Printed: each kind of clip by the
state it came out in, at alpha 0.05 (both alphas).

Training is not bit-for-bit the same on every machine, so two rules are
compared on one model: ``--embeddings FILE`` saves the trained model's
embeddings (and the clips' labels, subjects and motions) to FILE, an
``.npz``, where it does not exist, and decides on FILE's where it does,
without training (a rule changed since then is measured on the same
embeddings).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

import adlstate_models as am
from adlstate import Tracker, motion_embedding

CITI = Path(__file__).resolve().parents[2] / "shared" / "data" / "citi"
SEEDED = ("walk", "sit down", "stand up", "pick up books", "carry books")
STILL = ("sit still", "stand still")


def embed_clips(data: am.SkeletonSet) -> dict[str, np.ndarray]:
    """Train the model on subjects 1-6 and embed the seed's clips and the users':
    embeddings (n, 128), motions (n, 19), labels and subjects (n,) of each."""
    names = data.label_names
    seeded = [names.index(name) for name in SEEDED]
    train, test = am.cross_subject_split(data, range(1, 7))
    start = time.perf_counter()
    torch.manual_seed(0)
    model = am.create_model("povnet_plus_pose", classes=len(names))
    am.train(model, am.skeleton_inputs(train), train.labels, schedule="small_data", progress=False)
    encoder = am.POVNetEncoder(model)
    print(
        f"povnet_plus_pose trained on subjects 1-6, every activity, "
        f"in {time.perf_counter() - start:.0f} s"
    )
    seed = train.subset(np.isin(train.labels, seeded))
    return {
        "seed_embeddings": np.stack([encoder.encode(window) for window in seed.joints]),
        "seed_motions": np.stack([motion_embedding(window) for window in seed.joints]),
        "seed_labels": seed.labels,
        "seed_subjects": seed.subjects,
        "embeddings": np.stack([encoder.encode(window) for window in test.joints]),
        "motions": np.stack([motion_embedding(window) for window in test.joints]),
        "labels": test.labels,
        "subjects": test.subjects,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--embeddings",
        type=Path,
        help="an .npz of the trained model's embeddings: written if missing, else read",
    )
    options = parser.parse_args()
    if not (CITI / "citi_data").is_dir():
        sys.exit(f"no CITI data at {CITI}")
    torch.set_num_threads(2)
    data = am.load_citi(CITI)
    names = data.label_names
    seeded = [names.index(name) for name in SEEDED]
    still = [names.index(name) for name in STILL]
    if options.embeddings is not None and options.embeddings.is_file():
        with np.load(options.embeddings, allow_pickle=False) as stored:
            clips = {key: stored[key] for key in stored.files}
        print(f"the trained model's embeddings read from {options.embeddings}")
    else:
        clips = embed_clips(data)
        if options.embeddings is not None:
            # mypy matches the ** against savez's allow_pickle: bool
            np.savez(options.embeddings, **clips)  # type: ignore[arg-type]
            print(f"its embeddings saved to {options.embeddings}")
    embeddings, motions = clips["embeddings"], clips["motions"]
    labels, subjects = clips["labels"], clips["subjects"]
    for named in (True, False):
        tracker = Tracker(":memory:", alpha_unseen=0.05, alpha_atypical=0.05)
        tracker.seed(
            [names[i] for i in clips["seed_labels"]],
            clips["seed_embeddings"],
            clips["seed_motions"],
            groups=clips["seed_subjects"].tolist() if named else None,
        )
        outcomes: dict[str, Counter[str]] = {
            "known": Counter(),
            "new": Counter(),
            "still": Counter(),
        }
        for subject in np.unique(subjects):
            rows = np.flatnonzero(subjects == subject)
            first: dict[int, int] = {}
            for i in rows:
                if labels[i] in seeded:
                    first.setdefault(int(labels[i]), int(i))
            enrol = sorted(first.values())
            user = f"subject_{subject}"
            tracker.observe_many(
                user,
                embeddings[enrol],
                motions[enrol],
                labels=[names[labels[i]] for i in enrol],
            )
            rest = [int(i) for i in rows if i not in enrol]
            for row, made in zip(
                rest, tracker.observe_many(user, embeddings[rest], motions[rest]), strict=True
            ):
                label = int(labels[row])
                if label in seeded and made.label is not None:
                    right = "right ADL" if made.label == names[label] else "wrong ADL"
                    outcomes["known"][f"{made.state.value} ({right})"] += 1
                elif label in seeded:
                    outcomes["known"][made.state.value] += 1
                else:
                    outcomes["still" if label in still else "new"][made.state.value] += 1
        tracker.close()
        print(f"\nseed {'naming' if named else 'not naming'} its subjects, alpha 0.05:")
        for kind, counts in outcomes.items():
            total = sum(counts.values())
            shares = ", ".join(
                f"{state} {count} ({count / total:.1%})" for state, count in sorted(counts.items())
            )
            print(f"  {kind:5s} clips ({total}): {shares}")


if __name__ == "__main__":
    main()
