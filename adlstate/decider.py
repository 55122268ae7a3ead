"""Deciding a batch of one user's performances against their profile.

The rule is that of :mod:`adlstate.decision` (stated with its guarantee in
``docs/decisions.md``): r against the thresholds of the nearest class's
calibration, then, beyond t_unseen only, the off-span ratio b. A
:class:`Decider` holds what the rule needs of one population seed under one
:class:`~adlstate.policy.Policy` (each class's t_shape and range), computed
when the seed is loaded; a single observation is a batch of one (under r,
decided by the same functions on Python floats, without the batch's masks
and arrays; ``tests/test_decider.py`` holds the two paths equal, value and
type).

Calibration of class k: the user's own labelled performances of k once
there are ``own_calibration_min`` of them (the last ``calibration_window``),
else the population seed's class k resampled at the size of the user's
class (:mod:`adlstate.calibration` states the guarantee and its
assumption). A seed class of m members gives finite thresholds at level
alpha only when ceil((1 - alpha)(m + 1)) <= m (m >= 19 at alpha = 0.05):
``calibration="auto"`` then pools the scores of every seed class, resampled
at the same size (r is scale-free, so pooled scores are exchangeable with a
new one to the extent the classes share a shape); ``"class"`` never pools,
``"pooled"`` always does.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration
from adlstate.decision import state_codes, unlike_known
from adlstate.nonconformity import class_scores, cross_fitted_scores
from adlstate.observation import DECISION_COLUMNS
from adlstate.policy import Policy
from adlstate.population import (
    SHAPELESS_ERROR,
    Population,
    equal_error_split,
    needs_pool,
    off_span_ratio,
    random_offset_scores,
)
from adlstate.profile import UserProfile

__all__ = ["Decider"]

#: (t_unseen, t_atypical, the calibration's size, whether it is the user's own, its scores)
Thresholds = tuple[float, float, int, bool, NDArray[np.float64]]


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
        # Per population class: (shapeless, D_k, the population's t_unseen).
        self._range: dict[str, tuple[bool, float, float]] = {}
        # With a rule: the thresholds of its calibration per population class (None: pooled).
        self._rule_thresholds: dict[str | None, Thresholds] = {}

    def prepare(self) -> None:
        """Derive each class's t_shape and range from the population's calibration
        (call once the population is calibrated)."""
        alpha = self.policy.alpha_unseen
        population = self.population
        for index, (label, shared) in enumerate(population.classes.items()):
            shape = population.shapes[label]
            if shape is None:
                t_shape, error = math.inf, 1.0
            else:
                # b's law for an offset unrelated to the class (a new ADL's), deterministic
                # in the seed, against its law for a typical one (the cross-fitted scores)
                unrelated = random_offset_scores(
                    shape, np.random.default_rng([population.seed_id, index, 11])
                )
                t_shape, error = equal_error_split(population.b_scores(label), unrelated)
            shapeless = error > SHAPELESS_ERROR
            # where b cannot tell, it does not decide: only the range does
            self.t_shape[label] = math.inf if shapeless else t_shape
            t_population = calibration.conformal_thresholds(
                population.r_scores(label, calibration.size_bucket(shared.count)),
                alpha,
                alpha,
            )[0]
            self._range[label] = (shapeless, shared.statistics()[0], t_population)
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
        key: Any = ("own", len(own)) if personal else ("population", size)
        cached = profile.thresholds.get(label)
        if cached is not None and cached[0] == key:
            return cached[1:]
        if personal:
            scores = np.sort(np.asarray(own[-policy.calibration_window :], dtype=np.float64))
        else:
            scores = self.population.r_scores(label, size)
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
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64], float]:
        """Whether ``vectors`` (N, dim), at ``distances`` from the user's centre of
        ``label``, are unlike that ADL; with their b and t_shape (step 2 of
        :mod:`adlstate.decision`). A class of this user alone is unlike everything."""
        shape = self.population.shapes.get(label)
        off_span = off_span_ratio(vectors - profile.space.centroid(label), shape)
        if label not in self._range:
            return np.ones(vectors.shape[0], dtype=bool), off_span, -math.inf
        shapeless, mean_distance, t_population = self._range[label]
        shared = self.population.classes[label]
        # The population's range around the population's centre: a performance that
        # other people's performances of this ADL cover is this ADL, however far
        # from this user's own centre (then atypical, not unseen).
        from_population = np.linalg.norm(vectors - shared.centroid(), axis=1)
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
        unlike = unlike_known(
            off_span, self.t_shape[label], shapeless, population_ratio, t_population
        )
        return unlike, off_span, self.t_shape[label]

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
        profile's space as it stands.

        Returns one list per column of :data:`~adlstate.observation.DECISION_COLUMNS`
        (state as its code), None where a gated row has no value.
        """
        if means.shape[0] == 1 and self.policy.rule is None:
            return self._decide_one(profile, vectors, float(means[0]))
        return self._decide_rows(profile, vectors, means)

    def _decide_one(
        self, profile: UserProfile, vectors: NDArray[np.float64], mean: float
    ) -> dict[str, list[Any]]:
        """:meth:`_decide_rows` of one row (1, dim) under r, in Python floats: the
        same functions on the same values (their scalar paths, the arithmetic of
        their array paths), without the masks and arrays a batch needs."""
        gate = self.population.gate
        if not mean > gate.m_min:  # gated: non-ADL, code 0, no values
            return {key: [0] if key == "state" else [None] for key in DECISION_COLUMNS}
        score = profile.space.score(vectors[0])
        label, d_min = score.label, score.d_min
        size_key = profile.calibration_key(label, score.n_k)
        ratio = (
            calibration.normalised_ratio(d_min, score.d_k, score.n_k)
            if size_key > 0
            else calibration.few_shot_ratio(d_min, score.d_k, -size_key)
        )
        tu, ta, used, own, calibration_scores = self.thresholds(profile, label, size_key)
        unlike = False
        off_span: float | None = None
        t_shape: float | None = None
        if ratio > tu:  # the second number is only read beyond t_unseen
            far_unlike, far_off_span, t_shape = self._unlike(
                profile, label, vectors, np.array([d_min])
            )
            unlike, off_span = bool(far_unlike[0]), float(far_off_span[0])
        state = int(state_codes(ratio, tu, ta, unlike, bool(mean >= gate.m_max)))
        return {
            "state": [state],
            "label": [None if state == 0 else label],
            "s": [None if math.isnan(score.s) else score.s],
            "d_min": [d_min],
            "d_k": [score.d_k],
            "var_k": [score.var_k],
            "n_k": [score.n_k],
            "score": [ratio],
            "p_value": [calibration.p_value(ratio, calibration_scores)],
            "t_unseen": [tu],
            "t_atypical": [ta],
            "n_calibration": [used],
            "personal": [own],
            "off_span": [off_span],
            "t_shape": [t_shape],
        }

    def _decide_rows(
        self, profile: UserProfile, vectors: NDArray[np.float64], means: NDArray[np.float64]
    ) -> dict[str, list[Any]]:
        """:meth:`decide`, for any batch and rule."""
        gate = self.population.gate
        n = means.shape[0]
        rows = np.flatnonzero(means > gate.m_min)
        if rows.shape[0] == 0:  # all gated: non-ADL, code 0, no values
            return {key: [0] * n if key == "state" else [None] * n for key in DECISION_COLUMNS}
        everyone = rows.shape[0] == n
        kept = vectors if everyone else vectors[rows]
        scores = profile.space.score_many(kept)
        m = rows.shape[0]
        ratio, t_unseen, t_atypical, p_values, size, off_span, t_shape = np.zeros((7, m))
        personal, unlike, read = np.zeros((3, m), dtype=bool)  # read: rows whose b was computed
        label_list = scores.labels.tolist()
        numbering: dict[str, int] = {}
        codes = [numbering.setdefault(x, len(numbering)) for x in label_list]
        single = len(numbering) == 1
        rule = self.policy.rule
        for label, code in numbering.items():
            # One label (a batch of one, a run of one ADL) needs no mask; one row is
            # passed as floats, the calibration functions' scalar path (same arithmetic).
            mask: Any = slice(None) if single else np.equal(codes, code)

            def part(values: NDArray[Any], mask: Any = mask) -> Any:
                return values.item(0) if m == 1 else values[mask]

            if rule is not None:  # the rule's nonconformity, on the rule's calibration
                ratio[mask] = class_scores(
                    rule, kept[mask], self._rule_members(profile, label), label
                )
                # a class of the user's alone takes the pool
                found = self._rule_thresholds.get(label, self._rule_thresholds[None])
                tu, ta, used, own, calibration_scores = found
            else:
                size_key = profile.calibration_key(label, int(scores.n_k[codes.index(code)]))
                ratio[mask] = (
                    calibration.normalised_ratio(
                        part(scores.d_min), part(scores.d_k), part(scores.n_k)
                    )
                    if size_key > 0
                    else calibration.few_shot_ratio(part(scores.d_min), part(scores.d_k), -size_key)
                )
                tu, ta, used, own, calibration_scores = self.thresholds(profile, label, size_key)
            t_unseen[mask], t_atypical[mask], size[mask], personal[mask] = tu, ta, used, own
            p_values[mask] = calibration.p_value(part(ratio), calibration_scores)
            far = ratio > tu
            if not single:
                far &= mask
            if far.any():  # the second number is only read beyond t_unseen
                unlike[far], off_span[far], t_shape[far] = self._unlike(
                    profile, label, kept[far], scores.d_min[far]
                )
                read |= far
        high = (means if everyone else means[rows]) >= gate.m_max
        states = (
            np.array([state_codes(ratio.item(0), tu, ta, unlike.item(0), high.item(0))])
            if m == 1
            else state_codes(ratio, t_unseen, t_atypical, unlike, high)
        )
        values: dict[str, list[Any]] = {
            "state": states.tolist(),
            "label": [
                None if c == 0 else x for c, x in zip(states.tolist(), label_list, strict=True)
            ],
            "s": [None if math.isnan(x) else x for x in scores.s.tolist()],
            "d_min": scores.d_min.tolist(),
            "d_k": scores.d_k.tolist(),
            "var_k": scores.var_k.tolist(),
            "n_k": scores.n_k.tolist(),
            "score": ratio.tolist(),
            "p_value": p_values.tolist(),
            "t_unseen": t_unseen.tolist(),
            "t_atypical": t_atypical.tolist(),
            "n_calibration": size.astype(np.int64).tolist(),
            "personal": personal.tolist(),
            "off_span": [x if r else None for x, r in zip(off_span.tolist(), read, strict=True)],
            "t_shape": [x if r else None for x, r in zip(t_shape.tolist(), read, strict=True)],
        }
        if everyone:
            return values
        columns: dict[str, list[Any]] = {}
        for key, column in values.items():
            # gated: non-ADL, code 0; an object array keeps each value as it is
            scattered = np.full(n, 0 if key == "state" else None, dtype=object)
            scattered[rows] = column
            columns[key] = scattered.tolist()
        return columns
