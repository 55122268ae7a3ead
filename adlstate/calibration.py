"""Conformal thresholds for the seen / atypical / unseen decision.

The nonconformity score of an embedding e against a class k of n members is
the normalised ratio

    r = (D_min / D_k) * sqrt((n - 1) / (n + 1)),

D_min the distance from e to C_k (eq. 7), D_k the class's mean distance
(eq. 8). The ratio is scale-free, so a user's tighter copy of a population
class is judged on the population's shape. The factor undoes the
small-sample bias of a class of n members: a new point's expected squared
distance to the centroid of n points is (n + 1)/n sigma^2, a member's is
(n - 1)/n sigma^2. Within one class r ranks embeddings as the paper's S
does (S = D_min / D_k / var_k is r times a constant of the class).

Given m calibration scores c_(1) <= ... <= c_(m) of typical performances,
the thresholds are order statistics,

    t_unseen   = c_(ceil((1 - alpha_unseen) (m + 1)))
    t_atypical = c_(ceil((1 - alpha_atypical) (m + 1)))

(+inf when the index exceeds m). By the split conformal argument, if the
new score r is exchangeable with the calibration scores,

    P(r > t_unseen) <= alpha_unseen,   P(r > t_atypical) <= alpha_atypical,

and each rate is at least alpha - 1/(m + 1) when scores do not tie. The
tracker flags unseen only where r > t_unseen (and more, see
:mod:`adlstate.tracker`) and atypical only where r > t_atypical, so these
bound its false-alarm rates on typical performances.

Calibration scores come from the population seed by resampling: a class of
n members is drawn from the seed class, and a further seed member is
scored against it (exchangeable with a user's new performance whenever the
user's class is a shifted and rescaled copy of the population's), or, for
classes of :data:`LOO_FROM` members and more, by exact leave-one-out.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "LOO_FROM",
    "LOO_MAX",
    "calibration_size",
    "centred_gram",
    "conformal_thresholds",
    "cross_fit",
    "few_shot_draws",
    "few_shot_ratio",
    "few_shot_scores",
    "grouped_few_shot_draws",
    "grouped_few_shot_scores",
    "held_out_range_ratios",
    "leave_one_out_scores",
    "normalised_ratio",
    "p_value",
    "resampled_scores",
    "size_bucket",
]

#: Classes of at least this many members are calibrated by leave-one-out.
LOO_FROM = 64
#: Class sizes below LOO_FROM are calibrated at the largest of these <= n (2: a user's
#: class of two performances, the first with a spread of its own).
_BUCKETS = (2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 17, 20, 24, 29, 35, 42, 50, 58)
_DRAWS = 999
#: The most members a calibration reads (leave-one-out, or the Gram matrix of a resample).
LOO_MAX = 2000


def small_sample_factor(n: int) -> float:
    """sqrt((n - 1) / (n + 1)); n >= 2."""
    return math.sqrt((n - 1) / (n + 1))


def normalised_ratio(distance: Any, mean_distance: Any, n: Any) -> Any:
    """The nonconformity score r of an embedding at ``distance`` from C_k.

    0 on the centroid of a zero-spread class, +inf off it. Takes floats
    (returns a float) or arrays of one shape (returns an array), with the
    same arithmetic, so a batch scores exactly as its rows one by one.
    """
    if not isinstance(distance, np.ndarray) and not isinstance(mean_distance, np.ndarray):
        if mean_distance > 0.0:
            return distance / mean_distance * small_sample_factor(n)
        return 0.0 if distance == 0.0 else math.inf
    counts = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(
            np.asarray(mean_distance) > 0.0,
            distance / mean_distance * np.sqrt((counts - 1) / (counts + 1)),
            np.where(np.asarray(distance) == 0.0, 0.0, np.inf),
        )


def _centre_and_spread(members: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """The centroid (eq. 5) of members (n, dim) and their mean distance to it (D_k, eq. 8)."""
    centroid = members.mean(axis=0)
    return centroid, float(np.linalg.norm(members - centroid, axis=1).mean())


def few_shot_ratio(distance: Any, population_mean_distance: Any, n: Any) -> Any:
    """r of an embedding at ``distance`` from the mean of a user's n own performances.

    A user's first few performances of an ADL (n below ``personal_min``)
    place the centre; the spread is still the population's D_k, as n = 1
    or 2 cannot estimate one. A new point's squared distance to the mean
    of n exchangeable others is (n + 1)/n times its squared distance to
    the true centre, hence the factor sqrt(n / (n + 1)). Floats or arrays.
    """
    if not isinstance(distance, np.ndarray):
        if population_mean_distance > 0.0:
            return distance / population_mean_distance * math.sqrt(n / (n + 1))
        return 0.0 if distance == 0.0 else math.inf
    counts = np.asarray(n, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.where(
            np.asarray(population_mean_distance) > 0.0,
            distance / population_mean_distance * np.sqrt(counts / (counts + 1)),
            np.where(distance == 0.0, 0.0, np.inf),
        )


def few_shot_scores(
    members: NDArray[np.float64], n: int, rng: np.random.Generator, draws: int = _DRAWS
) -> NDArray[np.float64]:
    """Sorted :func:`few_shot_ratio` of a held-out seed member against the mean of n others.

    Exchangeable with a user's new performance whenever the user's class is
    a shifted copy of the population's (a tighter user only lowers the
    false-alarm rate). Needs ``n + 1 <= len(members)``; draws with
    replacement across draws, without within one.
    """
    return np.sort(few_shot_draws(members, n, rng, draws)[0])


def few_shot_draws(
    members: NDArray[np.float64], n: int, rng: np.random.Generator, draws: int = _DRAWS
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """The draws of :func:`few_shot_scores`, unsorted, with each draw's held-out
    member (its row of ``members``)."""
    total = members.shape[0]
    n = min(n, total - 1)
    _, mean_distance = _centre_and_spread(members)
    picks = _draw(rng, draws, total, n + 1)
    drawn = _span_coordinates(members)[picks]
    offset = drawn[:, n] - drawn[:, :n].mean(axis=1)
    distance = np.sqrt(np.einsum("bd,bd->b", offset, offset))
    ratios = few_shot_ratio(distance, np.full(draws, mean_distance), np.full(draws, n))
    return ratios, picks[:, n]


def grouped_few_shot_scores(
    members: NDArray[np.float64],
    groups: NDArray[np.int64],
    n: int,
    rng: np.random.Generator,
    draws: int = _DRAWS,
) -> NDArray[np.float64] | None:
    """Sorted :func:`few_shot_ratio` of a held-out seed member against the mean of n
    others *of its own group* (the same seed subject); None where no group has n + 1.

    The null of a user who enrolled n trials of an ADL is how far their own
    next trial falls from them, not how far another person's falls: pairs
    of different seed subjects (:func:`few_shot_scores`) carry the
    between-subject spread, and set the threshold far beyond where a
    user's own repetitions lie. Exchangeable with a user's new performance
    whenever users repeat an ADL as the seed's subjects repeat it. Every
    (held-out member, n others) combination is scored once when there are
    at most ``draws`` (each score distinct, so the count of scores is the
    honest m of the conformal bound), else ``draws`` are sampled, a group
    chosen in proportion to its held-out choices. The spread D_k is the
    whole class's, as in :func:`few_shot_ratio`.
    """
    found = grouped_few_shot_draws(members, groups, n, rng, draws)
    return None if found is None else np.sort(found[0])


def grouped_few_shot_draws(
    members: NDArray[np.float64],
    groups: NDArray[np.int64],
    n: int,
    rng: np.random.Generator,
    draws: int = _DRAWS,
) -> tuple[NDArray[np.float64], NDArray[np.intp]] | None:
    """The draws of :func:`grouped_few_shot_scores`, unsorted, with each draw's
    held-out member (its row of ``members``); None where no group has n + 1."""
    _, mean_distance = _centre_and_spread(members)
    pools = [np.flatnonzero(groups == g) for g in np.unique(groups)]
    pools = [rows for rows in pools if rows.shape[0] > n]
    if not pools:
        return None
    combinations = sum(rows.shape[0] * math.comb(rows.shape[0] - 1, n) for rows in pools)
    offsets = []
    held_rows: list[int] = []
    if combinations <= draws:
        for rows in pools:
            for position, held in enumerate(rows):
                others = np.delete(rows, position)
                for subset in itertools.combinations(others.tolist(), n):
                    offsets.append(members[held] - members[list(subset)].mean(axis=0))
                    held_rows.append(int(held))
    else:
        weights = np.array([rows.shape[0] * math.comb(rows.shape[0] - 1, n) for rows in pools])
        chosen = rng.choice(len(pools), size=draws, p=weights / weights.sum())
        for index in chosen.tolist():
            picked = rng.choice(pools[index], size=n + 1, replace=False)
            offsets.append(members[picked[n]] - members[picked[:n]].mean(axis=0))
            held_rows.append(int(picked[n]))
    distance = np.linalg.norm(np.asarray(offsets), axis=1)
    m = distance.shape[0]
    ratios = few_shot_ratio(distance, np.full(m, mean_distance), np.full(m, n))
    return ratios, np.asarray(held_rows, dtype=np.intp)


def held_out_range_ratios(
    members: NDArray[np.float64], groups: NDArray[np.int64] | None = None
) -> NDArray[np.float64]:
    """Each member's :func:`normalised_ratio` against its class without it, (N,): without
    its whole group (its seed subject) where ``groups`` names them.

    The population's range of an ADL is judged for a user (who is not in
    the seed) by this ratio against the whole class; a held-out member, or
    with groups a held-out subject's member, is exchangeable with that.
    Where a group leaves fewer than two members, each member is held out
    alone. Needs N >= 3.
    """
    if groups is None:
        return leave_one_out_scores(members)
    ratios = np.empty(members.shape[0])
    for group in np.unique(groups):
        mine = groups == group
        rest = members[~mine]
        if rest.shape[0] < 2:
            return leave_one_out_scores(members)
        centroid, mean_distance = _centre_and_spread(rest)
        distance = np.linalg.norm(members[mine] - centroid, axis=1)
        ratios[mine] = normalised_ratio(distance, mean_distance, rest.shape[0])
    return ratios


def size_bucket(n: int) -> int:
    """The class size whose calibration serves a class of ``n`` members."""
    if n >= LOO_FROM:
        return LOO_FROM
    best = _BUCKETS[0]
    for bucket in _BUCKETS:
        if bucket <= n:
            best = bucket
    return best


def cross_fit(
    members: NDArray[np.float64],
    folds: NDArray[np.intp],
    score: Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]],
) -> NDArray[np.float64]:
    """Cross-fitted calibration scores (n,), sorted: ``score(held, rest)`` of each
    fold's members (``folds[i]`` is member i's fold) against the other folds'.

    A member scored against statistics that include it looks more typical
    than a new performance does; held out, it is exchangeable with one.
    """
    scores = np.empty(members.shape[0])
    for fold in np.unique(folds):
        held = folds == fold
        scores[held] = score(members[held], members[~held])
    return np.sort(scores)


def conformal_thresholds(
    sorted_scores: NDArray[np.float64], alpha_unseen: float, alpha_atypical: float
) -> tuple[float, float]:
    """``(t_unseen, t_atypical)`` from ascending calibration scores."""
    m = sorted_scores.shape[0]

    def order_statistic(alpha: float) -> float:
        rank = math.ceil((1.0 - alpha) * (m + 1))
        return float(sorted_scores[rank - 1]) if 1 <= rank <= m else math.inf

    return order_statistic(alpha_unseen), order_statistic(alpha_atypical)


def p_value(score: Any, sorted_scores: NDArray[np.float64]) -> Any:
    """Conformal p-value: (1 + #{c >= score}) / (m + 1); a float, or an array for an array."""
    m = sorted_scores.shape[0]
    if isinstance(score, np.ndarray):
        return (1 + m - np.searchsorted(sorted_scores, score, side="left")) / (m + 1)
    # Python ints for one score: numpy scalar arithmetic costs more than the search
    return (1 + m - int(sorted_scores.searchsorted(score, side="left"))) / (m + 1)


def leave_one_out_scores(members: NDArray[np.float64]) -> NDArray[np.float64]:
    """Each member's normalised ratio against the class without it, (N,).

    Exact, through the Gram matrix of the centred members: with z_i the
    members minus the full centroid, the centroid without j is
    C + (C - x_j)/(N - 1), so every distance to it follows from z_i.z_j.
    Needs N >= 3.
    """
    n = members.shape[0]
    centred = members - members.mean(axis=0)
    squared_norms = np.einsum("ij,ij->i", centred, centred)
    scores = np.empty(n)
    step = max(1, 4_000_000 // n)
    for start in range(0, n, step):
        stop = min(start + step, n)
        gram = centred @ centred[start:stop].T  # (n, block)
        shift_sq = squared_norms[start:stop] / (n - 1) ** 2
        # ||z_i + z_j/(n-1)||^2 for every i, against held-out j
        to_loo = squared_norms[:, None] + 2.0 * gram / (n - 1) + shift_sq[None, :]
        distances = np.sqrt(np.maximum(to_loo, 0.0))
        distances[np.arange(start, stop), np.arange(stop - start)] = 0.0
        mean_distance = distances.sum(axis=0) / (n - 1)
        held_out = np.sqrt(squared_norms[start:stop]) * n / (n - 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(
                mean_distance > 0.0, held_out / mean_distance, np.where(held_out > 0, np.inf, 0.0)
            )
        scores[start:stop] = ratio * small_sample_factor(n - 1)
    return scores


def centred_gram(members: NDArray[np.float64]) -> NDArray[np.float64]:
    """The Gram matrix (N, N) of the members minus their centroid."""
    centred = members - members.mean(axis=0)
    gram: NDArray[np.float64] = centred @ centred.T
    return gram


def resampled_scores(
    members: NDArray[np.float64],
    n: int,
    rng: np.random.Generator,
    draws: int = _DRAWS,
    gram: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Scores of a held-out member against random classes of ``n`` members.

    Needs ``n + 1 <= len(members)``; returns (draws,) normalised ratios.
    ``gram``, :func:`centred_gram` of ``members``, saves recomputing it
    when one class is calibrated at many sizes.
    """
    if gram is None:
        if members.shape[0] > LOO_MAX:  # bounds the Gram matrix
            members = members[np.sort(rng.choice(members.shape[0], LOO_MAX, replace=False))]
        gram = centred_gram(members)
    total = gram.shape[0]
    picks = _draw(rng, draws, total, n + 1)
    classes, held_out = picks[:, :n], picks[:, n]
    # Every distance from the Gram matrix of the centred members, through
    # ||x - c||^2 = x.x - 2 x.c + c.c: a gather of (n + 1)^2, not (n + 1) dim, per draw.
    within = gram[classes[:, :, None], classes[:, None, :]]  # (draws, n, n)
    row_sums = within.sum(axis=2)
    centroid_sq = row_sums.sum(axis=1) / n**2
    diagonal = np.diagonal(gram)
    member_sq = diagonal[classes] - 2.0 * row_sums / n + centroid_sq[:, None]
    mean_distance = np.sqrt(np.maximum(member_sq, 0.0)).mean(axis=1)
    cross = gram[held_out[:, None], classes].sum(axis=1)
    held_sq = diagonal[held_out] - 2.0 * cross / n + centroid_sq
    distance = np.sqrt(np.maximum(held_sq, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(
            mean_distance > 0, distance / mean_distance, np.where(distance > 0, np.inf, 0.0)
        )
    return ratio * small_sample_factor(n)


def _draw(rng: np.random.Generator, draws: int, total: int, k: int) -> NDArray[np.intp]:
    """``draws`` random ordered samples of k of ``total`` indices, without replacement."""
    keys = rng.random((draws, total))
    if k < total:
        chosen = np.argpartition(keys, k - 1, axis=1)[:, :k]
        keys = np.take_along_axis(keys, chosen, axis=1)
        return np.take_along_axis(chosen, np.argsort(keys, axis=1), axis=1)
    return np.argsort(keys, axis=1)


def _span_coordinates(members: NDArray[np.float64]) -> NDArray[np.float64]:
    """The members' coordinates in their own affine span: every distance kept."""
    total, dim = members.shape
    centred: NDArray[np.float64] = members - members.mean(axis=0)
    if total >= dim:
        return centred
    right = np.linalg.svd(centred, full_matrices=False)[2]
    coordinates: NDArray[np.float64] = centred @ right.T
    return coordinates


def calibration_size(total: int, n: int) -> int:
    """How many scores :func:`population_scores` gives for a seed class of
    ``total`` members calibrating a class of ``n``."""
    return min(total, LOO_MAX) if _leave_one_out(total, size_bucket(n)) else _DRAWS


def _leave_one_out(total: int, bucket: int) -> bool:
    # a large class, or one too small to draw bucket + 1 members from
    return bucket >= LOO_FROM or bucket + 1 > total


def population_scores(
    members: NDArray[np.float64],
    n: int,
    rng: np.random.Generator,
    gram: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Sorted calibration scores for a class of ``n`` members like ``members``
    (``gram``: see :func:`resampled_scores`)."""
    total = members.shape[0]
    bucket = size_bucket(n)
    if _leave_one_out(total, bucket):
        if total > LOO_MAX:
            members = members[np.sort(rng.choice(total, LOO_MAX, replace=False))]
        return np.sort(leave_one_out_scores(members))
    return np.sort(resampled_scores(members, bucket, rng, gram=gram))
