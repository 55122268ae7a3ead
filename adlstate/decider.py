"""Deciding a batch of one user's performances against their profile.

The rule is that of :mod:`adlstate.decision` (stated with its guarantee in
``docs/decisions.md``): r against the thresholds of the nearest class's
calibration, then, beyond t_unseen only, the off-span ratio b and the lean
towards another ADL. A :class:`Decider` holds what the rule needs of one
population seed under one :class:`~adlstate.policy.Policy` (each class's
t_shape, t_lean, directions to the other classes and range), computed
when the seed is loaded; a single observation is a batch of one (its
rows go through the scalar paths of the same functions: Python floats, the
same arithmetic; ``tests/test_decider.py`` holds a row alone equal to its
row of a batch, value and type).

Calibration of class k: the user's own labelled performances of k once
there are ``own_calibration_min`` of them (the last ``calibration_window``),
else the population seed's class k resampled at the size of the user's
class (:mod:`adlstate.calibration` states the guarantee and its
assumption); for a class of the user's own, where the seed named its
subjects, resampled from the seed subjects' repetitions about their own
means (:meth:`~adlstate.population.Population.r_scores`). A seed class
of m members gives finite thresholds at level alpha only when
ceil((1 - alpha)(m + 1)) <= m (m >= 19 at alpha = 0.05):
``calibration="auto"`` then pools the scores of every seed class, resampled
at the same size (r is scale-free, so pooled scores are exchangeable with a
new one to the extent the classes share a shape); ``"class"`` never pools,
``"pooled"`` always does.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration
from adlstate.decision import joint_scale, state_codes, unlike_known
from adlstate.nonconformity import class_scores, cross_fitted_scores
from adlstate.observation import DECISION_COLUMNS
from adlstate.policy import Policy
from adlstate.population import (
    SHAPELESS_ERROR,
    Population,
    directions_towards,
    equal_error_split,
    lean_towards,
    nearest_others,
    needs_pool,
    off_span_ratio,
    other_class_offsets,
    random_offset_scores,
)
from adlstate.profile import UserProfile
from adlstate.space import Scores

__all__ = ["Decider"]

#: (t_unseen, t_atypical, the calibration's size, whether it is the user's own, its scores)
Thresholds = tuple[float, float, int, bool, NDArray[np.float64]]
#: The columns decided per nearest class; the rest come from the space's scores.
_GROUP_COLUMNS = tuple(
    key for key in DECISION_COLUMNS if key not in ("label", "s", "d_min", "d_k", "var_k", "n_k")
)


def _take_scores(scores: Scores, rows: NDArray[np.intp]) -> Scores:
    """The scores of ``rows`` of a batch."""
    return Scores(
        scores.labels[rows],
        scores.d_min[rows],
        scores.d_k[rows],
        scores.var_k[rows],
        scores.n_k[rows],
        scores.s[rows],
    )


def _first(values: NDArray[Any]) -> Any:
    return values.item(0)


def _whole(values: NDArray[Any]) -> NDArray[Any]:
    return values


def _alone(value: Any) -> list[Any]:
    return [value]


def _as_list(values: NDArray[Any]) -> list[Any]:
    return values.tolist()  # type: ignore[no-any-return]


class Decider:
    """The decision rule for one population seed and one policy."""

    def __init__(self, population: Population, policy: Policy) -> None:
        self.population = population
        self.policy = policy
        alpha = min(policy.alpha_unseen, policy.alpha_atypical)
        population.calibrates_itself = lambda m: (
            policy.calibration == "class"
            or (policy.calibration == "auto" and not needs_pool(m, alpha))
        )
        #: Per population class, the threshold of b above which a performance is off its span.
        self.t_shape: dict[str, float] = {}
        #: Per population class, the lean towards another ADL above which a performance is
        #: unlike it (+inf where the lean cannot tell).
        self.t_lean: dict[str, float] = {}
        # Per population class: unit directions (K - 1, dim) to the other classes' centres.
        self._towards: dict[str, NDArray[np.float64]] = {}
        # Per population class: (shapeless, D_k, the population's t_unseen).
        self._range: dict[str, tuple[bool, float, float]] = {}
        # Per (population class without a shape, few-shot key): the factor on both thresholds
        # of step 2 that makes the pair a test at alpha_unseen (decision.joint_scale).
        self._joint: dict[tuple[str, int], float] = {}
        # With a rule: the thresholds of its calibration per population class (None: pooled).
        self._rule_thresholds: dict[str | None, Thresholds] = {}

    def prepare(self) -> None:
        """Derive each class's t_shape, t_lean, directions to the other classes and
        range from the population's calibration (call once the population is
        calibrated)."""
        alpha = self.policy.alpha_unseen
        population = self.population
        centres = {label: shared.centroid() for label, shared in population.classes.items()}
        for index, (label, shared) in enumerate(population.classes.items()):
            shape = population.shapes[label]
            others = [other for other in population.classes if other != label]
            other_centres = np.array([centres[other] for other in others]).reshape(
                len(others), population.dim
            )
            # offsets towards the nearest other known ADLs, deterministic in the seed: the
            # law of a blend's offset, for b and for the lean
            towards = other_class_offsets(
                centres[label],
                [
                    population.members[others[i]]
                    for i in nearest_others(centres[label], other_centres)
                ],
                np.random.default_rng([population.seed_id, index, 13]),
            )
            if shape is None:
                t_shape, error = math.inf, 1.0
            else:
                # b's law for an offset unrelated to the class (a new ADL's) and for one
                # towards a nearby known ADL, against its law for a typical one (the
                # cross-fitted scores)
                unrelated = random_offset_scores(
                    shape, np.random.default_rng([population.seed_id, index, 11])
                )
                t_shape, error = equal_error_split(
                    population.b_scores(label), unrelated, np.sort(off_span_ratio(towards, shape))
                )
            shapeless = error > SHAPELESS_ERROR
            # where b cannot tell, it does not decide: only the range does
            self.t_shape[label] = math.inf if shapeless else t_shape
            self._towards[label] = directions_towards(centres[label], other_centres)
            t_lean = math.inf
            if others:
                # the lean's law for the class's own members against one towards another
                # ADL; where the two overlap (a class varying mostly towards a neighbour)
                # it does not decide
                typical = np.sort(
                    lean_towards(population.members[label] - centres[label], self._towards[label])
                )
                found, lean_error = equal_error_split(
                    typical, np.sort(lean_towards(towards, self._towards[label])), middle=True
                )
                if lean_error <= SHAPELESS_ERROR:
                    t_lean = found
            self.t_lean[label] = t_lean
            t_population = calibration.conformal_thresholds(
                population.r_scores(label, calibration.size_bucket(shared.count)),
                alpha,
                alpha,
            )[0]
            self._range[label] = (shapeless, shared.statistics()[0], t_population)
            if shapeless:
                few_shot = [size for size in population.sizes(self.policy.personal_min) if size < 0]
                for size in few_shot:
                    reaches = population.range_scores(label, size)
                    if reaches is None:
                        continue
                    ratios = population.r_scores(label, size)
                    t_unseen = calibration.conformal_thresholds(ratios, alpha, alpha)[0]
                    self._joint[(label, size)] = joint_scale(
                        ratios, reaches, t_unseen, t_population, alpha
                    )
        rule = self.policy.rule
        if rule is not None:
            parts = {
                label: cross_fitted_scores(rule, members, label=label)
                for label, members in self.population.members.items()
            }
            pooled = np.sort(np.concatenate(list(parts.values())))
            chosen: dict[str | None, NDArray[np.float64]] = {
                label: part if self.population.calibrates_itself(part.shape[0]) else pooled
                for label, part in parts.items()
            }
            chosen[None] = pooled
            policy = self.policy
            for key, scores in chosen.items():
                tu, ta = calibration.conformal_thresholds(
                    scores, policy.alpha_unseen, policy.alpha_atypical
                )
                self._rule_thresholds[key] = (tu, ta, scores.shape[0], False, scores)

    def thresholds(self, profile: UserProfile, label: str, size: int) -> Thresholds:
        """The thresholds of class ``label`` of ``profile`` at calibration key ``size``
        (see :meth:`UserProfile.calibration_key`), cached in the profile."""
        policy = self.policy
        own = profile.calibration.get(label, [])
        personal = len(own) >= policy.own_calibration_min
        own_class = label in profile.active
        key: Any = ("own", len(own)) if personal else ("population", size, own_class)
        cached = profile.thresholds.get(label)
        if cached is not None and cached[0] == key:
            return cached[1:]
        if personal:
            scores = np.sort(np.asarray(own[-policy.calibration_window :], dtype=np.float64))
        else:
            scores = self.population.r_scores(label, size, own_class)
        t_unseen, t_atypical = calibration.conformal_thresholds(
            scores, policy.alpha_unseen, policy.alpha_atypical
        )
        found: Thresholds = (t_unseen, t_atypical, scores.shape[0], personal, scores)
        profile.thresholds[label] = (key, *found)
        return found

    def _unlike(
        self,
        profile: UserProfile,
        label: str,
        vectors: NDArray[np.float64],
        distances: NDArray[np.float64],
        scale: float = 1.0,
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64], float, NDArray[np.float64] | None, float]:
        """Whether ``vectors`` (N, dim), at ``distances`` from the user's centre of
        ``label``, are unlike that ADL; with their b and t_shape, their lean and
        t_lean (step 2 of :mod:`adlstate.decision`), the population's range at
        ``scale`` times its threshold. A class of this user alone is unlike
        everything (its lean None: it has no population's directions)."""
        shape = self.population.shapes.get(label)
        offsets = vectors - profile.space.centroid(label)
        off_span = off_span_ratio(offsets, shape)
        if label not in self._range:
            return np.ones(vectors.shape[0], dtype=bool), off_span, -math.inf, None, math.inf
        shapeless, mean_distance, t_population = self._range[label]
        shared = self.population.classes[label]
        # From the user's centre (a blend of their own habits) and from the population's
        # (whose offsets t_lean was read off): a performance that points at another ADL
        # only from the user's centre lies towards other people's habit of this ADL.
        from_centre = vectors - shared.centroid()
        lean = np.minimum(
            lean_towards(offsets, self._towards[label]),
            lean_towards(from_centre, self._towards[label]),
        )
        # The population's range around the population's centre: a performance that
        # other people's performances of this ADL cover is this ADL, however far
        # from this user's own centre (then atypical, not unseen).
        from_population = np.linalg.norm(from_centre, axis=1)
        population_ratio = calibration.normalised_ratio(
            from_population, mean_distance, shared.count
        )
        own = profile.own.get(label)
        if label in profile.active and own is not None:
            # Around the centre of a class of the user's own as well, at the population's
            # spread: their habit, as widely as people vary. (Around a few-shot centre
            # this is r itself, which already takes the population's spread there.)
            population_ratio = np.minimum(
                population_ratio,
                calibration.few_shot_ratio(distances, mean_distance, own.count),
            )
        t_lean = self.t_lean[label]
        unlike = unlike_known(
            off_span,
            self.t_shape[label],
            shapeless,
            population_ratio,
            scale * t_population,
            lean,
            t_lean,
        )
        return unlike, off_span, self.t_shape[label], lean, t_lean

    def _rule_members(self, profile: UserProfile, label: str) -> NDArray[np.float64]:
        """The members the rule scores class ``label`` of the profile's space by: the
        user's own once the class is theirs; the population's, moved to the user's
        few-shot centre while it stands in (as r takes the user's centre and the
        population's spread)."""
        seed = self.population.members.get(label)
        if seed is None or label in profile.active:
            return profile.members(label)
        own = profile.own.get(label)
        if own is not None and own.count:
            return seed + (own.centroid() - self.population.classes[label].centroid())
        return seed

    def decide(
        self, profile: UserProfile, vectors: NDArray[np.float64], means: NDArray[np.float64]
    ) -> dict[str, list[Any]]:
        """Decide rows ``vectors`` (N, dim) of mean motion ``means`` (N,) against the
        profile's space as it stands; a single observation is a batch of one.

        Returns one list per column of :data:`~adlstate.observation.DECISION_COLUMNS`
        (state as its code), None where a gated row has no value.
        """
        gate = self.population.gate
        n = means.shape[0]
        passed = means > gate.m_min
        m = int(np.count_nonzero(passed))
        if m == 0:  # all gated: non-ADL, code 0, no values
            return {key: [0] * n if key == "state" else [None] * n for key in DECISION_COLUMNS}
        everyone = m == n
        rows = None if everyone else np.flatnonzero(passed)
        # Every row is scored and the gated ones' scores dropped: gathering the
        # passed rows would copy the batch (N, dim) for a few rows saved.
        every = profile.space.score_many(vectors)
        scores = every if rows is None else _take_scores(every, rows)
        high = (means if rows is None else means[rows]) >= gate.m_max
        label_list: list[str] = scores.labels.tolist()
        values: dict[str, list[Any]] = {
            "state": [],
            "label": label_list,
            "s": [None if math.isnan(x) else x for x in scores.s.tolist()],
            "d_min": scores.d_min.tolist(),
            "d_k": scores.d_k.tolist(),
            "var_k": scores.var_k.tolist(),
            "n_k": scores.n_k.tolist(),
        }
        groups: dict[str, list[int]] = {}
        for row, label in enumerate(label_list):
            groups.setdefault(label, []).append(row)
        if len(groups) == 1:  # a batch of one, a run of one ADL: no gathering
            values.update(
                self._decide_class(
                    profile,
                    label_list[0],
                    vectors,
                    rows,
                    scores.d_min,
                    scores.d_k,
                    scores.n_k,
                    high,
                )
            )
        else:
            # object arrays: each group's values scattered in C, kept as they are
            gathered = {key: np.empty(m, dtype=object) for key in _GROUP_COLUMNS}
            for label, group in groups.items():
                positions = np.array(group, dtype=np.intp)
                decided = self._decide_class(
                    profile,
                    label,
                    vectors,
                    positions if rows is None else rows[positions],
                    scores.d_min[positions],
                    scores.d_k[positions],
                    scores.n_k[positions],
                    high[positions],
                )
                for key, column in decided.items():
                    gathered[key][positions] = column
            values.update({key: column.tolist() for key, column in gathered.items()})
        # the nearest ADL is no label of a performance unlike any ADL (code 0)
        values["label"] = [
            None if c == 0 else x for c, x in zip(values["state"], label_list, strict=True)
        ]
        if rows is None:
            return {key: values[key] for key in DECISION_COLUMNS}
        columns: dict[str, list[Any]] = {}
        for key in DECISION_COLUMNS:
            # gated: non-ADL, code 0; an object array keeps each value as it is
            scattered = np.full(n, 0 if key == "state" else None, dtype=object)
            scattered[rows] = values[key]
            columns[key] = scattered.tolist()
        return columns

    def _decide_class(
        self,
        profile: UserProfile,
        label: str,
        vectors: NDArray[np.float64],
        rows: NDArray[np.intp] | None,
        distances: NDArray[np.float64],
        spreads: NDArray[np.float64],
        counts: NDArray[np.int64],
        high: NDArray[np.bool_],
    ) -> dict[str, list[Any]]:
        """Steps 2-4 for the g rows ``rows`` of ``vectors`` (N, dim; None: all of
        them) whose nearest class is ``label``, at ``distances`` (D_min) from it,
        of D_k ``spreads`` and ``counts`` members, ``high`` where M >= M_max; the
        columns of :data:`_GROUP_COLUMNS`. The rows are gathered only where a
        step reads them (beyond t_unseen, or a rule's score).

        One row goes through the functions' scalar paths (Python floats: the
        same arithmetic as their array paths, at a tenth of the cost of numpy's
        calls on arrays of one).
        """
        g = distances.shape[0]
        take: Callable[[NDArray[Any]], Any] = _first if g == 1 else _whole
        listed: Callable[[Any], list[Any]] = _alone if g == 1 else _as_list
        d_min = take(distances)
        rule = self.policy.rule
        if rule is not None:  # the rule's nonconformity, on the rule's calibration
            group = vectors if rows is None else vectors[rows]
            ratio = take(class_scores(rule, group, self._rule_members(profile, label), label))
            # a class of the user's alone takes the pool
            found = self._rule_thresholds.get(label, self._rule_thresholds[None])
            joint_key: tuple[str, int] | None = None
        else:
            size_key = profile.calibration_key(label, counts.item(0))
            ratio = (
                calibration.normalised_ratio(d_min, take(spreads), take(counts))
                if size_key > 0
                else calibration.few_shot_ratio(d_min, take(spreads), -size_key)
            )
            found = self.thresholds(profile, label, size_key)
            joint_key = (label, size_key)
        tu, ta, used, own, calibration_scores = found
        # a few-shot centre of a class without a shape: both tests of step 2 at once
        # at level alpha_unseen (decision.joint_scale), not each alone
        scale = 1.0 if joint_key is None or own else self._joint.get(joint_key, 1.0)
        tu = scale * tu
        far = ratio > tu
        far_rows: list[int] = ([0] if far else []) if g == 1 else np.flatnonzero(far).tolist()
        unlike = np.zeros(g, dtype=bool)
        off_span: list[Any] = [None] * g
        t_shape: list[Any] = [None] * g
        lean: list[Any] = [None] * g
        t_lean: list[Any] = [None] * g
        if far_rows:  # the second number and the lean are only read beyond t_unseen
            far_vectors = vectors[far_rows if rows is None else rows[far_rows]]
            found_unlike, found_off_span, shape_threshold, found_lean, lean_threshold = (
                self._unlike(profile, label, far_vectors, distances[far_rows], scale)
            )
            unlike[far_rows] = found_unlike
            for row, value in zip(far_rows, found_off_span.tolist(), strict=True):
                off_span[row], t_shape[row] = value, shape_threshold
            if found_lean is not None:
                for row, value in zip(far_rows, found_lean.tolist(), strict=True):
                    lean[row], t_lean[row] = value, lean_threshold
        states = state_codes(ratio, tu, ta, take(unlike), take(high))
        columns = (
            listed(states),
            listed(ratio),
            listed(calibration.p_value(ratio, calibration_scores)),
            [tu] * g,
            [ta] * g,
            [used] * g,
            [own] * g,
            off_span,
            t_shape,
            lean,
            t_lean,
        )
        return dict(zip(_GROUP_COLUMNS, columns, strict=True))
