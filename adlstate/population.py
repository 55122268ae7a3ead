"""The population: the seed's classes, their shapes and their calibration.

Everything the decision needs of the population seed is computed here once,
when the seed is made (or loaded), and never inside ``observe``:

* each seed class's members and shared :class:`ClassMembers`;
* each class's *shape*: the Ledoit-Wolf shrunk covariance, as its leading
  eigenvectors and eigenvalues (:class:`ClassShape`), which says along which
  directions the ADL varies;
* the calibration scores of both numbers the decision calibrates here
  (:mod:`adlstate.decision`): the distance ratio r at every class size a
  user's class can have (few-shot sizes included), and the off-span ratio b
  (the lean's split, and b's, are read off these laws by
  :class:`adlstate.decider.Decider`).

The shape statistic b (:func:`off_span_ratio`) is the mean squared whitened
offset in the class's low-variance directions over the same in its
high-variance directions. A performance of the ADL, however far out along
the ADL's own directions of variation, keeps b typical: a push shaped like
the class's covariance grows both parts alike. An offset in a direction the
class does not vary in (a new ADL, a blend of two) grows the low part only.
b is scale-free and does not depend on how many performances the centre was
estimated from (the offset of a new performance from the mean of n others
has covariance (1 + 1/n) times the class's, the same shape), so one set of
calibration scores serves every user and every class size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration
from adlstate._members import ClassMembers
from adlstate.motion import MotionGate
from adlstate.space import EmbeddingSpace

__all__ = [
    "ClassShape",
    "Population",
    "directions_towards",
    "equal_error_split",
    "fit_shape",
    "group_entries",
    "lean_towards",
    "ledoit_wolf_shrinkage",
    "nearest_others",
    "noise_edge",
    "off_span_ratio",
    "other_class_offsets",
    "random_offset_scores",
    "shape_scores",
    "stored_groups",
    "within_subject",
]

#: (kind: "r", "b", "p", "o" or "g", see :meth:`Population.calibrate`; a class label or
#: None for the pool; a size key).
CalibrationKey = tuple[str, str | None, int]

#: Folds of the cross-fitted shape calibration. Ten, not three: a shape fitted on
#: fewer members is shrunk harder (Ledoit-Wolf), which lowers b, so scores from a
#: two-thirds fit sat below those of the full fit a performance is judged by
#: (up to 21% of typical b beyond the 95% point of b, measured on seed classes
#: of 42-52 members in 128-256 dimensions; 6-11% with ten folds).
SHAPE_FOLDS = 10

#: The size key of b's stored calibration scores: the revision of the rule that
#: marks a shape's own directions (:func:`fit_shape`), so that a store calibrated
#: under an earlier rule computes (and stores) b's scores again instead of reading
#: scores of another statistic. 0: above the mean variance; 1: and beyond the
#: noise edge (:func:`noise_edge`).
SHAPE_REVISION = 1

#: Random offset directions per class from which b's law for a new ADL is read (and
#: about as many offsets towards the other classes, for one resembling known ADLs).
RANDOM_OFFSETS = 512

#: b's law for an offset towards another known ADL is read off this many of the
#: class's nearest other classes (by the distance between centres): a new ADL that
#: resembles known ones lies nearest to them, and with every class weighing alike, a
#: confusable neighbour among many unrelated classes would weigh next to nothing.
NEAREST_OTHERS = 4

#: Above this equal error of b's split (:func:`equal_error_split`) b cannot tell a
#: performance out along the class's own directions from a new ADL's offset (0.5 for
#: an isotropic class), and the decision falls back on the population's range; above
#: it for the lean's split, the lean does not decide.
SHAPELESS_ERROR = 0.25


@dataclass(frozen=True)
class ClassShape:
    """A class's shrunk covariance, ``V diag(values) V' + floor (I - V V')``.

    ``vectors`` (dim, r) are orthonormal, ``values`` (r,) their variances,
    ``floor`` the variance of every direction outside them; ``high`` (r,)
    marks the class's own directions: variance above the mean (trace / dim)
    and sample variance beyond the noise edge (:func:`noise_edge`).
    """

    vectors: NDArray[np.float64]
    values: NDArray[np.float64]
    floor: float
    high: NDArray[np.bool_]

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[0])


def ledoit_wolf_shrinkage(centred: NDArray[np.float64]) -> float:
    """The Ledoit-Wolf (2004) shrinkage intensity of centred rows (n, dim), in [0, 1].

    ``Sigma_l = (1 - l) S + l tr(S)/dim I`` with S = X'X / n. Computed from
    the Gram matrix, so it costs O(n^2 dim), not O(dim^2 n).
    """
    n, dim = centred.shape
    gram = centred @ centred.T
    sq_norms = np.diag(gram)
    s_frobenius_sq = float((gram * gram).sum()) / n**2  # ||S||_F^2
    mu = float(sq_norms.sum()) / n / dim
    delta = s_frobenius_sq - dim * mu**2  # ||S - mu I||_F^2
    beta = (float((sq_norms**2).sum()) - n * s_frobenius_sq) / n**2
    if delta <= 0.0:
        return 1.0
    return float(min(max(beta, 0.0), delta) / delta)


def within_subject(
    members: NDArray[np.float64], groups: NDArray[np.int64]
) -> NDArray[np.float64] | None:
    """Each member's offset from its own subject's mean, (n', dim), for the n'
    members of subjects with at least two.

    An offset from the mean of a subject's n_s members (itself included) is
    scaled by ``sqrt(n_s / (n_s - 1))``, so that every row has the spread of
    one repetition about that person's own centre, whatever n_s. None where
    fewer than two subjects repeat.
    """
    subjects, counts = np.unique(groups, return_counts=True)
    repeated = subjects[counts >= 2]
    if repeated.shape[0] < 2:
        return None
    rows = []
    for subject in repeated:
        own = members[groups == subject]
        n = own.shape[0]
        rows.append((own - own.mean(axis=0)) * math.sqrt(n / (n - 1)))
    return np.concatenate(rows)


def fit_shape(members: NDArray[np.float64]) -> ClassShape | None:
    """The :class:`ClassShape` of ``members`` (n, dim), n >= 2; None with no spread."""
    centred = members - members.mean(axis=0)
    n, dim = centred.shape
    mu = float(np.einsum("ij,ij->", centred, centred)) / n / dim
    if not mu > 0.0:
        return None
    shrinkage = ledoit_wolf_shrinkage(centred)
    # eigenvectors of S from the smaller of X'X and XX'
    if n < dim:
        values, left = np.linalg.eigh(centred @ centred.T / n)
        keep = values > 1e-12 * values.max()
        values, left = values[keep], left[:, keep]
        vectors = centred.T @ left / np.sqrt(values * n)
    else:
        values, vectors = np.linalg.eigh(centred.T @ centred / n)
    order = np.argsort(values)[::-1]
    values, vectors = values[order], vectors[:, order]
    # a floor above zero: a direction no member varies in is rare, not impossible
    floor = max(shrinkage, 1e-3) * mu
    shrunk = (1.0 - shrinkage) * values + floor
    # The class's own directions: above the mean variance, and beyond what sampling
    # noise alone gives n members (a low-rank class's floor spreads its sample
    # eigenvalues above the mean when n is not much larger than dim, and those
    # directions, marked high, made b blind to offsets off the class's span).
    high = (shrunk > mu * (1.0 + 1e-9)) & (values > noise_edge(values, dim, n))
    if not high.any():
        high[0] = True
    return ClassShape(np.ascontiguousarray(vectors), shrunk, floor, high)


def noise_edge(values: NDArray[np.float64], dim: int, n: int) -> float:
    """The largest sample eigenvalue that noise alone gives n members in ``dim``
    dimensions: the Marchenko-Pastur upper edge ``sigma^2 (1 + sqrt(dim / (n - 1)))^2``.

    ``values`` are the sample covariance's non-zero eigenvalues (any order; the
    others are 0). sigma^2, the variance of the directions that are noise, is
    the mean eigenvalue of those below the edge, found by fixed point from the
    mean of all (each step can only move eigenvalues above the edge, so at most
    ``len(values)`` steps). With no spread the edge is 0.

    One direction of variance 50 over three of 1, from 101 members: the edge
    lies at (1 + sqrt(4 / 100))^2 = 1.44 times the noise's variance of 1.

    >>> round(noise_edge(np.array([50.0, 1.0, 1.0, 1.0]), dim=4, n=101), 3)
    1.44
    """
    factor = (1.0 + math.sqrt(dim / max(n - 1, 1))) ** 2
    signal = np.zeros(values.shape[0], dtype=bool)
    edge = float(values.sum()) / dim * factor
    for _ in range(values.shape[0]):
        found = values > edge
        if (found == signal).all() or found.sum() >= dim:
            break
        signal = found
        # the rest summed directly: the total less the signal would cancel
        edge = float(values[~signal].sum()) / (dim - int(signal.sum())) * factor
    return edge


def off_span_ratio(offsets: NDArray[np.float64], shape: ClassShape | None) -> NDArray[np.float64]:
    """b of offsets (N, dim) from a class centre: low-variance over high-variance energy.

    Whitened by the shape, the mean squared coordinate in the directions not
    marked ``shape.high`` (those outside ``shape.vectors`` included) divided
    by the mean squared coordinate in the ``high`` ones (the class's own).
    Scale-free; +inf for a class without a shape (no spread).
    """
    if shape is None:
        return np.full(offsets.shape[0], np.inf)
    projected = offsets @ shape.vectors  # (N, r)
    whitened_sq = projected * projected / shape.values
    total_sq = np.einsum("ij,ij->i", offsets, offsets)
    outside_sq = np.maximum(total_sq - np.einsum("ij,ij->i", projected, projected), 0.0)
    n_high = int(shape.high.sum())
    high = whitened_sq[:, shape.high].sum(axis=1) / n_high
    low = whitened_sq[:, ~shape.high].sum(axis=1)
    n_low = shape.values.shape[0] - n_high
    outside = shape.dim - shape.values.shape[0]
    if outside:
        low = low + outside_sq / shape.floor
        n_low += outside
    if n_low == 0:  # every direction above the mean: nothing to compare
        return np.ones(offsets.shape[0])
    low = low / n_low
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio: NDArray[np.float64] = np.where(high > 0.0, low / high, np.inf)
    return ratio


def random_offset_scores(
    shape: ClassShape | None, rng: np.random.Generator, count: int = RANDOM_OFFSETS
) -> NDArray[np.float64]:
    """b of ``count`` offsets in uniformly random directions, (count,), sorted: what a
    new ADL's offset, unrelated to the class's own variation, does to b.

    b is scale-free, so the offsets' length does not matter. All +inf for a
    class without a shape.
    """
    if shape is None:
        return np.full(count, np.inf)
    return np.sort(off_span_ratio(rng.standard_normal((count, shape.dim)), shape))


def other_class_offsets(
    centre: NDArray[np.float64],
    others: Sequence[NDArray[np.float64]],
    rng: np.random.Generator,
    count: int = RANDOM_OFFSETS,
) -> NDArray[np.float64]:
    """Offsets from ``centre`` (dim,) towards the seed's other classes, (m, dim): what
    an offset towards another activity looks like, the kind a new ADL that
    resembles known ones (a blend of two) makes.

    ``others`` holds each other class's members (n_j, dim); each class gives
    ``ceil(count / len(others))`` of them, drawn without replacement (with,
    from a class of fewer), so that every activity weighs alike, whatever
    its size in the seed. Random directions (:func:`random_offset_scores`)
    stand for a new ADL unrelated to every known one; these for one that
    resembles known ones. An encoder trained to tell activities apart
    places them all in a few shared directions, and a class varies mostly
    towards the others (its confusions): there an offset towards another
    activity lies along the class's own directions, and b cannot tell it
    from a typical one. Empty (0, dim) without other classes.
    """
    if not others:
        return np.empty((0, centre.shape[0]))
    each = -(-count // len(others))
    drawn = np.concatenate(
        [
            members[rng.choice(members.shape[0], each, replace=members.shape[0] < each)]
            for members in others
        ]
    )
    return drawn - centre


def nearest_others(centre: NDArray[np.float64], other_centres: NDArray[np.float64]) -> list[int]:
    """The indices of the :data:`NEAREST_OTHERS` rows of ``other_centres`` (m, dim)
    nearest to ``centre`` (dim,), in their order in ``other_centres`` (all m where
    there are no more); ties broken by order."""
    distances = np.linalg.norm(other_centres - centre, axis=1)
    nearest = np.argsort(distances, kind="stable")[:NEAREST_OTHERS]
    return sorted(int(i) for i in nearest)


def directions_towards(
    centre: NDArray[np.float64], other_centres: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Unit directions (m, dim) from ``centre`` (dim,) to each of ``other_centres``
    (m, dim); a zero row where a centre coincides with ``centre``."""
    towards = other_centres - centre
    norms = np.linalg.norm(towards, axis=1, keepdims=True)
    units: NDArray[np.float64] = np.divide(
        towards, norms, out=np.zeros_like(towards), where=norms > 0.0
    )
    return units


def lean_towards(
    offsets: NDArray[np.float64], directions: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The lean of offsets (N, dim) from a class centre towards the other known ADLs:
    the largest cosine between an offset and the unit ``directions`` (m, dim) from
    the centre to the other classes' centres, (N,), in [-1, 1].

    A blend of this ADL with another lies on the segment between their
    centres, so its offset points at the other's centre (a lean near 1),
    however much of it lies along this ADL's own directions of variation,
    where b cannot tell it from an unusual performance. An unusual
    performance is pushed along the ADL's own directions, which point at no
    other ADL in particular. Scale-free; 0 for a zero offset; -inf for every
    offset with no other class (it leans towards nothing).
    """
    if directions.shape[0] == 0:
        return np.full(offsets.shape[0], -np.inf)
    norms = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
    largest = (offsets @ directions.T).max(axis=1)
    lean: NDArray[np.float64] = np.divide(
        largest, norms, out=np.zeros_like(largest), where=norms > 0.0
    )
    return lean


def equal_error_split(
    typical: NDArray[np.float64],
    alternative: NDArray[np.float64],
    *more: NDArray[np.float64],
    middle: bool = False,
) -> tuple[float, float]:
    """The threshold t of a statistic that is larger under ``alternative`` than under
    ``typical`` minimising the larger of the two errors, P_typical(x > t) and
    P_alternative(x <= t), over the two samples (each sorted ascending, non-empty);
    with that error. With ``more`` alternatives (sorted; an empty one is ignored),
    the largest of every alternative's error and the typical one is minimised.

    The error is 0 for samples that do not overlap (t is then the largest
    typical value) and about 0.5 for samples of one law. Of equal errors the
    smallest t is taken, so the result is deterministic. ``middle`` takes the
    midpoint between it and the next larger value of any sample instead (the
    errors are the same in between): where the samples do not overlap, a
    margin from both, not the largest typical value of a small sample.
    """
    alternatives = [alternative, *(sample for sample in more if sample.shape[0])]
    candidates = np.concatenate([typical, *alternatives])
    n = typical.shape[0]
    false_alternative = (n - np.searchsorted(typical, candidates, side="right")) / n
    worse = false_alternative
    for sample in alternatives:
        false_typical = np.searchsorted(sample, candidates, side="right") / sample.shape[0]
        worse = np.maximum(worse, false_typical)
    best = np.flatnonzero(worse == worse.min())
    chosen = best[np.argmin(candidates[best])]
    split = float(candidates[chosen])
    if middle:
        above = candidates[candidates > split]
        if above.shape[0]:
            following = float(above.min())
            halfway = (split + following) / 2.0
            # strictly between the two (adjacent floats round onto the next value)
            if split < halfway < following:
                split = halfway
    return split, float(worse[chosen])


def shape_scores(members: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
    """Cross-fitted b of every member, (n,): shape and centre fitted on the other folds.

    Needs n >= 3. Sorted ascending.
    """
    n = members.shape[0]
    return calibration.cross_fit(
        members,
        rng.permutation(n) % min(SHAPE_FOLDS, n),
        lambda held, rest: off_span_ratio(held - rest.mean(axis=0), fit_shape(rest)),
    )


@dataclass
class Population:
    """The seed of one version and everything computed from it at seeding.

    ``scores[("r", label, size)]`` are sorted calibration scores of r for a
    user's class ``label`` of ``size`` members (``size`` a bucket of
    :func:`adlstate.calibration.size_bucket`, or ``-n`` for a few-shot
    centre of n < ``personal_min`` own performances, see
    :func:`adlstate.calibration.few_shot_scores`, or, where :attr:`groups`
    names each member's subject, within subjects:
    :func:`adlstate.calibration.grouped_few_shot_scores`); ``scores[("b", label,
    SHAPE_REVISION)]`` those of b. Where :attr:`groups` is given,
    ``scores[("o", label, size)]`` serve a class of the user's own
    (:meth:`_own_class_scores`); the groups themselves are stored with the
    seed (:func:`group_entries`, read back by :func:`stored_groups`). Label
    None is the pool of every class.
    """

    seed_id: int
    dim: int
    n_joints: int
    gate: MotionGate
    classes: dict[str, ClassMembers]
    members: dict[str, NDArray[np.float64]]
    #: Whether a class whose own scores number m uses them (else the pool).
    calibrates_itself: Callable[[int], bool] = field(default=lambda m: True)
    shapes: dict[str, ClassShape | None] = field(default_factory=dict)
    #: Per class, the seed subject (an integer code) of each member, when the seed
    #: named them: few-shot centres and a user's own classes are then calibrated
    #: within subjects.
    groups: dict[str, NDArray[np.int64]] | None = None
    scores: dict[CalibrationKey, NDArray[np.float64]] = field(default_factory=dict)
    _space: EmbeddingSpace | None = field(default=None, init=False, repr=False, compare=False)
    _typical: float | None = field(default=None, init=False, repr=False, compare=False)

    def typical_mean_distance(self) -> float:
        """The median over the seed's classes of their D_k (eq. 8; embedding units): how
        far a performance of an ADL typically lies from its class's centre, the scale
        against which a user's new ADL has a spread of its own or none."""
        if self._typical is None:
            self._typical = float(np.median([c.statistics()[0] for c in self.classes.values()]))
        return self._typical

    def space(self) -> EmbeddingSpace:
        """A new space of the population's classes (shared, frozen), in seed order:
        where every user's space starts. A copy of one built once per seed, the
        same bits as building it again."""
        if self._space is None:
            self._space = EmbeddingSpace(self.dim)
            for label, shared in self.classes.items():
                self._space.put_class(label, shared)
        return self._space.copy()

    def sizes(self, personal_min: int) -> list[int]:
        """The calibration keys' sizes a tracker with ``personal_min`` can ask for."""
        few = [-n for n in range(1, personal_min)]
        # from 2 members on: a user's class of a seed ADL is their own from personal_min
        # (at least 2), a new ADL's from 3
        buckets = sorted({calibration.size_bucket(n) for n in range(2, calibration.LOO_FROM + 1)})
        populations = sorted({calibration.size_bucket(c.count) for c in self.classes.values()})
        return few + sorted(set(buckets) | set(populations))

    def calibrate(
        self, personal_min: int, stored: Mapping[CalibrationKey, NDArray[np.float64]] | None = None
    ) -> dict[CalibrationKey, NDArray[np.float64]]:
        """Fit the shapes and fill :attr:`scores`: from ``stored`` where it has them, else
        computed (deterministic in the seed id). Returns what was computed, to store."""
        self.scores.update(stored or {})
        computed: dict[CalibrationKey, NDArray[np.float64]] = {}
        labels = list(self.members)
        grams: dict[str, NDArray[np.float64]] = {}
        reaches: dict[tuple[str, bool], NDArray[np.float64]] = {}
        for size in self.sizes(personal_min):
            # r's scores stored without the range of their draws (a store calibrated
            # before them, perhaps with groups not given now) are kept as they are:
            # step 2 keeps its two tests apart there, and decides as it did
            if ("r", None, size) in self.scores:
                continue
            parts, ranges = [], []
            for index, label in enumerate(labels):
                rng = np.random.default_rng([self.seed_id, index, size + 1000])
                members = self.members[label]
                if size < 0:
                    groups = None if self.groups is None else self.groups[label]
                    found = (
                        None
                        if groups is None
                        else calibration.grouped_few_shot_draws(members, groups, -size, rng)
                    )
                    if found is None:
                        groups = None
                        found = calibration.few_shot_draws(members, -size, rng)
                    ratios, held = found
                    order = np.argsort(ratios, kind="stable")
                    part = ratios[order]
                    # the held-out member's ratio to the population's range, draw by draw
                    # in the order of r's scores: the joint law of the two numbers
                    key = (label, groups is not None)
                    if key not in reaches:
                        reaches[key] = calibration.held_out_range_ratios(members, groups)
                    reach = reaches[key][held[order]]
                    ranges.append(reach)
                    computed[("p", label, size)] = reach
                else:
                    if label not in grams and members.shape[0] <= calibration.LOO_MAX:
                        grams[label] = calibration.centred_gram(members)
                    part = calibration.population_scores(members, size, rng, grams.get(label))
                parts.append(part)
                computed[("r", label, size)] = part
            together = np.concatenate(parts)
            order = np.argsort(together, kind="stable")
            computed[("r", None, size)] = together[order]
            if size < 0:
                computed[("p", None, size)] = np.concatenate(ranges)[order]
        if self.groups is not None:
            computed.update(self._own_class_scores(personal_min))
        for label in labels:
            self.shapes[label] = fit_shape(self.members[label])
        if ("b", None, SHAPE_REVISION) not in self.scores:
            pooled = []
            for index, label in enumerate(labels):
                rng = np.random.default_rng([self.seed_id, index, 7])
                part = shape_scores(self.members[label], rng)
                pooled.append(part)
                computed[("b", label, SHAPE_REVISION)] = part
            computed[("b", None, SHAPE_REVISION)] = np.sort(np.concatenate(pooled))
        self.scores.update(computed)
        return computed

    def _own_class_scores(self, personal_min: int) -> dict[CalibrationKey, NDArray[np.float64]]:
        """r's scores for a class of the user's own, within subjects: a repetition
        against a class of n other repetitions (:func:`within_subject`), at every
        size a user's own class can have; keys ("o", label, size). A class in
        which fewer than two subjects repeat has none. Only sizes not stored are
        computed."""
        assert self.groups is not None
        computed: dict[CalibrationKey, NDArray[np.float64]] = {}
        sizes = sorted({size for size in self.sizes(personal_min) if size >= 2})
        for index, (label, members) in enumerate(self.members.items()):
            missing = [size for size in sizes if ("o", label, size) not in self.scores]
            offsets = within_subject(members, self.groups[label]) if missing else None
            if offsets is None or offsets.shape[0] < 3:
                continue
            gram = (
                calibration.centred_gram(offsets)
                if offsets.shape[0] <= calibration.LOO_MAX
                else None
            )
            for size in missing:
                rng = np.random.default_rng([self.seed_id, index, size + 2000])
                computed[("o", label, size)] = calibration.population_scores(
                    offsets, size, rng, gram
                )
        return computed

    def r_scores(self, label: str, size: int, own_class: bool = False) -> NDArray[np.float64]:
        """The calibration of r for ``label`` at key ``size``: its own scores where
        :attr:`calibrates_itself` accepts them, else the pool of every seed class.

        ``own_class``: for a class of the user's own (their performances alone),
        the class's within-subject scores where the seed named its subjects
        (:meth:`_own_class_scores`) and :attr:`calibrates_itself` accepts them;
        otherwise, as for the population's class, which mixes people, draws
        that mix them too.
        """
        if own_class:
            within = self.scores.get(("o", label, size))
            if within is not None and self._enough(label, within, repetitions=True):
                return within
        own = self.scores.get(("r", label, size))  # None for a class of one user alone
        if own is not None and self._enough(label, own):
            return own
        return self.scores[("r", None, size)]

    def _enough(self, label: str, scores: NDArray[np.float64], repetitions: bool = False) -> bool:
        """Whether class ``label``'s own ``scores`` calibrate it: judged on the
        performances they hold out (the class's members; ``repetitions``: those of
        its subjects who repeat it), not on their count. Resampled draws number
        hundreds, but a seed class of a few members shows few distinct held-out
        performances, and r's tail at a small class (the user's, of two or three)
        lies beyond what they show."""
        held_out = self.repeating(label) if repetitions else self.classes[label].count
        return self.calibrates_itself(min(scores.shape[0], held_out))

    def repeating(self, label: str) -> int:
        """The members of class ``label`` whose subject performed it at least twice
        (0 where the seed names no subjects)."""
        if self.groups is None:
            return 0
        _, counts = np.unique(self.groups[label], return_counts=True)
        return int(counts[counts >= 2].sum())

    def names_repetitions(self) -> bool:
        """Whether the seed names its subjects so that every class shows repetitions:
        two subjects who performed it at least twice each, or one subject alone
        (whose draws are their own repetitions, as for an ADL a user added), and
        some class two. Then a user's class of two is calibrated on a subject's
        own repetitions (``personal_min`` 2 by default); else on draws that mix
        people."""
        if self.groups is None:
            return False
        # per class, how often each of its subjects performed it
        counts = [np.unique(codes, return_counts=True)[1] for codes in self.groups.values()]
        return all(
            (c.size == 1 and c[0] >= 2) or np.count_nonzero(c >= 2) >= 2 for c in counts
        ) and any(c.size >= 2 for c in counts)

    def range_scores(self, label: str, size: int) -> NDArray[np.float64] | None:
        """For a few-shot key ``size`` (< 0): the ratio to the population's range of the
        held-out performance of each of :meth:`r_scores`'s draws, in their order
        (None for other keys, or a calibration stored without them)."""
        own = self.scores.get(("r", label, size))
        if own is not None and self._enough(label, own):
            return self.scores.get(("p", label, size))
        return self.scores.get(("p", None, size))

    def b_scores(self, label: str) -> NDArray[np.float64]:
        """The calibration of b for ``label`` (its own, or the pool, as for r)."""
        own = self.scores[("b", label, SHAPE_REVISION)]
        pooled = self.scores[("b", None, SHAPE_REVISION)]
        return own if self.calibrates_itself(own.shape[0]) else pooled


def group_entries(
    labels: list[str], codes: NDArray[np.int64]
) -> dict[CalibrationKey, NDArray[np.float64]]:
    """The seed's subjects (one code per row, in the order of ``labels``) as the
    calibration entries :func:`stored_groups` reads: ("g", label, 0), the codes of
    the class's members in seed order."""
    keys = np.asarray(labels, dtype=object)
    return {
        ("g", label, 0): codes[keys == label].astype(np.float64) for label in dict.fromkeys(labels)
    }


def stored_groups(
    stored: Mapping[CalibrationKey, NDArray[np.float64]], members: Mapping[str, NDArray[np.float64]]
) -> dict[str, NDArray[np.int64]] | None:
    """The seed's subjects by class, as :func:`group_entries` gave them to the store
    (keys ("g", label, 0)); None where the seed named none. Raises ValueError
    naming the class whose stored subjects do not match its members."""
    if not any(key[0] == "g" for key in stored):
        return None
    groups = {}
    for label, rows in members.items():
        codes = stored.get(("g", label, 0))
        if (
            codes is None
            or codes.shape != (rows.shape[0],)
            or not (np.abs(codes) < 2**53).all()  # NaN and infinity fail too
            or not (codes == np.round(codes)).all()
        ):
            raise ValueError(
                f"the stored subjects of seed class {label!r} do not match its "
                f"{rows.shape[0]} members"
            )
        groups[label] = codes.astype(np.int64)
    return groups


def needs_pool(m: int, alpha: float) -> bool:
    """Whether m scores give no finite conformal threshold at level ``alpha``."""
    return math.ceil((1.0 - alpha) * (m + 1)) > m
