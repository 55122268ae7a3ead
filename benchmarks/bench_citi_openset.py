"""Open-set decisions on the real CITI skeletons, cross-subject (issue 13).

Run: python benchmarks/bench_citi_openset.py [--pairs 21] [--pair-seed 13]
     [--encoder features|features-no-relations|features-no-trend|features-raw|povnet|...]
     [--rule r|nearest|mahalanobis|subspace]
     [--in-sample] [--ungrouped] [--still-as-adl] [--repair] [--seed-only]
     (about 1 minute on 2 cores for the features)

Subjects 1-6 seed the tracker, subjects 7-10 are its users. "Sit still"
and "stand still" are the non-ADL motion, as in the paper (eq. 3: too
little motion to be an ADL) and in ``tests/test_citi.py``: they are not
seeded, and every user's still clips should come out non-ADL (printed).
For each of ``--pairs`` pairs of the 13 moving activities (drawn once,
fixed by ``--pair-seed``, out of the 78; ``--pairs 78`` takes them all),
both activities are held out of the seed (and, for a trained encoder, of
its training). Each user enrols one trial
per known activity (labelled), then performs their other trial of each
known activity (it should come out seen, with the right ADL) and both
trials of the two held-out activities (they should come out unseen).
``--still-as-adl`` is the earlier protocol: the still activities are
ADLs like the others (seeded, drawn into pairs out of all 105, and a
known still clip the gate calls non-ADL counts as a miss).

The seed names each clip's subject (``Tracker.seed(groups=...)``), so a
user's one enrolled trial is calibrated on how far a seed subject's own
second trial falls from their first (``--ungrouped``: on pairs of
different seed subjects, as before). The seed's embeddings are
cross-fitted (``cross_fitted``): each seed subject's clips are embedded
by the encoder fitted without that subject, as a new person's would be;
``--in-sample`` seeds with the full encoder's embeddings of its own
training clips, which are tighter than a new person's, so the thresholds
come out too tight (printed, to show it). A trained POVNet+ is always
in-sample here (six more trainings per pair would be needed).

Printed per pair and as medians over pairs, beside the targets of issue
13: the AUROC of the unseen score r (held-out against known clips; r is
the tracker's nonconformity, the number its unseen decision thresholds
first; a clip the motion gate calls non-ADL has no r and counts as +inf,
and the AUROC over the clips the gate passes is printed too), at alpha
0.05 (both alphas equal) the share of held-out clips unseen and of known
clips seen with the right ADL, beside the paper's Table 4 (its HRI
study: 80% seen, 80% unseen, 86.7% atypical; different data and
protocol), and the share of clips the gate calls non-ADL.

The encoder is pluggable (``ENCODERS``): ``features`` is the hand-made
baseline (per-joint path length, the mean and spread of the normalised
pose, each joint coordinate's change over the clip, and the distances
between the hands, head, trunk and feet: their mean, spread, least and
greatest value and change over the clip; standardised on the seed clips)
projected on the seed's discriminant directions, as the library's
``adlstate.features.FeatureEncoder`` ships it. On all 78 pairs the
distances raised the mean AUROC from 0.846 to 0.885, held-out clips
unseen from 48.7% to 53.0% and known clips seen with the right ADL from
91.5% to 93.9% (docs/decisions.md gives the draws 13, 7 and 99).
``features-relations`` is the same encoder built here from
``clip_features``' parts (the same figures on each of the 78 pairs),
beside which the other ``features-*`` variants were measured
(``clip_features``' other parts, and the discriminant directions with
the leading within-activity directions outside them), kept reproducible
by name. ``features-no-relations`` is the earlier default, without the
distances; ``features-no-trend`` also without the change over the clip
(blind to the direction of time); ``features-raw`` the earlier
default's features without the projection. ``features-halves``,
``features-thirds`` and ``features-thirds-spread`` are ``features-relations``
with a temporal pyramid (``clip_features``' halves, thirds, thirds-spread:
the pose's and the distances' mean, and spread, over each half or third
of the clip; docs/decisions.md). ``features-robust`` scales each feature
by its interquartile range / 1.349 instead of its standard deviation
(``features-robust-halves`` with the halves too), ``features-within-scaled``
by its pooled within-activity standard deviation; ``features-shrink-0.1``
and ``features-shrink-0.5`` fix the within-activity covariance's
shrinkage in place of the Ledoit-Wolf estimate. ``features-profile`` adds
the hands' profile over time (``clip_features``' profile: quantiles and
swings of 13 hand relations, the hands' speed), ``features-profile-robust``
with the robust scale too (measured, not adopted: docs/decisions.md).
``--seed-only`` is the check on the seed's subjects alone: subjects 1-4
seed (and are cross-fitted), 5-6 are the users, 7-10 are left out.
``povnet`` trains the pose-only
POVNet+ on the seed subjects' known activities with the small-data
schedule of ``bench_citi.py`` (one model per pair: about 4 minutes a pair
on 2 cores) and embeds with its o_ADL. The pretrained encoder of issue 14
plugs in the same way: a function (seed clips) -> (clips -> embeddings).

``--repair`` passes every clip, at the source's 100 frames and before it
is resampled to the 16 frames the encoders take, through
``adlstate.skeleton.repair`` (corrupted frames replaced from their good
neighbours; ``benchmarks/bench_citi_outliers.py`` measures it on CITI's
outlier set). On these clean clips it costs a little (1.1% of their frames
are flagged): pair seed 13, median AUROC 0.920 -> 0.911, known clips seen
with the right ADL 93.2% -> 90.9%, held-out unseen 56.2% both; pair seed 7,
AUROC 0.797 -> 0.781, seen 93.2% and unseen 43.8% both (over the pairs'
means, seen -2.9 and -1.9 points, unseen +1.8 and +6.9). Not applied by
default.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

import adlstate_models as am
from adlstate import Tracker, motion_embedding, skeleton
from adlstate.features import LANDMARKS, FeatureEncoder
from adlstate.nonconformity import Mahalanobis, NearestMembers, Nonconformity, SubspaceResidual
from adlstate.population import ledoit_wolf_shrinkage

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_citi

CITI = Path(__file__).resolve().parents[2] / "shared" / "data" / "citi"
PAPER = {"seen": 0.800, "unseen": 0.800, "atypical": 0.867}

Embedder = Callable[[am.SkeletonSet], np.ndarray]


#: The parts ``clip_features`` can add to ``bench_citi.features``.
PARTS = (
    "trend",
    "bend",
    "velocity",
    "relations",
    "distances",
    "angles",
    "halves",
    "thirds",
    "thirds-spread",
    "profile",
)
#: The share of a window at which ``profile`` takes each hand relation's level.
PROFILE_QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)
#: The joint angles of ``clip_features``' angles: (end, vertex, end) by name.
ANGLES = (
    ("left_shoulder", "left_elbow", "left_wrist"),
    ("right_shoulder", "right_elbow", "right_wrist"),
    ("left_elbow", "left_shoulder", "left_hip"),
    ("right_elbow", "right_shoulder", "right_hip"),
    ("left_shoulder", "left_hip", "left_knee"),
    ("right_shoulder", "right_hip", "right_knee"),
    ("left_hip", "left_knee", "left_ankle"),
    ("right_hip", "right_knee", "right_ankle"),
)


def _in_time(frames: int, degree: int) -> np.ndarray:
    """Weights (frames,) giving the least-squares coefficient of the Legendre
    polynomial of ``degree`` (1 or 2) over the window, times the window's length:
    the change over the window (1) and how much the middle departs from the
    two ends (2)."""
    time = np.arange(frames, dtype=np.float64) - (frames - 1) / 2
    unit = time / ((frames - 1) / 2 or 1.0)
    basis = time if degree == 1 else (3 * unit * unit - 1) / 2
    return basis / (float(basis @ basis) or 1.0) * (frames - 1)


def _over_time(series: np.ndarray) -> list[np.ndarray]:
    """Of series (N, T, P): their mean, spread, least and greatest value over the
    window and their change over it, each (N, P)."""
    return [
        series.mean(axis=1),
        series.std(axis=1),
        series.min(axis=1),
        series.max(axis=1),
        np.einsum("t,ntp->np", _in_time(series.shape[1], 1), series),
    ]


def _gaps(joints: np.ndarray, names: tuple[str, ...]) -> np.ndarray:
    """The distances (N, T, P) between every two of the joints ``names`` (in
    ``itertools.combinations`` order) of joints (N, T, 19, 3), in body units."""
    where = [skeleton.JOINT_NAMES.index(name) for name in names]
    pairs = np.array(list(itertools.combinations(where, 2)))
    return np.linalg.norm(joints[:, :, pairs[:, 0]] - joints[:, :, pairs[:, 1]], axis=3)


def _by_segment(series: np.ndarray, count: int, spread: bool = False) -> list[np.ndarray]:
    """Of series (N, T, P): their mean over each of ``count`` consecutive, nearly
    equal segments of the window, first segment first, each (N, P); with
    ``spread``, then their spread (standard deviation) over each segment."""
    pieces = np.array_split(series, count, axis=1)
    return [piece.mean(axis=1) for piece in pieces] + (
        [piece.std(axis=1) for piece in pieces] if spread else []
    )


def clip_features(clips: am.SkeletonSet, parts: tuple[str, ...] = ("trend",)) -> np.ndarray:
    """``bench_citi.features`` (per-joint path length, the pose's mean and spread over
    the window) and the ``parts`` asked for (any of ``PARTS``):

    * ``trend``: each joint coordinate's change over the window (its
      least-squares slope in time times the window's length);
    * ``bend``: each joint coordinate's departure, in the middle of the
      window, from its straight path between the ends (the coefficient of
      the second Legendre polynomial): a reach and a return;
    * ``velocity``: the spread over the window of each joint coordinate's
      change from frame to frame (the path length is its mean size);
    * ``relations``: the distances between every two of the library's
      ``adlstate.features.LANDMARKS`` (hands,
      head, trunk, feet): their mean, spread, least and greatest value over
      the window, and their change over it;
    * ``halves``, ``thirds``: a temporal pyramid, each joint coordinate's
      and each ``relations`` distance's mean over each half (each third) of
      the window: where the body is early, midway and late in the clip, so
      that two activities made of the same sub-movements in another order
      differ (the trend sees only a straight change, the bend one bow);
    * ``thirds-spread``: the thirds' means and each coordinate's and
      distance's spread within each third (how much moves in each phase).

    The path, mean and spread are the same for a clip played backwards, so
    without the trend an activity and its reverse embed alike: sit down was
    taken for stand up in 56 of the users' 76 known sit-down clips, and a
    held-out activity whose reverse is known came out seen as it.
    """
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ValueError(f"unknown feature parts {unknown}; the parts are {PARTS}")
    blocks = [bench_citi.features(clips)]
    joints = bench_citi.prepared(clips)  # (N, T, 19, 3), body frame
    count, frames = joints.shape[:2]
    if "trend" in parts:
        blocks.append(np.einsum("t,ntjc->njc", _in_time(frames, 1), joints).reshape(count, -1))
    if "bend" in parts:
        blocks.append(np.einsum("t,ntjc->njc", _in_time(frames, 2), joints).reshape(count, -1))
    if "velocity" in parts:
        blocks.append(np.diff(joints, axis=1).std(axis=1).reshape(count, -1))
    for part, names in (("relations", LANDMARKS), ("distances", skeleton.JOINT_NAMES)):
        if part not in parts:
            continue
        blocks += _over_time(_gaps(joints, names))
    segments = {"halves": (2, False), "thirds": (3, False), "thirds-spread": (3, True)}
    for part, (pieces, spread) in segments.items():
        if part in parts:
            series = np.concatenate(
                [joints.reshape(count, frames, -1), _gaps(joints, LANDMARKS)], axis=2
            )
            blocks += _by_segment(series, pieces, spread)
    if "angles" in parts:
        ends = np.array([[skeleton.JOINT_NAMES.index(name) for name in a] for a in ANGLES])
        first = joints[:, :, ends[:, 0]] - joints[:, :, ends[:, 1]]
        second = joints[:, :, ends[:, 2]] - joints[:, :, ends[:, 1]]
        cosine = (first * second).sum(axis=3) / (
            np.linalg.norm(first, axis=3) * np.linalg.norm(second, axis=3) + 1e-9
        )
        trunk = (
            joints[:, :, skeleton.JOINT_NAMES.index("collar")]
            - joints[:, :, skeleton.JOINT_NAMES.index("waist")]
        )
        lean = trunk[..., 2] / (np.linalg.norm(trunk, axis=2) + 1e-9)
        angles = np.arccos(np.clip(np.concatenate([cosine, lean[..., None]], axis=2), -1, 1))
        blocks += _over_time(angles)
    if "profile" in parts:
        blocks += _hand_profile(joints)
    return np.concatenate(blocks, axis=1)


def _hand_profile(joints: np.ndarray) -> list[np.ndarray]:
    """``clip_features``' ``profile`` of prepared joints (N, T, 19, 3): how the
    window's time is spent, where the other parts summarise where the body is.

    Of 13 hand relations (per hand, its distance to the head, collar and
    waist and its offset x, y, z from the collar; the hands' distance): the
    quantiles over the window (how long each spends below each level, the
    same for any monotone warp of time) and the swings (the path over the
    range plus 1e-3: about 2 per back and forth). Of each hand's speed (body
    units per window): its quantiles, and its peak over its mean plus 1e-3.
    """
    name = skeleton.JOINT_NAMES.index
    count, frames = joints.shape[:2]
    hands = joints[:, :, [name("left_hand"), name("right_hand")]]
    against = joints[:, :, [name("head"), name("collar"), name("waist")]]
    relations = np.concatenate(
        [
            np.linalg.norm(hands[:, :, :, None] - against[:, :, None], axis=4).reshape(
                count, frames, 6
            ),
            (hands - joints[:, :, None, name("collar")]).reshape(count, frames, 6),
            np.linalg.norm(hands[:, :, 0] - hands[:, :, 1], axis=2)[:, :, None],
        ],
        axis=2,
    )
    swings = np.abs(np.diff(relations, axis=1)).sum(axis=1) / (
        relations.max(axis=1) - relations.min(axis=1) + 1e-3
    )
    speed = np.linalg.norm(np.diff(hands, axis=1), axis=3) * (frames - 1)
    return [
        np.moveaxis(np.quantile(relations, PROFILE_QUANTILES, axis=1), 0, 1).reshape(count, -1),
        swings,
        np.moveaxis(np.quantile(speed, PROFILE_QUANTILES, axis=1), 0, 1).reshape(count, -1),
        speed.max(axis=1) / (speed.mean(axis=1) + 1e-3),
    ]


def broken_stick(values: np.ndarray) -> int:
    """How many of the leading eigenvalues each hold a larger share of the total
    than the broken-stick model's expectation for that rank (a stick of unit
    length broken at random into ``len(values)`` pieces: the k-th largest piece's
    expected length is ``sum_{i>=k} 1/i / len(values)``).

    A parameter-free count of the directions with more variance than chance
    would give them; the Marchenko-Pastur edge (``population.noise_edge``)
    needs noise of one level, and the features' spectrum decays smoothly.
    """
    ordered = np.sort(np.clip(values, 0.0, None))[::-1]
    dim = ordered.shape[0]
    expected = np.cumsum(1.0 / np.arange(dim, 0, -1))[::-1] / dim
    above = ordered / (ordered.sum() or 1.0) > expected
    return dim if above.all() else int(np.argmin(above))


#: How ``raw_features_encoder`` scales each feature.
SCALES = ("std", "robust", "within")


def raw_features_encoder(
    seed: am.SkeletonSet, parts: tuple[str, ...] = ("trend",), scale: str = "std"
) -> Embedder:
    """``clip_features`` standardised on the seed's clips: less their mean, over a
    spread of each feature (one of ``SCALES``, in body units): ``std`` their
    standard deviation; ``robust`` their interquartile range / 1.349 (the
    standard deviation of a normal law), less their median; ``within`` the
    pooled standard deviation of each activity's clips about its own mean.

    A change over the clip is near 0 for most activities and large for a
    few (sit down, stand up, pick up): its standard deviation is set by those
    few (1.5 times the interquartile scale for the median trend, up to 7.6),
    so a small change that other activities make alike counts for little.
    The interquartile range and the within-activity spread measure a feature
    by how much it varies where it barely moves. Neither won on every draw
    and protocol measured (docs/decisions.md): ``std`` is the library's.
    """
    reference = clip_features(seed, parts)
    if scale == "robust":
        low, centre, high = np.quantile(reference, [0.25, 0.5, 0.75], axis=0)
        spread = (high - low) / 1.349
    elif scale == "within":
        centre = reference.mean(axis=0)
        labels, codes = np.unique(seed.labels, return_inverse=True)
        means = np.stack([reference[seed.labels == c].mean(axis=0) for c in labels])
        spread = np.sqrt(((reference - means[codes]) ** 2).mean(axis=0))
    else:
        centre, spread = reference.mean(axis=0), reference.std(axis=0)
    return lambda clips: (clip_features(clips, parts) - centre) / (spread + 1e-9)


def features_encoder(
    seed: am.SkeletonSet,
    parts: tuple[str, ...] = ("trend",),
    residual: bool = False,
    scale: str = "std",
    shrinkage: float | None = None,
) -> Embedder:
    """The hand-made features projected on the seed's discriminant directions.

    Standardised as ``raw_features_encoder``, then whitened by the seed's
    pooled within-activity covariance (Ledoit-Wolf shrunk: 190 features
    with the trend, 295 with the relations too, 132 clips) and projected on
    the leading directions of the whitened activity means (Fisher's LDA,
    K - 1 of them): directions in which the known activities differ, in
    units of how much one activity varies. Fitted on the seed's clips and
    labels alone.

    With ``residual``, also on the leading whitened directions of the
    within-activity variation outside the discriminant span, as many as the
    pooled within-activity covariance of the standardised features has
    directions that pass the broken-stick rule (``broken_stick``; 17-19 of
    them): the discriminant span holds only what tells the known activities
    apart, and a new activity may differ from all of them where their
    performances vary but their means do not. Measured on CITI, it halves
    the held-out clips that come out unseen (25.0% against 50.0% on the
    pairs of draw 13): not the default.

    ``scale`` is ``raw_features_encoder``'s (one of ``SCALES``);
    ``shrinkage`` fixes the within-activity covariance's shrinkage towards
    its mean variance (0 to 1) in place of the Ledoit-Wolf estimate (0.25-0.27
    on CITI's seeds): less of it whitens the directions in which one activity
    barely varies more strongly, so an activity new in such a direction lands
    farther out, and so does a new subject's own way of moving.
    """
    standardise = raw_features_encoder(seed, parts, scale)
    reference = standardise(seed)
    labels = np.unique(seed.labels)
    means = np.stack([reference[seed.labels == c].mean(axis=0) for c in labels])
    within = np.concatenate([reference[seed.labels == c] - means[i] for i, c in enumerate(labels)])
    if shrinkage is None:
        shrinkage = ledoit_wolf_shrinkage(within)
    scatter = within.T @ within / within.shape[0]
    level = float(np.trace(scatter)) / scatter.shape[0]
    values, vectors = np.linalg.eigh(
        (1 - shrinkage) * scatter + shrinkage * level * np.eye(scatter.shape[0])
    )
    whiten = vectors / np.sqrt(values)
    centred = (means - means.mean(axis=0)) @ whiten
    discriminant = np.linalg.svd(centred, full_matrices=False)[2][: labels.shape[0] - 1]
    if residual:
        kept = broken_stick(np.linalg.eigvalsh(scatter))
        outside = within @ whiten
        outside -= outside @ discriminant.T @ discriminant
        extra = np.linalg.svd(outside, full_matrices=False)[2][:kept]
        discriminant = np.vstack([discriminant, extra])
    projection = whiten @ discriminant.T
    return lambda clips: standardise(clips) @ projection


def core_encoder(seed: am.SkeletonSet) -> Embedder:
    """``adlstate.features.FeatureEncoder``: ``features_encoder`` with the trend and
    the relations, as the library ships it (the same figures on each of the 78 pairs)."""
    encoder = FeatureEncoder.fit(seed.joints, seed.labels)
    return lambda clips: encoder.encode_many(clips.joints).astype(np.float64)


def povnet_encoder(seed: am.SkeletonSet) -> Embedder:
    # The library's small-data recipe on the seed's clips (its known activities only).
    torch.manual_seed(0)
    model = am.create_model("povnet_plus_pose", classes=15)
    am.train(model, am.skeleton_inputs(seed), seed.labels, schedule="small_data", progress=False)
    encoder = am.POVNetEncoder(model)
    return lambda clips: np.stack([encoder.encode(window) for window in clips.joints])


RULES: dict[str, Nonconformity | None] = {
    "r": None,
    "nearest": NearestMembers(1),
    "mahalanobis": Mahalanobis(),
    "subspace": SubspaceResidual(),
}

ENCODERS: dict[str, Callable[[am.SkeletonSet], Embedder]] = {
    "features": core_encoder,
    "features-relations": lambda seed: features_encoder(seed, parts=("trend", "relations")),
    "features-no-relations": features_encoder,
    "features-no-trend": lambda seed: features_encoder(seed, parts=()),
    "features-raw": raw_features_encoder,
    "features-residual": lambda seed: features_encoder(seed, residual=True),
    "features-bend": lambda seed: features_encoder(seed, parts=("trend", "bend")),
    "features-velocity": lambda seed: features_encoder(seed, parts=("trend", "velocity")),
    "features-distances": lambda seed: features_encoder(seed, parts=("trend", "distances")),
    "features-angles": lambda seed: features_encoder(seed, parts=("trend", "angles")),
    "features-relations-angles": lambda seed: features_encoder(
        seed, parts=("trend", "relations", "angles")
    ),
    "features-halves": lambda seed: features_encoder(seed, parts=("trend", "relations", "halves")),
    "features-thirds": lambda seed: features_encoder(seed, parts=("trend", "relations", "thirds")),
    "features-thirds-spread": lambda seed: features_encoder(
        seed, parts=("trend", "relations", "thirds-spread")
    ),
    "features-robust": lambda seed: features_encoder(
        seed, parts=("trend", "relations"), scale="robust"
    ),
    "features-robust-halves": lambda seed: features_encoder(
        seed, parts=("trend", "relations", "halves"), scale="robust"
    ),
    "features-within-scaled": lambda seed: features_encoder(
        seed, parts=("trend", "relations"), scale="within"
    ),
    "features-shrink-0.1": lambda seed: features_encoder(
        seed, parts=("trend", "relations"), shrinkage=0.1
    ),
    "features-shrink-0.5": lambda seed: features_encoder(
        seed, parts=("trend", "relations"), shrinkage=0.5
    ),
    "features-profile": lambda seed: features_encoder(
        seed, parts=("trend", "relations", "profile")
    ),
    "features-profile-robust": lambda seed: features_encoder(
        seed, parts=("trend", "relations", "profile"), scale="robust"
    ),
    "features-all": lambda seed: features_encoder(seed, parts=PARTS[:4]),
    "features-all-residual": lambda seed: features_encoder(seed, parts=PARTS[:4], residual=True),
    "povnet": povnet_encoder,
}


def repaired_citi(root: Path, frames: int = 16) -> am.SkeletonSet:
    """``am.load_citi(root)`` with each clip through ``skeleton.repair`` at its 100
    frames, then resampled to ``frames`` as ``load_citi`` resamples."""
    full = am.load_citi(root, frames=100)
    windows = np.stack([skeleton.resample(w, frames) for w in skeleton.repair(full.joints)])
    return am.SkeletonSet(windows, full.labels, full.label_names, full.subjects)


def auroc(negatives: np.ndarray, positives: np.ndarray) -> float:
    both = np.concatenate([negatives, positives])
    ranks = both.argsort(kind="stable").argsort() + 1.0
    n_neg, n_pos = negatives.shape[0], positives.shape[0]
    return float((ranks[n_neg:].sum() - n_pos * (n_pos + 1) / 2) / (n_neg * n_pos))


def cross_fitted(seed: am.SkeletonSet, make: Callable, embed: Embedder) -> np.ndarray:
    """Seed embeddings as a new subject's would be: each seed subject's clips embedded
    by an encoder fitted without that subject, mapped into ``embed``'s space.

    An encoder fitted on the seed embeds the seed's own clips closer to
    their class than it will a new subject's, so a calibration on them is
    too tight. The map is the least-squares linear one (with intercept)
    from the held-out-subject encoder's space to ``embed``'s, fitted on
    the other subjects' clips.
    """
    full = embed(seed)
    out = np.empty_like(full)
    for subject in np.unique(seed.subjects):
        mine = seed.subjects == subject
        fold = make(seed.subset(~mine))
        others = fold(seed.subset(~mine))
        design = np.hstack([others, np.ones((others.shape[0], 1))])
        mapping = np.linalg.lstsq(design, full[~mine], rcond=None)[0]
        own = fold(seed.subset(mine))
        out[mine] = np.hstack([own, np.ones((own.shape[0], 1))]) @ mapping
    return out


def one_pair(
    data: am.SkeletonSet,
    held: tuple[int, int],
    make: Callable,
    alpha: float,
    grouped: bool,
    cross_fit: bool,
    rule: Nonconformity | None = None,
    still: tuple[int, ...] = (),
    seed_only: bool = False,
):
    if seed_only:  # the seed's subjects alone: 1-4 seed (and cross-fit), 5-6 are the users
        data = data.subset(data.subjects <= 6)
        train, test = am.cross_subject_split(data, range(1, 5))
    else:
        train, test = am.cross_subject_split(data, range(1, 7))
    seed = train.subset(~np.isin(train.labels, [*held, *still]))
    embed = make(seed)
    tracker = Tracker(":memory:", alpha_unseen=alpha, alpha_atypical=alpha, rule=rule)
    tracker.seed(
        [data.label_names[i] for i in seed.labels],
        cross_fitted(seed, make, embed) if cross_fit else embed(seed),
        np.stack([motion_embedding(w) for w in seed.joints]),
        groups=seed.subjects.tolist() if grouped else None,
    )
    embeddings = embed(test)
    motions = np.stack([motion_embedding(w) for w in test.joints])
    known_scores, new_scores, seen, unseen, still_gated = [], [], [], [], []
    known_states = []
    for subject in np.unique(test.subjects):
        rows = np.flatnonzero(test.subjects == subject)
        first = {}
        for i in rows:  # enrol the first trial of each known activity
            if test.labels[i] not in (*held, *still) and test.labels[i] not in first:
                first[test.labels[i]] = i
        name = f"subject_{subject}"
        enrol = sorted(first.values())
        tracker.observe_many(
            name,
            embeddings[enrol],
            motions[enrol],
            labels=[data.label_names[test.labels[i]] for i in enrol],
        )
        rest = [i for i in rows if i not in enrol]
        made = tracker.observe_many(name, embeddings[rest], motions[rest])
        for i, o in zip(rest, made, strict=True):
            score = np.inf if o.score is None else o.score
            if test.labels[i] in still:
                still_gated.append(o.state.value == "non_adl")
            elif test.labels[i] in held:
                new_scores.append(score)
                unseen.append(o.state.value == "unseen")
            else:
                known_scores.append(score)
                seen.append(o.state.value == "seen" and o.label == data.label_names[test.labels[i]])
                known_states.append(o.state.value)
    tracker.close()
    known, new = np.asarray(known_scores), np.asarray(new_scores)
    passed_known, passed_new = known[np.isfinite(known)], new[np.isfinite(new)]
    return (
        auroc(known, new),
        auroc(passed_known, passed_new) if passed_known.size and passed_new.size else np.nan,
        float(np.mean(unseen)),
        float(np.mean(seen)),
        float(np.mean(~np.isfinite(known))),
        float(np.mean(~np.isfinite(new))),
        float(np.mean(still_gated)) if still_gated else np.nan,
        float(np.mean(np.asarray(known_states) == "unseen")),
        float(np.mean(np.asarray(known_states) == "atypical")),
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--pairs", type=int, default=21)
    parser.add_argument("--encoder", choices=sorted(ENCODERS), default="features")
    parser.add_argument("--alpha", type=float, default=0.05)
    parser.add_argument(
        "--seed-only",
        action="store_true",
        help="subjects 1-6 alone: 1-4 seed (and cross-fit), 5-6 are the users (7-10 left out)",
    )
    parser.add_argument(
        "--pair-seed",
        type=int,
        default=13,
        help="the seed of the draw of held-out pairs (13: the draw first measured)",
    )
    parser.add_argument(
        "--ungrouped",
        action="store_true",
        help="calibrate few-shot centres on pairs of different seed subjects",
    )
    parser.add_argument(
        "--in-sample",
        action="store_true",
        help="seed with the seed encoder's own embeddings of its training clips",
    )
    parser.add_argument(
        "--rule",
        choices=sorted(RULES),
        default="r",
        help="the nonconformity that decides (Tracker(rule=...)); r is the default",
    )
    parser.add_argument(
        "--still-as-adl",
        action="store_true",
        help="the earlier protocol: sit still and stand still are ADLs like the others",
    )
    parser.add_argument(
        "--repair",
        action="store_true",
        help="pass every clip through adlstate.skeleton.repair before it is encoded",
    )
    options = parser.parse_args()
    if not CITI.is_dir():
        sys.exit(f"no CITI data at {CITI}")
    data = repaired_citi(CITI) if options.repair else am.load_citi(CITI)
    still = (
        ()
        if options.still_as_adl
        else tuple(data.label_names.index(name) for name in ("sit still", "stand still"))
    )
    moving = [i for i in range(15) if i not in still]
    all_pairs = list(itertools.combinations(moving, 2))
    chosen = np.random.default_rng(options.pair_seed).choice(
        len(all_pairs), options.pairs, replace=False
    )
    pairs = [all_pairs[i] for i in sorted(chosen)]
    print(
        f"CITI open set, encoder {options.encoder!r}, rule {options.rule!r}: seed subjects "
        + ("1-4, users 5-6" if options.seed_only else "1-6, users 7-10")
        + f" enrolling one trial per known activity, {len(pairs)} held-out "
        f"pairs of {len(moving)} activities (pair seed {options.pair_seed}), alpha {options.alpha}"
        + ("" if still else "; sit still and stand still count as ADLs")
        + ("; every clip repaired (skeleton.repair)" if options.repair else "")
    )
    results = []
    start = time.perf_counter()
    for held in pairs:
        value = one_pair(
            data,
            held,
            ENCODERS[options.encoder],
            options.alpha,
            not options.ungrouped,
            not options.in_sample and options.encoder != "povnet",
            RULES[options.rule],
            still,
            options.seed_only,
        )
        results.append(value)
        names = " + ".join(data.label_names[i] for i in held)
        print(
            f"  held out {names:<34} AUROC {value[0]:.3f} (gate-passed {value[1]:.3f})  "
            f"unseen {value[2]:6.1%}  seen (right ADL) {value[3]:6.1%}  "
            f"gated: known {value[4]:5.1%} held-out {value[5]:5.1%}"
            + ("" if np.isnan(value[6]) else f" still {value[6]:5.1%}")
        )
    table = np.asarray(results)
    low, median, high = np.nanquantile(table, [0.25, 0.5, 0.75], axis=0)
    mean = np.nanmean(table, axis=0)
    print(
        f"{len(pairs)} pairs in {time.perf_counter() - start:.0f} s; median [quartiles] "
        "(mean over the pairs):"
    )

    def line(what: str, i: int, target: str, percent: bool = True) -> None:
        f = (lambda x: f"{x:.1%}") if percent else (lambda x: f"{x:.3f}")
        print(f"  {what:<58} {f(median[i])} [{f(low[i])}, {f(high[i])}] ({f(mean[i])})   {target}")

    line(
        "AUROC of the deciding score, held-out vs known (gated: +inf):",
        0,
        "(target >= 0.850)",
        False,
    )
    line("AUROC of the deciding score, clips the gate passes:", 1, "", False)
    line(
        f"held-out clips unseen at alpha {options.alpha}:",
        2,
        f"(target >= 70.0%; paper Table 4: {PAPER['unseen']:.1%})",
    )
    line(
        "known clips seen, right ADL:", 3, f"(target >= 80.0%; paper Table 4: {PAPER['seen']:.1%})"
    )
    line("known clips gated non-ADL:", 4, "")
    line("held-out clips gated non-ADL:", 5, "")
    if still:
        line("still clips non-ADL (the motion gate, eq. 3):", 6, "")
    line("known clips unseen:", 7, "")
    line("known clips atypical:", 8, "")


if __name__ == "__main__":
    main()
