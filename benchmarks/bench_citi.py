"""The pose-only POVNet+ on the real CITI skeletons, cross-subject (issue 6).

Run: python benchmarks/bench_citi.py   (a few minutes on 2 cores)

Subjects 1-6 train, 7-10 test, over the 15 CITI activities; the test split
is only ever evaluated, never used to choose anything. Printed beside:

* the baseline to beat: nearest centroid on hand-made features (per-joint
  path length, and the mean and spread of the normalised pose), measured
  in the same run on the same split;
* the paper's within-domain F1 on ETRI (0.865), on different data.

Training runs twice: with the paper's Table 1 settings (lr 2e-4, batch
128, 20 epochs, 70/30 validation split), which are sized for 11,892
samples, not 180; and with a schedule for a data set this small (lr 1e-3,
batch 32, 300 epochs, random rotations about the vertical and rescaling),
keeping the epoch with the best validation F1. Then, with two activities
held out of training as unseen, the tracker's seen and unseen rates.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np
import torch

import adlstate_models as am
from adlstate import Tracker, motion_embedding

CITI = Path(__file__).resolve().parents[2] / "shared" / "data" / "citi"
HELD_OUT = (13, 14)  # wave hand, clap (0-based labels)


def features(data: am.SkeletonSet) -> np.ndarray:
    normalised = am.normalize_skeleton(data.joints)
    path = np.stack([motion_embedding(w) for w in data.joints])
    return np.concatenate(
        [
            path,
            normalised.mean(axis=1).reshape(len(data), -1),
            normalised.std(axis=1).reshape(len(data), -1),
        ],
        axis=1,
    )


def nearest_centroid(train: am.SkeletonSet, test: am.SkeletonSet) -> np.ndarray:
    x_train, x_test = features(train), features(test)
    mean, std = x_train.mean(axis=0), x_train.std(axis=0) + 1e-9
    x_train, x_test = (x_train - mean) / std, (x_test - mean) / std
    classes = np.unique(train.labels)
    centroids = np.stack([x_train[train.labels == c].mean(axis=0) for c in classes])
    distances = ((x_test[:, None, :] - centroids[None]) ** 2).sum(axis=2)
    return classes[np.argmin(distances, axis=1)]


def augment(joints: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    angle = (torch.rand(joints.shape[0], generator=generator) - 0.5) * 0.6
    cos, sin = torch.cos(angle), torch.sin(angle)
    rotation = torch.zeros(joints.shape[0], 3, 3)
    rotation[:, 0, 0], rotation[:, 0, 1], rotation[:, 1, 0], rotation[:, 1, 1] = cos, -sin, sin, cos
    rotation[:, 2, 2] = 1
    scale = 1 + (torch.rand(joints.shape[0], 1, 1, 1, generator=generator) - 0.5) * 0.2
    return torch.einsum("bij,btkj->btki", rotation, joints) * scale


def small_data_training(train: am.SkeletonSet, classes: int, seed: int = 0):
    torch.manual_seed(seed)
    model = am.create_model("povnet_plus_pose", classes=classes)
    inputs = am.skeleton_inputs(train)
    labels = torch.as_tensor(train.labels)
    rng = np.random.default_rng(seed)
    rows = {c: rng.permutation(np.flatnonzero(train.labels == c)) for c in np.unique(train.labels)}
    validation = np.concatenate([r[: round(len(r) * 0.3)] for r in rows.values()])
    fit = np.setdiff1d(np.arange(len(train)), validation)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, weight_decay=1e-4)
    generator = torch.Generator().manual_seed(seed)
    best = (-1.0, None)
    for _ in range(300):
        model.train()
        order = rng.permutation(fit)
        for start in range(0, len(fit), 32):
            batch = torch.as_tensor(order[start : start + 32])
            joints = augment(inputs["joints"][batch], generator)
            loss = torch.nn.functional.cross_entropy(model({"joints": joints}), labels[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        predicted = am.predict(model, {"joints": inputs["joints"][validation]})
        f1 = am.macro_scores(train.labels[validation], predicted)["f1"]
        if f1 > best[0]:
            best = (f1, copy.deepcopy(model.state_dict()))
    model.load_state_dict(best[1])
    return model.eval(), best[0]


def main() -> None:
    if not CITI.is_dir():
        sys.exit(f"no CITI data at {CITI}")
    torch.set_num_threads(2)
    data = am.load_citi(CITI)
    train, test = am.cross_subject_split(data, range(1, 7))
    print(
        f"CITI: {len(train)} training clips (subjects 1-6), {len(test)} test clips (7-10), "
        f"{len(data.label_names)} activities"
    )
    baseline = am.macro_scores(test.labels, nearest_centroid(train, test))["f1"]
    print(f"nearest centroid on hand-made features: macro F1 {baseline:.3f}")

    table1 = am.create_model("povnet_plus_pose", classes=15)
    torch.manual_seed(0)
    am.train(table1, am.skeleton_inputs(train), train.labels, progress=False)
    scores = am.macro_scores(test.labels, am.predict(table1, am.skeleton_inputs(test)))
    print(
        f"pose-only POVNet+, Table 1 settings: macro P {scores['precision']:.3f} "
        f"R {scores['recall']:.3f} F1 {scores['f1']:.3f}"
    )
    model, validation_f1 = small_data_training(train, 15)
    scores = am.macro_scores(test.labels, am.predict(model, am.skeleton_inputs(test)))
    print(
        f"pose-only POVNet+, small-data schedule (validation F1 {validation_f1:.3f}): macro "
        f"P {scores['precision']:.3f} R {scores['recall']:.3f} F1 {scores['f1']:.3f} "
        f"(baseline {baseline:.3f}; paper on ETRI 0.865) "
        f"{'BEATS' if scores['f1'] > baseline else 'DOES NOT BEAT'} the baseline"
    )

    known = ~np.isin(train.labels, HELD_OUT)
    seen_train = train.subset(known)
    encoder_model, _ = small_data_training(seen_train, 15)
    encoder = am.POVNetEncoder(encoder_model)
    embed = lambda s: np.stack([encoder.encode(w) for w in s.joints])  # noqa: E731
    tracker = Tracker(":memory:", alpha_unseen=0.05, alpha_atypical=0.05)
    tracker.seed(
        [data.label_names[i] for i in seen_train.labels],
        embed(seen_train),
        np.stack([motion_embedding(w) for w in seen_train.joints]),
    )
    outcomes = {"seen": [], "unseen": []}
    embeddings = embed(test)
    for i in range(len(test)):
        made = tracker.observe(
            f"subject_{test.subjects[i]}", embeddings[i], motion_embedding(test.joints[i])
        )
        if test.labels[i] in HELD_OUT:
            outcomes["unseen"].append(made.state.value == "unseen")
        else:
            outcomes["seen"].append(
                made.state.value == "seen" and made.label == data.label_names[test.labels[i]]
            )
    names = ", ".join(data.label_names[i] for i in HELD_OUT)
    print(
        f"tracker on test subjects, {names} held out of training: seen (right ADL) "
        f"{np.mean(outcomes['seen']):.1%} of {len(outcomes['seen'])}, unseen "
        f"{np.mean(outcomes['unseen']):.1%} of {len(outcomes['unseen'])}"
    )


if __name__ == "__main__":
    main()
