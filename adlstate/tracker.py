"""Per-user, online seen / unseen / atypical / non-ADL decisions over a store.

A :class:`Tracker` is a thin facade: it validates input once, holds the lock,
runs each batch in one write transaction of its :class:`~adlstate.store.Store`
and delegates the rest (``docs/architecture.md`` walks one observation):

* :mod:`adlstate.population` -- the seed and its calibration, computed when
  the seed is made and stored with it;
* :mod:`adlstate.decider` -- the decision of a batch against a user's
  profile (the rule of :mod:`adlstate.decision`, stated with its guarantee
  in ``docs/decisions.md``); a single observation is a batch of one;
* :mod:`adlstate.profile` -- a user's space and what a decision does to it;
* :mod:`adlstate.observation` -- what comes back.
"""

from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate import discovery
from adlstate._members import ClassMembers
from adlstate.decider import Decider
from adlstate.discovery import Candidate
from adlstate.errors import (
    AlreadySeededError,
    DimensionMismatchError,
    NotSeededError,
    ParameterError,
    ShapeError,
    StoreError,
    UnknownLabelError,
    UnknownUserError,
)
from adlstate.motion import MotionGate
from adlstate.nonconformity import Nonconformity
from adlstate.observation import DECISION_COLUMNS, Observation, Observations
from adlstate.policy import NEW_CLASS_MIN, Policy
from adlstate.population import Population, group_entries, stored_groups
from adlstate.profile import UserProfile
from adlstate.state import State
from adlstate.store import ConcurrentWriteError, Store, Writer, shown_url
from adlstate.store.codec import CorruptDataError, encode
from adlstate.validation import (
    as_float_array,
    as_stored,
    check_bool,
    check_name,
    check_positive_int,
    check_sequence,
    check_text,
    check_timestamp,
    check_timestamps,
)

__all__ = ["Observation", "Observations", "State", "Tracker"]

#: The stored columns of an observation besides its id, in the order a batch lists them.
_COLUMNS = (
    *DECISION_COLUMNS,
    "user_id",
    "seed_id",
    "ts",
    "embedding",
    "motion",
    "mean_motion",
    "given_label",
    "entered",
    "calibration_score",
)


def _blobs(rows: NDArray[np.float64]) -> list[bytes]:
    """:func:`~adlstate.store.encode` of each row (n, dim), from one conversion."""
    blob = encode(rows)
    if rows.shape[0] == 1:
        return [blob]
    width = 4 * rows.shape[1]  # float32 bytes per row
    return [blob[start : start + width] for start in range(0, len(blob), width)]


class _DeletedUserError(Exception):
    """A cached user was deleted by another connection (retried once)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name


def _small_classes(labels: list[str]) -> dict[str, int]:
    """The classes of ``labels`` with fewer than NEW_CLASS_MIN members, and their sizes."""
    return {label: n for label, n in Counter(labels).items() if n < NEW_CLASS_MIN}


def _timestamps(values: Any, n: int) -> list[float]:
    """UTC epoch seconds of each of ``values`` in the documented range (now for None,
    and for all n when ``values`` is None)."""
    if values is None:
        return [time.time()] * n
    if isinstance(values, np.ndarray) and values.dtype.kind in "iuf" and values.ndim == 1:
        return check_timestamps(values).tolist()  # type: ignore[no-any-return]
    # the list, not ``values``: a generator is spent once read
    return [
        time.time() if value is None else check_timestamp(value, f"timestamps[{i}]")
        for i, value in enumerate(check_sequence(values, "timestamps"))
    ]


class Tracker:
    """Per-user ADL state tracking over a store.

    Each user's space starts as the population seed and changes only with
    that user's own performances (:mod:`adlstate.profile`); each
    performance is decided against it (:mod:`adlstate.decider`) and stored
    with everything it was decided against. The decision and membership
    parameters are kept, validated, as :attr:`policy`
    (:class:`~adlstate.policy.Policy`).

    Parameters
    ----------
    url:
        The store: ``":memory:"``, a path, ``"sqlite:///path.db"`` or a
        PostgreSQL URL (see :class:`~adlstate.store.Store`), or a Store.
    alpha_unseen, alpha_atypical:
        Target rates at which typical performances of known ADLs are
        flagged unseen, and flagged atypical (default 0.05 each).
    personal_min:
        Own members of class k after which the user's class k replaces the
        population's in their space, with the user's own spread (at least
        2, the fewest that have one). Until then the population's spread
        stands in: a user who varies more than the seed's people is flagged
        above alpha, one who varies less has fewer unusual performances
        flagged. None (default): 2 where the seed names its subjects
        (``seed(groups=...)``) and they repeat its ADLs, whose repetitions
        then calibrate a user's class of two; else 5, where draws that mix
        people miss the tail of one person's class of two
        (``docs/decisions.md``, few-shot).
    own_calibration_min, calibration_window:
        The user's own labelled performances of k needed before they
        calibrate k (default 20), and how many of the latest are used (200).
    update_on:
        States whose performances join their nearest class once the user's
        class is their own (default ``("seen",)``). The default keeps
        atypical performances out of the user's habit; that censors the
        class a little (``tests/test_calibration.py`` measures the excess
        false-atypical rate it gives, and that ``("seen", "atypical")``
        removes it).
    adapt:
        Whether seen performances (and a first atypical one) build a user's
        own class while the population's stands in for it (default True).
    register_users:
        When False, observing an unregistered user raises
        :class:`~adlstate.UnknownUserError` (see :meth:`register`).
    synchronous:
        SQLite durability, ``"normal"`` or ``"full"`` (see Store).
    calibration:
        ``"auto"`` (default): a seed class calibrates itself when its scores,
        counted by the members they hold out, can give finite thresholds at
        both alphas, else the scores of all seed classes are pooled;
        ``"class"``: never pool; ``"pooled"``: always pool (see
        :mod:`adlstate.decider`).
    max_resident_users:
        How many users stay in memory (default 1000; None: every user
        touched). The least recently used beyond it are dropped and reloaded
        from the store when next used, deciding exactly as before.
    rule:
        The nonconformity that decides, in place of r (default None: r, see
        ``docs/decisions.md`` for why): a
        :class:`~adlstate.nonconformity.Nonconformity` such as
        ``NearestMembers()``, ``Mahalanobis()`` or ``SubspaceResidual()``.
        Its thresholds are conformal quantiles of its cross-fitted scores on
        the seed (:func:`~adlstate.nonconformity.cross_fitted_scores`),
        computed when the seed is loaded; the second number (b) and the
        gate decide as with r. A user's own labelled performances do not
        calibrate a rule.
    habit_window:
        Keep only the latest ``habit_window`` members of each of a user's
        own classes (default None: every member, a lifetime's habit): the
        centroid (eq. 5), D_k (eq. 8) and var_k are then today's habit,
        exact over the window. Between ``personal_min`` (5 where it is left to
        the seed) and 1024 (each change of a class costs one pass over its
        window). A store written with one window and reopened with another
        (or none) decides on the classes that window gives; the log keeps
        every member either way.
    """

    def __init__(
        self,
        url: str | os.PathLike[str] | Store = ":memory:",
        *,
        alpha_unseen: float = 0.05,
        alpha_atypical: float = 0.05,
        personal_min: int | None = None,
        own_calibration_min: int = 20,
        calibration_window: int = 200,
        update_on: Sequence[str] = ("seen",),
        adapt: bool = True,
        register_users: bool = True,
        synchronous: str = "normal",
        calibration: str = "auto",
        max_resident_users: int | None = 1000,
        rule: Nonconformity | None = None,
        habit_window: int | None = None,
    ) -> None:
        self.policy = Policy.checked(
            alpha_unseen=alpha_unseen,
            alpha_atypical=alpha_atypical,
            personal_min=personal_min,
            own_calibration_min=own_calibration_min,
            calibration_window=calibration_window,
            update_on=update_on,
            adapt=adapt,
            calibration=calibration,
            rule=rule,
            habit_window=habit_window,
        )
        self.register_users = check_bool(register_users, "register_users")
        self.max_resident_users = (
            None
            if max_resident_users is None
            else check_positive_int(max_resident_users, "max_resident_users")
        )
        if isinstance(url, Store) and url.closed:
            raise StoreError(f"The store {url!r} is closed; open a new one.", shown_url(url.url))
        self.store = url if isinstance(url, Store) else Store(url, synchronous=synchronous)
        self._lock = threading.RLock()
        # Least recently used first; beyond max_resident_users the first are
        # dropped, and reloaded from the store (as on reopening) when next used.
        self._users: OrderedDict[str, UserProfile] = OrderedDict()
        self._decider: Decider | None = None
        self._closed = False
        try:
            seed = self.store.latest_seed()
            if seed is not None:
                self._load_population(seed.id)
        except BaseException:
            # a store this tracker opened is closed with it (a caller's is left open);
            # a failure to close must not hide why it could not open
            if not isinstance(url, Store):
                with contextlib.suppress(Exception):
                    self.store.close()
            raise

    @property
    def alpha_unseen(self) -> float:
        """The ``alpha_unseen`` parameter."""
        return self.policy.alpha_unseen

    @property
    def alpha_atypical(self) -> float:
        """The ``alpha_atypical`` parameter."""
        return self.policy.alpha_atypical

    @property
    def personal_min(self) -> int:
        """The ``personal_min`` in force: the one given, or, left to the seed (None),
        2 where the seed names subjects who repeat each class and 5 otherwise (5
        before a seed)."""
        return self.policy.personal_min

    # -- population ---------------------------------------------------------

    @property
    def seed_version(self) -> int | None:
        """The id of the seed in use, None before :meth:`seed`."""
        return None if self._decider is None else self._decider.population.seed_id

    @property
    def gate(self) -> MotionGate:
        """The motion gate fitted at seeding."""
        return self._require_population().gate

    @property
    def labels(self) -> tuple[str, ...]:
        """The population's ADL labels."""
        return tuple(self._require_population().classes)

    def _require_population(self) -> Population:
        return self._require_decider().population

    def _require_decider(self) -> Decider:
        if self._decider is None:
            raise NotSeededError(
                "The tracker has no population seed yet: call Tracker.seed(labels, embeddings, "
                "motions) first."
            )
        return self._decider

    def _load_population(self, seed_id: int) -> None:
        record = self.store.latest_seed()
        assert record is not None
        labels, embeddings, _ = self.store.seed_data(seed_id)
        small = _small_classes(labels)
        if small:
            # seed() refuses such a class: its calibration was never computed
            raise CorruptDataError(
                f"Seed {seed_id} is damaged: every seed class has at least {NEW_CLASS_MIN} "
                f"members; the stored seed has {small}.",
                ("label", f"seed {seed_id}", small),
            )
        wide = embeddings.astype(np.float64)
        keys = np.asarray(labels, dtype=object)
        classes: dict[str, ClassMembers] = {}
        members: dict[str, NDArray[np.float64]] = {}
        for label in dict.fromkeys(labels):
            rows = wide[keys == label]
            shared = ClassMembers(record.dim)
            shared.update(rows)
            shared.frozen = True
            classes[label] = shared
            members[label] = rows
        stored = self.store.calibration(seed_id)
        try:
            by_label = stored_groups(stored, members)
        except ValueError as exc:
            raise StoreError(f"Seed {seed_id} is damaged: {exc}.", seed_id) from None
        population = Population(
            seed_id=seed_id,
            dim=record.dim,
            n_joints=record.n_joints,
            gate=MotionGate(record.m_min, record.m_max),
            classes=classes,
            members=members,
            groups=by_label,
        )
        # a personal_min left to the seed follows whether it names its subjects; the
        # tracker takes the new policy only with the seed, once it has loaded
        policy = self.policy.for_seed(population.names_repetitions())
        decider = Decider(population, policy)
        # Computed once per seed and stored with it; only what is missing (an
        # older store, a larger personal_min) is computed here, never in observe.
        computed = population.calibrate(policy.personal_min, stored)
        if computed:
            self.store.put_calibration(seed_id, computed)
        decider.prepare()
        self.policy = policy
        self._decider = decider
        self._users.clear()

    def seed(
        self,
        labels: Sequence[str],
        embeddings: Any,
        motions: Any,
        *,
        reseed: bool = False,
        gate: MotionGate | None = None,
        note: str = "",
        groups: Sequence[str | int] | None = None,
    ) -> int:
        """Initialise the population space E from training data; returns the seed version.

        ``groups`` names the subject (a str or int) of each seed row: a
        user's few-shot centres (one or two enrolled trials) are then
        calibrated on how far a seed subject's own repetition falls from
        their other trials, not another subject's
        (:func:`adlstate.calibration.grouped_few_shot_scores`), and a
        class of the user's own on the seed subjects' repetitions about
        their own means (:func:`adlstate.population.within_subject`). The
        scores and the subjects (as codes) are stored with the seed. Where
        every class shows two subjects' repetitions (or is one subject's
        alone), a ``personal_min`` left to the seed is 2; a new version that
        names no subjects makes it 5. A subject is a str (not empty) or int.

        Fits the motion gate to ``motions`` (unless ``gate`` is given) and
        the population calibration. Every class needs at least 3 members.
        Seeding a store that has a seed raises unless ``reseed=True``, which
        adds a new version (the old one stays, with the observations
        decided against it); a new version keeps the dimension and joints.

        Raises
        ------
        ShapeError, NonFiniteError, DimensionMismatchError, ParameterError
            Malformed input; nothing is stored.
        """
        with self._lock:
            label_list = [check_name(label, "labels") for label in check_sequence(labels, "labels")]
            check_text(note, "note")
            reseed = check_bool(reseed, "reseed")
            if gate is not None and not isinstance(gate, MotionGate):
                raise ParameterError(
                    f"The 'gate' parameter must be a MotionGate or None; got {gate!r} instead.",
                    gate,
                )
            array = as_float_array(embeddings, "embeddings", ndim=2)
            motion = as_float_array(motions, "motions", ndim=2)
            as_stored(array, "embeddings")
            as_stored(motion, "motions")
            if array.shape[1] < 1 or motion.shape[1] < 1:
                raise ShapeError(
                    "The 'embeddings' and 'motions' parameters need at least one column; got "
                    f"shapes {array.shape} and {motion.shape}.",
                    (array.shape, motion.shape),
                )
            if not (len(label_list) == array.shape[0] == motion.shape[0]) or not label_list:
                raise ShapeError(
                    "The 'labels', 'embeddings' and 'motions' parameters must have the same "
                    f"length >= 1; got {len(label_list)}, {array.shape[0]} and {motion.shape[0]}.",
                    (len(label_list), array.shape[0], motion.shape[0]),
                )
            small = _small_classes(label_list)
            if small:
                raise ParameterError(
                    f"Every seed class needs at least {NEW_CLASS_MIN} members; got {small}.", small
                )
            current = self.store.latest_seed()
            if current is not None:
                if not reseed:
                    raise AlreadySeededError(
                        f"The store already has seed version {current.id}; pass reseed=True to "
                        "add a new version.",
                        current.id,
                    )
                if (current.dim, current.n_joints) != (array.shape[1], motion.shape[1]):
                    raise DimensionMismatchError(
                        f"A new seed must keep the store's dimension {current.dim} and "
                        f"{current.n_joints} joints; got {array.shape[1]} and {motion.shape[1]}.",
                        (array.shape[1], motion.shape[1]),
                    )
            codes = None
            if groups is not None:
                group_list = check_sequence(groups, "groups")
                if len(group_list) != len(label_list) or not all(
                    isinstance(g, str | int | np.integer) and not isinstance(g, bool)
                    for g in group_list
                ):
                    raise ParameterError(
                        "The 'groups' parameter must give a str or int per seed row "
                        f"({len(label_list)}); got {len(group_list)} values "
                        f"({sorted({type(g).__name__ for g in group_list})}).",
                        len(group_list),
                    )
                blank = next(
                    (i for i, g in enumerate(group_list) if isinstance(g, str) and not g.strip()),
                    None,
                )
                if blank is not None:  # a missing name would make one subject of strangers
                    raise ParameterError(
                        f"The 'groups' parameter names no subject at row {blank} "
                        f"({group_list[blank]!r}); a subject is a non-blank str or an int.",
                        blank,
                    )
                numbering: dict[str | int, int] = {}
                codes = np.array([numbering.setdefault(g, len(numbering)) for g in group_list])
            fitted = gate if gate is not None else MotionGate.fit(motion)
            # the subjects go in with the seed: a reopened tracker calibrates with them
            seed_id = self.store.add_seed(
                dim=array.shape[1],
                n_joints=motion.shape[1],
                m_min=fitted.m_min,
                m_max=fitted.m_max,
                labels=label_list,
                embeddings=array,
                motions=motion,
                note=note,
                calibration=None if codes is None else group_entries(label_list, codes),
            )
            # calibrates every class, at every size
            self._load_population(seed_id)
            return seed_id

    # -- users --------------------------------------------------------------

    def register(self, user: str) -> None:
        """Register ``user`` (needed first when ``register_users`` is False)."""
        with self._lock:
            self.store.user_id(user, create=True)

    @property
    def users(self) -> list[str]:
        """Every user the store knows."""
        return sorted(self.store.users())

    def _profile(self, user_id: int, name: str) -> UserProfile:
        return UserProfile.load(self.store, self._require_population(), self.policy, user_id, name)

    def _user(self, name: str, *, create: bool) -> UserProfile:
        user = self._users.get(name) if isinstance(name, str) else None
        if user is not None:
            self._users.move_to_end(name)
            return user
        check_name(name, "user")
        user_id = self.store.user_id(name, create=create and self.register_users)
        user = self._users[name] = self._profile(user_id, name)
        if self.max_resident_users is not None:
            while len(self._users) > self.max_resident_users:
                # Their log is committed: a reload decides as they would have.
                self._users.popitem(last=False)
        return user

    def _check_inputs(
        self, embedding: Any, motion: Any, name: str, motion_name: str, ndim: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        population = self._require_population()
        # as_stored proves finiteness, and more cheaply than as_float_array would
        vectors = as_float_array(embedding, name, ndim=ndim, finite=False)
        if vectors.shape[-1] != population.dim:
            raise DimensionMismatchError(
                f"The {name!r} parameter must have dimension {population.dim} (the seed's); got "
                f"shape {vectors.shape} instead.",
                vectors.shape,
            )
        motions = as_float_array(motion, motion_name, ndim=ndim, finite=False)
        if motions.shape[-1] != population.n_joints:
            raise DimensionMismatchError(
                f"The {motion_name!r} parameter must have {population.n_joints} joints (the "
                f"seed's); got shape {motions.shape} instead.",
                motions.shape,
            )
        stored, stored_motions = as_stored(vectors, name), as_stored(motions, motion_name)
        # minimum.reduce: ndarray.min's arithmetic without its wrapper's overhead
        if stored_motions.size and np.minimum.reduce(stored_motions, axis=None) < 0:
            raise ParameterError(
                f"The {motion_name!r} parameter holds path lengths, which cannot be negative.",
                motion_name,
            )
        return stored, stored_motions

    def _check_label(self, label: Any, name: str = "label") -> str | None:
        return None if label is None else check_name(label, name)

    def activities(self, user: str | None = None) -> list[str]:
        """The ADLs known to the population, and with ``user`` also that
        user's own (a discovered or enrolled new activity), sorted."""
        with self._lock:
            known = set(self._require_population().classes)
            if user is not None:
                known |= set(self._user(user, create=False).own)
            return sorted(known)

    def _check_activities(
        self, names: Sequence[str], given: Sequence[str | None], new_activity: bool
    ) -> None:
        """Refuse a label neither the population nor its user knows, unless
        ``new_activity``: a typo must not become an activity."""
        if check_bool(new_activity, "new_activity"):
            return
        population = self._require_population().classes
        for name, label in zip(names, given, strict=True):
            if label is None or label in population:
                continue
            try:
                own = self._user(name, create=False).own
            except UnknownUserError:
                own = {}
            if label not in own:
                raise UnknownLabelError(
                    f"Unknown ADL {label!r} for user {name!r}; known ADLs: "
                    f"{', '.join(self.activities(name if own else None))}. Pass "
                    "new_activity=True to start a new one.",
                    label,
                )

    def predict(self, user: str, embedding: Any, motion: Any) -> Observation:
        """Decide one performance as :meth:`observe` would, storing nothing.

        The decision is the one :meth:`observe` would return now (same
        code path, same space, same thresholds), like river's
        ``predict_one``; nothing is written and no space changes. A user
        the store does not know is decided against the population space,
        as their first observation would be. The returned observation has
        id 0 (stored ids start at 1), the current time, and joined no class.

        Example
        -------
        >>> from adlstate.simulate import World
        >>> world = World(dim=4, n_adls=2, seed=0)
        >>> tracker = Tracker()
        >>> tracker.seed(*world.seed_set(per_class=20))
        1
        >>> e, m = world.performances("adl_01", 1)
        >>> tracker.predict("ann", e[0], m[0]).label, tracker.users
        ('adl_01', [])
        """
        with self._lock:
            vector, motion_vector = self._check_inputs(embedding, motion, "embedding", "motion", 1)
            try:
                state = self._user(user, create=False)
                if self.store.last_id(state.id) != state.last_id:  # another process wrote
                    state = self._users[user] = self._profile(state.id, user)
            except UnknownUserError:
                # No user row has id 0: the population's space, as a new user starts with.
                state = self._profile(0, user)
            means = self._means(motion_vector[None, :])
            row = {
                key: values[0]
                for key, values in self._require_decider()
                .decide(state, vector[None, :], means)
                .items()
            }
            row.update(ts=time.time(), given_label=None, entered=None, mean_motion=means[0])
            return Observation.from_row(user, 0, row)

    def observe(
        self,
        user: str,
        embedding: Any,
        motion: Any,
        *,
        timestamp: Any = None,
        label: str | None = None,
        new_activity: bool = False,
    ) -> Observation:
        """Decide one performance of ``user`` and store it; durable on return.

        :meth:`observe_many` of a batch of one.

        Parameters
        ----------
        user:
            The user's name (registered on first use unless
            ``register_users`` is False).
        embedding:
            ADL embedding, shape (dim,) of the seed.
        motion:
            Motion vector (per-joint path length), shape (n_joints,).
        timestamp:
            A datetime (naive means UTC) or UTC epoch seconds; now by default.
        label:
            The performance's known ADL (enrolment or confirmation): one of
            :meth:`activities` of ``user``.
        new_activity:
            Allow a ``label`` nobody knows yet: it starts a new ADL of this
            user. Without it such a label raises, so that a typo does not
            become an activity.

        Raises
        ------
        NotSeededError, UnknownUserError, UnknownLabelError, ShapeError,
        DimensionMismatchError, NonFiniteError, ParameterError
            Nothing is stored then.
        """
        with self._lock:
            vector, motion_vector = self._check_inputs(embedding, motion, "embedding", "motion", 1)
            name = check_name(user, "user")
            given = self._check_label(label)
            self._check_activities([name], [given], new_activity)
            when = time.time() if timestamp is None else check_timestamp(timestamp)
            ids, columns = self._transact(
                [name],
                lambda u, w, _: self._insert(
                    u, w, vector[None, :], motion_vector[None, :], [when], [given], final=True
                ),
            )[0]
            return Observation.from_row(name, ids[0], {k: v[0] for k, v in columns.items()})

    def observe_many(
        self,
        user: str | Sequence[str],
        embeddings: Any,
        motions: Any,
        *,
        timestamps: Sequence[Any] | None = None,
        labels: Sequence[str | None] | None = None,
        new_activity: bool = False,
    ) -> Observations:
        """Decide a batch in one transaction.

        The batch is decided against each user's space as it stood when the
        batch began; its performances then update the spaces as
        :meth:`observe` would, in order. ``user`` is one name for the whole
        batch or one per row; ``labels`` and ``new_activity`` are those of
        :meth:`observe`, one label per row.
        """
        with self._lock:
            vectors, motion_vectors = self._check_inputs(
                embeddings, motions, "embeddings", "motions", 2
            )
            n = vectors.shape[0]
            if motion_vectors.shape[0] != n:
                raise ShapeError(
                    f"The 'embeddings' and 'motions' parameters must have the same length; got "
                    f"{n} and {motion_vectors.shape[0]}.",
                    (n, motion_vectors.shape[0]),
                )
            if isinstance(user, str):
                names = [check_name(user, "user")] * n
            else:
                names = [check_name(x, "user") for x in check_sequence(user, "user")]
            given: list[str | None] = (
                [None] * n
                if labels is None
                else [self._check_label(x, "labels") for x in check_sequence(labels, "labels")]
            )
            whens = _timestamps(timestamps, n)
            if not (len(names) == len(given) == len(whens) == n):
                raise ShapeError(
                    "The 'user', 'labels' and 'timestamps' parameters must have one entry per "
                    f"embedding ({n}); got {len(names)}, {len(given)} and {len(whens)}.",
                    (len(names), len(given), len(whens)),
                )
            self._check_activities(names, given, new_activity)
            if n == 0:  # nothing to decide or store
                return Observations(names, [], {column: [] for column in _COLUMNS})
            order: dict[str, list[int]] = {}
            for i, name in enumerate(names):
                order.setdefault(name, []).append(i)
            if len(order) == 1:
                ids, columns = self._transact(
                    names[:1],
                    lambda u, w, _: self._insert(
                        u, w, vectors, motion_vectors, whens, given, final=True
                    ),
                )[0]
                return Observations(names[0], ids, columns)
            all_ids: list[int] = [0] * n
            all_columns: dict[str, list[Any]] = {}
            groups = list(order.values())
            # Every user's rows in one transaction: all of the batch or none of it.
            results = self._transact(
                list(order),
                lambda user, writer, g: self._insert(
                    user,
                    writer,
                    vectors[groups[g]],
                    motion_vectors[groups[g]],
                    [whens[i] for i in groups[g]],
                    [given[i] for i in groups[g]],
                ),
            )
            for indices, (ids, columns) in zip(groups, results, strict=True):
                for i, row_id in zip(indices, ids, strict=True):
                    all_ids[i] = row_id
                for key, values in columns.items():
                    scattered = all_columns.setdefault(key, [None] * n)
                    for i, value in zip(indices, values, strict=True):
                        scattered[i] = value
            return Observations(names, all_ids, all_columns)

    def _transact(
        self,
        names: Sequence[str],
        insert: Callable[[UserProfile, Writer, int], tuple[list[int], dict[str, list[Any]]]],
    ) -> list[tuple[list[int], dict[str, list[Any]]]]:
        """``insert(user, writer, i)`` for each of the distinct ``names``, in one
        write transaction.

        Each user's space is checked against the log first (another process
        may have written for them, or deleted them: a deleted user is looked
        up again, once), and every space is dropped if the transaction fails.
        """
        retried = False
        while True:
            users = [self._user(name, create=True) for name in names]
            try:
                with self.store.writing([user.id for user in users]) as writer:
                    version = writer.data_version()
                    for i, user in enumerate(users):
                        if version is not None and version == user.checked_version:
                            continue
                        if not writer.user_exists(user.id):
                            raise _DeletedUserError(user.name)
                        if writer.last_id(user.id) != user.last_id:
                            # Another process wrote for this user: decide on the log as it is.
                            users[i] = self._users[user.name] = self._profile(user.id, user.name)
                        users[i].checked_version = version
                    results = [insert(user, writer, i) for i, user in enumerate(users)]
            except BaseException as exc:
                # The in-memory spaces may hold rolled-back changes: reload on next use.
                for name in names:
                    self._users.pop(name, None)
                if isinstance(exc, ConcurrentWriteError):
                    continue  # reloaded, the users are checked under their locks this time
                if isinstance(exc, _DeletedUserError):
                    if not retried:
                        retried = True
                        continue
                    raise UnknownUserError(
                        f"User {exc.name!r} was deleted by another connection meanwhile.", exc.name
                    ) from None
                raise
            return results

    def _means(self, motions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Eq. 2 of each row (N, n_joints)."""
        # motions.mean(axis=1)'s arithmetic (the same bits) without its overhead
        return np.add.reduce(motions, axis=1) / motions.shape[1]  # type: ignore[no-any-return]

    def _insert(
        self,
        user: UserProfile,
        writer: Writer,
        vectors: NDArray[np.float64],
        motions: NDArray[np.float64],
        whens: list[float],
        given: list[str | None],
        *,
        final: bool = False,
    ) -> tuple[list[int], dict[str, list[Any]]]:
        """Decide, apply and insert a batch of one user's rows, in a write transaction.

        ``final``: the transaction writes nothing for anyone else. Returns the
        ids and the stored values, one list per column.
        """
        n = vectors.shape[0]
        means = self._means(motions)
        columns = self._require_decider().decide(user, vectors, means)
        destinations = [
            user.destination(state, label, known)
            for state, label, known in zip(columns["state"], columns["label"], given, strict=True)
        ]
        calibration_scores, due = user.apply(vectors, destinations, given)
        # Columns, not a dict per row: the insert binds them zipped, in C.
        columns.update(
            user_id=[user.id] * n,
            seed_id=[user.population.seed_id] * n,
            ts=whens,
            embedding=_blobs(vectors),
            motion=_blobs(motions),
            mean_motion=means.tolist(),
            given_label=given,
            entered=destinations,
            calibration_score=calibration_scores,
        )
        # with no snapshot due, the rows are the transaction's last write
        ids = writer.insert_columns(columns, final=final and not due)
        user.stored(ids, destinations)
        writer.put_stats([user.snapshot(label) for label in due])
        return ids, columns

    # -- discovery ------------------------------------------------------------

    def discover(self, user: str, *, min_size: int = 3, max_groups: int = 10) -> list[Candidate]:
        """Group ``user``'s unseen performances into candidate new ADLs, largest first.

        Only unseen performances that joined no class are considered; see
        :mod:`adlstate.discovery` for the clustering rule.
        """
        with self._lock:
            minimum = check_positive_int(min_size, "min_size", minimum=NEW_CLASS_MIN)
            max_groups = check_positive_int(max_groups, "max_groups")
            state = self._user(user, create=False)
            ids, embeddings = self.store.unseen_pool(state.id, self._require_population().dim)
            if ids.shape[0] < minimum:
                return []
            wide = embeddings.astype(np.float64)
            assignment = discovery.cluster(wide, max_groups=max_groups)
            found = []
            for group in np.unique(assignment):
                rows = np.flatnonzero(assignment == group)
                if rows.shape[0] < minimum:
                    continue
                members = wide[rows]
                centroid = members.mean(axis=0)
                distances = np.linalg.norm(members - centroid, axis=1)
                mean_distance = float(distances.mean())
                nearest_label, nearest_distance = state.space.nearest(centroid)
                found.append(
                    (
                        rows.shape[0],
                        tuple(int(i) for i in ids[rows]),
                        tuple(int(i) for i in ids[rows[np.argsort(distances, kind="stable")[:5]]]),
                        centroid,
                        mean_distance,
                        (
                            nearest_label,
                            nearest_distance / mean_distance if mean_distance else math.inf,
                        ),
                    )
                )
            found.sort(key=lambda item: (-item[0], item[1][0]))
            return [Candidate(i, *item) for i, item in enumerate(found)]

    def name_activity(
        self, user: str, candidate: Candidate, label: str, *, population: bool = False
    ) -> None:
        """Make a discovered candidate the ADL ``label`` of ``user``.

        Its performances join the user's class ``label`` (new, or an existing
        ADL the user performs in their own way); similar performances then
        come out seen. With ``population``, ``label`` must be new, and it
        also joins the population seed, as a new seed version (whose subjects
        are the old version's, if it named them, and the user).
        """
        with self._lock:
            name = check_name(label, "label")
            population = check_bool(population, "population")
            if not isinstance(candidate, Candidate):
                raise ParameterError(
                    f"The 'candidate' parameter must be a Candidate of discover(); got "
                    f"{type(candidate).__name__} {candidate!r}.",
                    candidate,
                )
            state = self._user(user, create=False)
            population_state = self._require_population()
            if population and name in population_state.classes:
                raise ParameterError(
                    f"The population already has an ADL {name!r}; choose a new label.", name
                )
            rows = self.store.rows(candidate.observation_ids)
            if len(rows["id"]) != candidate.size or any(
                user_id != state.id or entered is not None
                for user_id, entered in zip(rows["user_id"], rows["entered"], strict=True)
            ):
                raise ParameterError(
                    f"Candidate {candidate.index} no longer matches {user!r}'s unseen pool; "
                    "run discover() again.",
                    candidate.index,
                )
            with self.store.writing([state.id]) as writer:
                writer.set_entered(rows["id"], name)
            # Rebuilt from the log, in the log's order, exactly as a reopen would.
            self._users.pop(user, None)
            self._user(user, create=False)
            if population:
                labels, embeddings, motions = self.store.seed_data(population_state.seed_id)
                groups = None
                if population_state.groups is not None:
                    # the seed's subjects stay named, the user one more of them
                    codes = {k: iter(v.tolist()) for k, v in population_state.groups.items()}
                    user_code = 1 + max(int(v.max()) for v in population_state.groups.values())
                    groups = [next(codes[k]) for k in labels] + [user_code] * candidate.size
                self.seed(
                    [*labels, *[name] * candidate.size],
                    np.concatenate([embeddings, rows["embedding"]]),
                    np.concatenate([motions, rows["motion"]]),
                    reseed=True,
                    gate=population_state.gate,
                    note=f"added {name!r} from {user!r}'s discovered candidate",
                    groups=groups,
                )

    # -- reading --------------------------------------------------------------

    def history(self, user: str) -> Observations:
        """``user``'s observations, oldest first (by timestamp, then id)."""
        with self._lock:
            columns = self.store.history(self.store.user_id(user))
            return Observations(user, columns["id"], columns)

    def activity_table(self, user: str | None = None) -> list[dict[str, Any]]:
        """One record per ADL the store knows, sorted: ``adl``, its members in the
        population seed (``population``); with ``user`` also the user's own
        performances of it (``own``) and where their space takes it from
        (``space``: ``"population"`` until they have enough of their own, then
        ``"own"``; ``"none"`` for an ADL the seed lacks that is not yet in their space:
        fewer than three performances, or copies of one). Raises
        :class:`~adlstate.UnknownUserError` for an unknown user.
        """
        with self._lock:
            population: dict[str, int] = {}
            if self._decider is not None:
                population = {k: c.count for k, c in self._decider.population.classes.items()}
            own: dict[str, int] = {}
            active: set[str] | None = None
            if user is not None:
                user_id = self.store.user_id(check_name(user, "user"))
                own = {label: count for label, count, _ in self.store.class_counts(user_id)}
                if self._decider is not None:
                    # the profile's own say: a class of copies of one performance is not
                    # the user's, however many there are
                    active = self._user(user, create=False).active
            rows: list[dict[str, Any]] = []
            for name in sorted(set(population) | set(own)):
                row: dict[str, Any] = {"adl": name, "population": population.get(name, 0)}
                if user is not None:
                    theirs = (
                        name in active
                        if active is not None
                        else own.get(name, 0) >= self.policy.class_min(name in population)
                    )
                    space = "own" if theirs else "population" if name in population else "none"
                    row.update(user=user, own=own.get(name, 0), space=space)
                rows.append(row)
            return rows

    def trend(self, users: str | Sequence[str] | None = None, **options: Any) -> Any:
        """:func:`adlstate.trends.trend` over this tracker's store."""
        from adlstate import trends

        if users is not None:
            if isinstance(users, str):
                check_name(users, "users")
            else:
                users = [check_name(name, "users") for name in check_sequence(users, "users")]
        with self._lock:
            return trends.trend(self.store, users, **options)

    def close(self) -> None:
        """Snapshot every loaded user's classes and close the store; closing again
        does nothing (as for a file)."""
        with self._lock:
            if self._closed:
                return
            self.flush()
            self.store.close()
            self._closed = True

    def delete_user(self, user: str) -> int:
        """Erase ``user`` and all their data, atomically; returns observations removed."""
        check_name(user, "user")
        with self._lock:
            self._users.pop(user, None)
            return self.store.delete_user(user)

    def flush(self) -> None:
        """Snapshot the class statistics of every resident user (done on close).

        Only classes changed since their last snapshot are written, all in
        one transaction.
        """
        with self._lock:
            stale = [(user, label) for user in self._users.values() for label in user.stale()]
            if not stale:
                return
            existing = set(self.store.users().values())
            # users deleted through the store meanwhile are left out
            rows = [user.snapshot(label) for user, label in stale if user.id in existing]
            if rows:
                with self.store.writing(sorted({row["user_id"] for row in rows})) as writer:
                    writer.put_stats(rows)

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Tracker({self.store!r}, seed_version={self.seed_version})"
