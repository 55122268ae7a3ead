"""The pose-only POVNet+ on the real CITI skeletons, cross-subject (issues 6, 14).

Run: nice python benchmarks/bench_citi.py   (about 12 CPU-minutes; the seven models
train side by side in worker processes, BENCH_WORKERS of them, the cores by default)

Subjects 1-6 train, 7-10 test, over the 15 CITI activities; the test split
is only ever evaluated, never used to choose a setting. Every model is
trained by the library (``adlstate_models.train`` / ``train_ensemble``),
on joints prepared by ``adlstate.skeleton.prepare`` (per frame, body
units), exactly as the shipped ``citi_pose`` encoder was. Printed beside
the targets of issue 14 (a single model >= 0.80 macro F1, the ensemble >=
0.865, the paper's within-domain F1 on ETRI) and a baseline measured in
the same run on the same split: nearest centroid on hand-made features
(per-joint path length, and the mean and spread of the prepared pose).

Training runs with the paper's Table 1 schedule (sized for 11,892 clips,
not 180) and with the library's "small_data" schedule, five seeds: their
mean F1 is the single-model figure, and together they form the ensemble
(the mean of their class probabilities). The schedule was chosen on the
training subjects alone (subjects 1-4 training, 5-6 scoring; docs/models.md).
Then, with two activities held out of training as unseen, the tracker's seen and
unseen rates at alpha 0.05 and 0.1, for o_ADL alone and for the paper's
e_o = [w M_u, o_ADL] with w from ``balance_motion``.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch

import adlstate_models as am
from adlstate import Tracker, motion_embedding, skeleton

CITI = Path(__file__).resolve().parents[2] / "shared" / "data" / "citi"
HELD_OUT = (13, 14)  # wave hand, clap (0-based labels)
MEMBERS = 5
# one process per member, each on one thread, up to the machine's cores
WORKERS = int(os.environ.get("BENCH_WORKERS", os.cpu_count() or 1))
PAPER_F1, SINGLE_TARGET = 0.865, 0.80


def prepared(data: am.SkeletonSet) -> np.ndarray:
    return skeleton.prepare(data.joints, centring="frame")


def features(data: am.SkeletonSet) -> np.ndarray:
    joints = prepared(data)
    path = np.stack([motion_embedding(w) for w in joints])
    return np.concatenate(
        [
            path,
            joints.mean(axis=1).reshape(len(data), -1),
            joints.std(axis=1).reshape(len(data), -1),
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


def train_member(seed: int) -> tuple[torch.nn.Module, am.TrainResult]:
    """The ensemble member of ``seed``, trained on subjects 1-6 (in a worker process)."""
    torch.set_num_threads(1)
    train, _ = am.cross_subject_split(am.load_citi(CITI), range(1, 7))
    ensemble, [result] = am.train_ensemble(train, members=1, seed=seed)
    return ensemble.members[0], result


def train_seen_only() -> torch.nn.Module:
    """A model of subjects 1-6 with the HELD_OUT activities left out (in a worker process)."""
    torch.set_num_threads(1)
    train, _ = am.cross_subject_split(am.load_citi(CITI), range(1, 7))
    seen_train = train.subset(~np.isin(train.labels, HELD_OUT))
    torch.manual_seed(0)
    model = am.create_model("povnet_plus_pose", classes=15)
    am.train(
        model,
        am.skeleton_inputs(seen_train),
        seen_train.labels,
        schedule="small_data",
        progress=False,
    )
    return model


def describe(result: am.TrainResult) -> str:
    if result.restored_epoch is None:
        return f"last of {len(result.history)} epochs"
    return f"best validation F1 {result.best_f1:.3f} at epoch {result.restored_epoch}"


def probabilities(model: torch.nn.Module, data: am.SkeletonSet) -> np.ndarray:
    with torch.no_grad():
        return torch.softmax(model.eval()(am.skeleton_inputs(data)), dim=1).numpy()


def main() -> None:
    if not CITI.is_dir():
        sys.exit(f"no CITI data at {CITI}")
    # one thread: on a shared 2-core machine two threads spin against each other
    torch.set_num_threads(1)
    data = am.load_citi(CITI)
    train, test = am.cross_subject_split(data, range(1, 7))
    print(
        f"CITI: {len(train)} training clips (subjects 1-6), {len(test)} test clips (7-10), "
        f"{len(data.label_names)} activities"
    )
    # member k depends on seed k only, so training them side by side in
    # processes gives train_ensemble(train, members=MEMBERS)'s members
    pool = ProcessPoolExecutor(WORKERS, mp_context=get_context("spawn"))
    futures = [pool.submit(train_member, seed) for seed in range(MEMBERS)]
    seen_only = pool.submit(train_seen_only)
    start = time.perf_counter()
    baseline_predicted = nearest_centroid(train, test)
    baseline = am.macro_scores(test.labels, baseline_predicted)["f1"]
    print(f"nearest centroid on hand-made features: macro F1 {baseline:.3f}")

    torch.manual_seed(0)
    table1 = am.create_model("povnet_plus_pose", classes=15)
    am.train(table1, am.skeleton_inputs(train), train.labels, schedule="table1", progress=False)
    scores = am.macro_scores(test.labels, probabilities(table1, test).argmax(axis=1))
    print(
        f"pose-only POVNet+, Table 1 schedule: macro P {scores['precision']:.3f} "
        f"R {scores['recall']:.3f} F1 {scores['f1']:.3f}"
    )

    members, singles, so_far = [], [], []
    with pool:
        for seed, future in enumerate(futures):
            member, result = future.result()
            members.append(member)
            so_far.append(probabilities(member, test))
            scores = am.macro_scores(test.labels, so_far[-1].argmax(axis=1))
            singles.append(scores["f1"])
            mean_f1 = am.macro_scores(test.labels, np.mean(so_far, axis=0).argmax(axis=1))["f1"]
            print(
                f"small-data schedule, seed {seed} ({describe(result)}): macro P "
                f"{scores['precision']:.3f} R {scores['recall']:.3f} F1 {scores['f1']:.3f}; "
                f"ensemble of seeds 0-{seed}: F1 {mean_f1:.3f} "
                f"({time.perf_counter() - start:.0f} s)",
                flush=True,
            )
    ensemble = am.Ensemble(members)
    predicted = probabilities(ensemble, test).argmax(axis=1)
    np.testing.assert_array_equal(predicted, np.mean(so_far, axis=0).argmax(axis=1))
    scores = am.macro_scores(test.labels, predicted)
    low, high = paired_bootstrap(test.labels, predicted, baseline_predicted)
    print(
        f"single model: F1 mean {np.mean(singles):.3f}, min {min(singles):.3f}, max "
        f"{max(singles):.3f} (target >= {SINGLE_TARGET}) "
        f"{'MET' if np.mean(singles) >= SINGLE_TARGET else 'MISSED'} by the mean"
    )
    print(
        f"ensemble of {MEMBERS} (am.Ensemble): macro P {scores['precision']:.3f} "
        f"R {scores['recall']:.3f} F1 {scores['f1']:.3f} (target and paper on ETRI {PAPER_F1}) "
        f"{'MET' if scores['f1'] >= PAPER_F1 else 'MISSED'}; baseline {baseline:.3f}, "
        f"difference {scores['f1'] - baseline:+.3f}, paired bootstrap 95% interval "
        f"[{low:+.3f}, {high:+.3f}]"
    )

    known = ~np.isin(train.labels, HELD_OUT)
    seen_train = train.subset(known)
    encoder_model = seen_only.result()
    names = ", ".join(data.label_names[i] for i in HELD_OUT)
    print(f"tracker on the test subjects, {names} held out of training:")
    plain = am.POVNetEncoder(encoder_model)
    plain_train, plain_test = embed(plain, seen_train), embed(plain, test)
    weight = am.balance_motion(encoder_model, seen_train)
    balanced = am.POVNetEncoder(encoder_model)
    balanced_train, balanced_test = embed(balanced, seen_train), embed(balanced, test)
    for name, seed_embeddings, test_embeddings in (
        ("o_ADL alone", plain_train, plain_test),
        (f"[{weight:.1f} M_u, o_ADL]", balanced_train, balanced_test),
    ):
        for alpha in (0.05, 0.1):
            seen, unseen = tracker_rates(
                data, seen_train, seed_embeddings, test, test_embeddings, alpha, plain
            )
            print(
                f"  {name:<20} alpha {alpha:<4}: seen (right ADL) {np.mean(seen):6.1%} of "
                f"{len(seen)}, unseen {np.mean(unseen):6.1%} of {len(unseen)}"
            )


def paired_bootstrap(truth, ours, theirs, resamples: int = 2000) -> tuple[float, float]:
    """95% interval of macro F1(ours) - macro F1(theirs), clips resampled together."""
    rng = np.random.default_rng(0)
    differences = []
    for _ in range(resamples):
        rows = rng.integers(0, truth.shape[0], truth.shape[0])
        differences.append(
            am.macro_scores(truth[rows], ours[rows])["f1"]
            - am.macro_scores(truth[rows], theirs[rows])["f1"]
        )
    low, high = np.quantile(differences, [0.025, 0.975])
    return float(low), float(high)


def embed(encoder: am.POVNetEncoder, clips: am.SkeletonSet) -> np.ndarray:
    return np.stack([encoder.encode(window) for window in clips.joints])


def tracker_rates(data, seed_set, seed_embeddings, test, test_embeddings, alpha, encoder):
    """Per known test clip: seen with the right ADL; per held-out clip: unseen."""
    tracker = Tracker(":memory:", alpha_unseen=alpha, alpha_atypical=alpha)
    tracker.seed(
        [data.label_names[i] for i in seed_set.labels],
        seed_embeddings,
        np.stack([encoder.motion(w) for w in seed_set.joints]),
    )
    seen, unseen = [], []
    for i in range(len(test)):
        made = tracker.observe(
            f"subject_{test.subjects[i]}", test_embeddings[i], encoder.motion(test.joints[i])
        )
        if test.labels[i] in HELD_OUT:
            unseen.append(made.state.value == "unseen")
        else:
            seen.append(
                made.state.value == "seen" and made.label == data.label_names[test.labels[i]]
            )
    tracker.close()
    return seen, unseen


if __name__ == "__main__":
    main()
