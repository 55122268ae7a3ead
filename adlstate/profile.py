"""A user's profile: their embedding space, which of its classes are their own, and how
a decided performance changes it.

A user's space starts as the population seed (the paper's "E is initialized
using ADL embeddings from the training dataset") and changes only with the
user's own performances:

* a labelled performance (enrolment, a caregiver's confirmation) joins its
  class whatever its score;
* while the user has no class of their own for k, seen performances nearest
  to k (and the very first one, even if atypical) build it: from its first
  member it is the centre of k in their space (few-shot) with the
  population's spread and shape; at ``personal_min`` members (2 where the
  seed names its subjects, else 5, as in the paper's protocol where each
  user's first five trials per ADL build their space; at least 2, the fewest
  with a spread), once they have a spread of
  their own (:data:`NO_SPREAD`), it replaces the population's class k (and
  goes back to few-shot if copies of one performance swamp that spread);
* a new ADL (labelled, not in the seed) enters their space at
  :data:`~adlstate.policy.NEW_CLASS_MIN` members with a spread of its own, and
  leaves it again if copies of one performance swamp that spread;
* once the class is their own, performances in ``update_on`` states join it;
  non-ADL never enters a space.

The profile is rebuilt from the store's log exactly as it was written (a
reopened store decides bit for bit as the writer did); class statistics are
snapshotted each time a class's count crosses a multiple of
:data:`~adlstate.policy.SNAPSHOT_EVERY`, so reloading does not replay every
member.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration
from adlstate._members import ClassMembers
from adlstate.policy import SNAPSHOT_EVERY, Policy
from adlstate.population import Population
from adlstate.space import EmbeddingSpace
from adlstate.state import STATES, State
from adlstate.store import Store
from adlstate.store.codec import encode_float64

__all__ = ["NO_SPREAD", "UserProfile"]

#: A user's class of a seed ADL whose D_k is at most this fraction of the population's
#: has no spread of its own: copies of one performance (an enrolment sent twice, or
#: one clip encoded twice). As the user's class it would put every other performance
#: far beyond its range, and nothing would join it again; it stays a few-shot centre
#: of one performance (the population's spread standing in). A user's new ADL is held
#: to the seed's typical D_k
#: (:meth:`~adlstate.population.Population.typical_mean_distance`): without a spread
#: it is not in their space (as before its third member), and its performances come
#: out unseen, to be discovered or labelled.
NO_SPREAD = 1e-3


@dataclass
class UserProfile:
    """One user's space and what the decisions need of their history.

    Attributes
    ----------
    own:
        The user's classes (performances that joined each label), loaded
        lazily: a class may be a summary until its members are needed.
    active:
        Labels where the user's class has replaced the population's.
    calibration:
        Per label, the scores of the user's labelled performances against
        their own class, oldest first.
    last_id:
        The newest observation id of the user this profile has seen.
    """

    id: int
    name: str
    population: Population
    policy: Policy
    store: Store
    space: EmbeddingSpace
    last_id: int
    own: dict[str, ClassMembers] = field(default_factory=dict)
    own_last: dict[str, int] = field(default_factory=dict)
    active: set[str] = field(default_factory=set)
    calibration: dict[str, list[float]] = field(default_factory=dict)
    #: The store's data_version when last_id was last checked against the log.
    checked_version: int | None = None
    #: Per label: the calibration key and what the decider derived from it.
    thresholds: dict[str, tuple[Any, ...]] = field(default_factory=dict)
    #: Each class's count when its statistics were last snapshotted (or loaded).
    snapped: dict[str, int] = field(default_factory=dict)

    @classmethod
    def load(
        cls, store: Store, population: Population, policy: Policy, user_id: int, name: str
    ) -> UserProfile:
        """The profile of user ``user_id`` as its log stands (id 0: a user with no log)."""
        space = population.space()
        # The newest id is read first: a commit made meanwhile leaves it behind
        # the log, and the check under the write lock then reloads.
        log = store.user_log(user_id)
        profile = cls(user_id, name, population, policy, store, space, log.last_id)
        snapshots = log.snapshots
        window = policy.habit_window
        for label, count, last in log.classes:
            snapshot = None if window is not None else snapshots.get(label)
            if snapshot is not None and snapshot.n == count and snapshot.last_observation == last:
                own = ClassMembers.from_summary(
                    count, snapshot.centroid, snapshot.mean_distance, snapshot.variance
                )
                profile.snapped[label] = count
            else:
                own = profile._read_members(label)
            profile.own[label] = own
            profile.own_last[label] = last
            profile._maybe_activate(label)
        for label, score in log.labelled:
            profile.calibration.setdefault(label, []).append(score)
        return profile

    def _read_members(self, label: str) -> ClassMembers:
        window = self.policy.habit_window
        _, embeddings = self.store.members(self.id, label, self.population.dim, newest=window)
        own = ClassMembers(self.population.dim, window)
        own.add_many(embeddings.astype(np.float64))
        return own

    def _members(self, label: str) -> ClassMembers:
        """The user's class ``label`` with its members in memory (new if empty)."""
        own = self.own.get(label)
        if own is None:
            own = self.own[label] = ClassMembers(self.population.dim, self.policy.habit_window)
        elif not own.loaded:
            own = self.own[label] = self._read_members(label)
            if label in self.active:
                self.space.put_class(label, own)
        return own

    def members(self, label: str) -> NDArray[np.float64]:
        """A copy of the user's own members of class ``label`` (n, dim), oldest first,
        read from the store if only their summary was in memory."""
        return self._members(label).members()

    def _has_spread(self, own: ClassMembers, shared: ClassMembers | None) -> bool:
        """Whether the user's class ``own`` has a spread of its own: against the
        population's class ``shared`` of a seed ADL, or, for a new ADL (None), against
        how widely the seed's classes typically spread."""
        reference = (
            self.population.typical_mean_distance() if shared is None else shared.statistics()[0]
        )
        return own.statistics()[0] > NO_SPREAD * reference

    def _maybe_activate(self, label: str) -> None:
        """Place class ``label`` in the space as the rule of the module says, from its
        members as they stand (so a reloaded profile places it alike)."""
        own = self.own[label]
        shared = self.population.classes.get(label)
        if label in self.active:
            # a class's spread can fall back to none: its latest members copies of one
            # performance (all of a window, or enough to swamp the rest)
            if self._has_spread(own, shared):
                return
            self.active.discard(label)
            self.thresholds.pop(label, None)
            if shared is None:  # a new ADL has no population's class to stand in
                self.space.remove_class(label)
                return
        elif own.count >= self.policy.class_min(shared is not None) and self._has_spread(
            own, shared
        ):
            self.active.add(label)
            if shared is None:
                self._put_new_adl(label, own)
            else:
                self.space.put_class(label, own)
            self.thresholds.pop(label, None)
            return
        if own.count and shared is not None:
            # Few-shot: the user's first performances place the centre, the
            # population's class still gives the spread and the shape.
            self.space.put_class(
                label, ClassMembers.from_summary(shared.count, own.centroid(), *shared.statistics())
            )

    def _put_new_adl(self, label: str, own: ClassMembers) -> None:
        """Put the user's new ADL ``label`` in the space among their other new ADLs, in
        label order after the seed's classes: a class's place in the space changes the
        last bits of its distances (the search's arithmetic runs over the classes in
        order), so the writer, which activates and removes classes as they come, and a
        reloaded profile, which reads them in the store's order, must place them alike."""
        later = sorted(
            k for k in self.space.labels if k not in self.population.classes and k > label
        )
        for k in later:
            self.space.remove_class(k)
        self.space.put_class(label, own)
        for k in later:
            self.space.put_class(k, self.own[k])

    def calibration_key(self, label: str, n_k: int) -> int:
        """Which calibration serves class ``label`` of the space (of n_k members): the
        size bucket, or -n for a few-shot centre of n own performances (copies of
        one performance, without a spread, are a centre of one)."""
        if label not in self.active:
            own = self.own.get(label)
            if own is not None and own.count:
                if own.count == 1 or not self._has_spread(own, self.population.classes.get(label)):
                    return -1
                return -own.count
        return calibration.size_bucket(n_k)

    def destination(self, state_code: int, label: str | None, given: str | None) -> str | None:
        """The class a decided performance joins (None: it joins none).

        ``label`` is its nearest ADL, ``given`` the label it came with.
        """
        if given is not None:
            return given
        if label is None:
            return None
        state = STATES[state_code]
        policy = self.policy
        if label in self.active:
            return label if state in policy.update_on else None
        own = self.own.get(label)
        if policy.adapt and state is State.SEEN:
            return label
        if policy.adapt and state is State.ATYPICAL and (own is None or own.count == 0):
            # The first performance places a style far from the population; after
            # it, an unusual one must not drag the few-shot centre.
            return label
        return label if state in policy.update_on else None

    def apply(
        self,
        vectors: NDArray[np.float64],
        destinations: list[str | None],
        given: list[str | None],
    ) -> tuple[list[float | None], list[str]]:
        """Add decided rows (N, dim) to the classes they enter, in order.

        ``destinations`` and ``given`` are the rows' "entered" and
        "given_label". Runs of unlabelled rows of one class are added in one
        step. Returns each row's calibration score (a labelled row's score
        against its class before it joined; None otherwise) and the labels
        whose snapshot is due once the rows are stored (:meth:`stored`).
        """
        if len(destinations) == 1:  # observe: no runs to gather
            destination = destinations[0]
            if destination is None:
                return [None], []
            score = None if given[0] is None else self._calibrate(vectors[0], destination)
            return [score], self._join(destination, vectors)
        scores: list[float | None] = [None] * len(destinations)
        due: set[str] = set()
        waiting: dict[str, list[int]] = {}
        for i, destination in enumerate(destinations):
            if destination is None:
                continue
            if given[i] is None:
                waiting.setdefault(destination, []).append(i)
                continue
            if destination in waiting:
                due.update(self._join(destination, vectors[waiting.pop(destination)]))
            scores[i] = self._calibrate(vectors[i], destination)
            due.update(self._join(destination, vectors[i : i + 1]))
        for label, indices in waiting.items():
            due.update(self._join(label, vectors[indices]))
        return scores, sorted(due)

    def _join(self, label: str, rows: NDArray[np.float64]) -> list[str]:
        """Add ``rows`` (n, dim) to class ``label``, in order; ``[label]`` when its
        snapshot falls due."""
        own = self._members(label)
        before = own.count
        needed = self.policy.class_min(label in self.population.classes)
        if label not in self.active and before < needed < before + rows.shape[0]:
            # Activation happens part-way: add up to it, then the rest.
            split = needed - before
            self._add(label, rows[:split])
            self._add(label, rows[split:])
        else:
            self._add(label, rows)
        if own.window is not None:  # a snapshot is of the whole class (adlstate.store.integrity)
            return []
        return [label] if own.count // SNAPSHOT_EVERY > before // SNAPSHOT_EVERY else []

    def stored(self, ids: list[int], destinations: list[str | None]) -> None:
        """Note the ids the applied rows were stored under (the newest member of each class)."""
        for row_id, destination in zip(ids, destinations, strict=True):
            if destination is not None:
                self.own_last[destination] = row_id
        self.last_id = ids[-1]

    def _add(self, label: str, rows: NDArray[np.float64]) -> None:
        if label in self.active:
            self.space.add_trusted(label, rows)
        else:
            self.own[label].update(rows)
        self._maybe_activate(label)

    def _calibrate(self, vector: NDArray[np.float64], label: str) -> float | None:
        """A labelled row's score against its class before it joins, kept as a
        calibration score (None, and nothing kept, while the class is not the user's)."""
        if label not in self.active:
            return None
        own = self.own[label]
        mean_distance, _ = own.statistics()
        distance = float(np.linalg.norm(vector - own.centroid()))
        score = float(calibration.normalised_ratio(distance, mean_distance, own.count))
        self.calibration.setdefault(label, []).append(score)
        return score

    def stale(self) -> list[str]:
        """Labels whose statistics changed since their last snapshot."""
        return [
            label
            for label, own in self.own.items()
            if own.loaded and own.window is None and self.snapped.get(label) != own.count
        ]

    def snapshot(self, label: str) -> dict[str, Any]:
        """The class_stats record of class ``label`` as it stands (and mark it snapped)."""
        own = self.own[label]
        mean_distance, variance = own.statistics()
        self.snapped[label] = own.count
        return {
            "user_id": self.id,
            "label": label,
            "n": own.count,
            "centroid": encode_float64(own.centroid()),
            "mean_distance": mean_distance,
            "variance": variance,
            "last_observation": self.own_last[label],
        }
