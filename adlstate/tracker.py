"""Per-user, online seen / unseen / atypical / non-ADL decisions.

A :class:`Tracker` keeps one embedding space per user over a
:class:`~adlstate.store.Store`. Each user's space starts as the population
seed (the paper's "E is initialized using ADL embeddings from the training
dataset") and changes only with that user's own observations.

The decision for one performance (:mod:`adlstate.decision`, stated with
its guarantee in ``docs/decisions.md``) uses two numbers against the
nearest class k of the user's space: r, how unusual the performance is
for this user, and b, whether it is unusual along the ADL's own directions
of variation (atypical) or off them (unseen). Both are calibrated on the
population seed when it is made (:mod:`adlstate.population`), so that
typical performances are flagged unseen at rate <= alpha_unseen and
atypical at rate <= alpha_atypical, with equal alphas and before a user
has a class of their own.

Two caveats, both measured in ``tests/test_calibration.py``. The default
``update_on=("seen",)`` keeps atypical performances out of the user's
habit; that censors the class a little (its spread shrinks), and the
false-atypical rate of styled users came out at 6.5% for
alpha_atypical = 0.05 over 40 random worlds. ``update_on=("seen", "atypical")`` removes the
censoring and the excess. And the population calibration is exact only in
the limit of a large seed: with about 50 seed members per class the excess
was about 1 point, with 200 or more none was measurable.

What each decision does to the user's space (the defaults; see the
``update_on`` and ``adapt`` parameters):

* a labelled performance (``label=``: enrolment, a caregiver's
  confirmation) joins class ``label`` whatever its score;
* seen joins its nearest class; atypical and unseen are stored but move no
  centroid; non-ADL never enters a space;
* while the user has no class of their own for k, seen performances (and
  the very first one, even if atypical) nearest to k join the user's own
  class k: a user whose style differs from the population is adapted to,
  not flagged forever. From its first member the user's class k is the
  centre of k in their space (few-shot), with the population's spread and
  shape; once it has ``personal_min`` members (5, as in the paper's
  protocol where each user's first five trials per ADL build their space),
  it replaces the population's class k in that user's space.

Calibration of class k: the user's own labelled performances of k once
there are ``own_calibration_min`` of them (the last
``calibration_window``), else the population seed's class k resampled at
the size of the user's class (:mod:`adlstate.calibration` states the
guarantee and its assumption).

A seed class of m members gives m leave-one-out scores, and m scores give
a finite threshold at level alpha only when ceil((1 - alpha)(m + 1)) <= m,
that is m >= 19 at alpha = 0.05: a class of 12 (a real data set's two
trials by six subjects) could never flag anything. ``calibration="auto"``
(the default) then pools the scores of every seed class, resampled at the
same size: r is scale-free, so the pooled scores are exchangeable with a
new one to the extent the classes share a shape, an assumption the
per-class calibration does not need. ``"class"`` never pools (such classes
then flag nothing); ``"pooled"`` always does.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from enum import StrEnum
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from adlstate import calibration, discovery
from adlstate._members import ClassMembers
from adlstate._validation import (
    as_float_array,
    as_stored,
    check_choice,
    check_name,
    check_positive_int,
    check_probability,
    check_sequence,
    check_text,
    check_timestamp,
    check_timestamps,
)
from adlstate.decision import state_codes, unlike_known
from adlstate.discovery import Candidate
from adlstate.errors import (
    DimensionMismatchError,
    NotSeededError,
    ParameterError,
    ShapeError,
    UnknownLabelError,
    UnknownUserError,
)
from adlstate.motion import MotionGate
from adlstate.population import Population, needs_pool, off_span_ratio, random_offset_ratio
from adlstate.space import EmbeddingSpace
from adlstate.store import ConcurrentWriteError, Store, Writer, decode, encode
from adlstate.store.schema import observations as observations_table

__all__ = ["Observation", "Observations", "State", "Tracker"]

_CALIBRATIONS = ("auto", "class", "pooled")
#: A class the seed does not know becomes scorable at this many members.
NEW_CLASS_MIN = 3
#: A user's class statistics are snapshotted every this many new members.
SNAPSHOT_EVERY = 64


class State(StrEnum):
    """The four decisions."""

    NON_ADL = "non_adl"
    SEEN = "seen"
    UNSEEN = "unseen"
    ATYPICAL = "atypical"


_CODES = {State.NON_ADL: 0, State.SEEN: 1, State.UNSEEN: 2, State.ATYPICAL: 3}
_STATES = list(_CODES)


#: The values a decision adds to its stored row, in the order _decide_many lists them.
_DECISION_KEYS = (
    "state",
    "label",
    "s",
    "d_min",
    "d_k",
    "var_k",
    "n_k",
    "score",
    "p_value",
    "t_unseen",
    "t_atypical",
    "n_calibration",
    "personal",
    "off_span",
    "t_shape",
)


#: What a write transaction hands back besides ids: a row, or columns.
_Stored = TypeVar("_Stored")

#: A gated (non-ADL) decision: no values.
_GATED = dict.fromkeys(_DECISION_KEYS)


def _blobs(rows: NDArray[np.float64]) -> list[bytes]:
    """:func:`~adlstate.store.encode` of each row (n, dim), from one conversion."""
    blob = encode(rows)
    width = 4 * rows.shape[1]  # float32 bytes per row
    return [blob[start : start + width] for start in range(0, len(blob), width)]


@dataclass(frozen=True)
class Observation:
    """One decided performance, as stored.

    Attributes
    ----------
    id:
        Persistent id in the store.
    user, timestamp:
        Whose, and when (UTC).
    state:
        The decision.
    label:
        The nearest known ADL (None for non-ADL).
    given_label:
        The label given with the observation, if any.
    entered:
        The user's class it joined, if any.
    s, d_min, d_k, var_k, n_k:
        The paper's S (eq. 6), D_min (eq. 7), D_k (eq. 8), var_k and the
        class size, against the nearest class (None for gated non-ADL).
    score, p_value:
        The calibrated nonconformity r and its conformal p-value.
    t_unseen, t_atypical, n_calibration, personal:
        The thresholds used, the calibration sample size, and whether the
        calibration was the user's own (else the population's).
    off_span, t_shape:
        The off-span ratio b of the performance against the user's centre
        of its nearest ADL, and the threshold above which it is unlike
        that ADL (:mod:`adlstate.decision`); None where r <= t_unseen, as
        b is then not needed.
    mean_motion:
        Eq. 2, in the motion vector's unit.
    """

    id: int
    user: str
    timestamp: datetime
    state: State
    label: str | None
    given_label: str | None
    entered: str | None
    s: float | None
    d_min: float | None
    d_k: float | None
    var_k: float | None
    n_k: int | None
    score: float | None
    p_value: float | None
    t_unseen: float | None
    t_atypical: float | None
    n_calibration: int | None
    personal: bool | None
    mean_motion: float
    off_span: float | None = None
    t_shape: float | None = None

    def explain(self) -> str:
        """One sentence on why the decision came out as it did."""
        if self.score is None:
            return f"{self.state.value}: mean motion {self.mean_motion:.3g} is at or below M_min"
        where = "the user's own" if self.personal else "the population's"
        text = (
            f"{self.state.value}: nearest ADL {self.label!r} at r = {self.score:.3g} "
            f"(p = {self.p_value:.3g}); atypical above {self.t_atypical:.3g}, unseen above "
            f"{self.t_unseen:.3g}, from {self.n_calibration} of {where} typical performances"
        )
        if self.off_span is not None and self.t_shape is not None:
            side = "off" if self.off_span > self.t_shape else "along"
            text += (
                f"; off-span ratio b = {self.off_span:.3g} against {self.t_shape:.3g}: {side} "
                "the ADL's own directions of variation"
            )
        return text


class Observations(Sequence[Observation]):
    """A batch of observations (from ``observe_many`` or ``history``).

    Holds the stored values, one sequence per column; an :class:`Observation`
    is made when one is asked for, so large batches cost no objects they do
    not need.
    """

    def __init__(
        self, user: str | list[str], ids: Sequence[int], columns: Mapping[str, Sequence[Any]]
    ) -> None:
        self._users = user
        self._ids = list(ids)
        self._columns = columns

    def __len__(self) -> int:
        return len(self._ids)

    def _make(self, index: int) -> Observation:
        user = self._users if isinstance(self._users, str) else self._users[index]
        row = {key: values[index] for key, values in self._columns.items()}
        return _observation(user, self._ids[index], row)

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self._make(i) for i in range(*index.indices(len(self)))]
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(index)
        return self._make(index)

    def __iter__(self) -> Iterator[Observation]:
        return (self._make(i) for i in range(len(self)))

    @property
    def ids(self) -> NDArray[np.int64]:
        """Observation ids, (N,)."""
        return np.array(self._ids, dtype=np.int64)

    @property
    def states(self) -> NDArray[np.str_]:
        """State values, (N,) str."""
        return np.array([_STATES[code].value for code in self._columns["state"]], dtype=str)

    @property
    def labels(self) -> list[str | None]:
        """Nearest labels."""
        return list(self._columns["label"])

    def column(self, name: str) -> NDArray[np.float64]:
        """One numeric attribute as a float64 array, NaN where None."""
        key = "ts" if name == "timestamp" else name
        return np.array(
            [np.nan if value is None else value for value in self._columns[key]], dtype=np.float64
        )

    def to_dataframe(self) -> Any:
        """A pandas DataFrame, one row per observation and one column per
        :class:`Observation` attribute (timestamps as UTC datetimes).

        Needs pandas (``pip install pandas``; the ``dev`` extra has it).

        Example
        -------
        >>> from adlstate.simulate import World
        >>> world = World(dim=4, n_adls=2, seed=0)
        >>> tracker = Tracker()
        >>> tracker.seed(*world.seed_set(per_class=20))
        1
        >>> e, m = world.performances("adl_00", 3)
        >>> frame = tracker.observe_many("ann", e, m, timestamps=[0, 60, 120]).to_dataframe()
        >>> frame[["user", "state", "label"]].shape
        (3, 3)
        """
        try:
            import pandas as pd
        except ImportError as error:
            raise ImportError(
                f"Observations.to_dataframe needs pandas ({error}): pip install pandas"
            ) from None
        data: dict[str, Any] = {}
        for name in Observation.__dataclass_fields__:
            if name == "id":
                data[name] = self.ids
            elif name == "user":
                users = self._users
                data[name] = [users] * len(self) if isinstance(users, str) else list(users)
            elif name == "timestamp":
                data[name] = pd.to_datetime(
                    np.asarray(self._columns["ts"], float), unit="s", utc=True
                )
            elif name == "state":
                data[name] = self.states
            elif name == "personal":
                data[name] = [None if x is None else bool(x) for x in self._columns[name]]
            else:
                data[name] = list(self._columns[name])
        return pd.DataFrame(data, columns=list(Observation.__dataclass_fields__))


def _observation(name: str, observation_id: int, row: dict[str, Any]) -> Observation:
    return Observation(
        id=observation_id,
        user=name,
        timestamp=datetime.fromtimestamp(row["ts"], tz=UTC),
        state=_STATES[row["state"]],
        label=row["label"],
        given_label=row["given_label"],
        entered=row["entered"],
        s=row["s"],
        d_min=row["d_min"],
        d_k=row["d_k"],
        var_k=row["var_k"],
        n_k=row["n_k"],
        score=row["score"],
        p_value=row["p_value"],
        t_unseen=row["t_unseen"],
        t_atypical=row["t_atypical"],
        n_calibration=row["n_calibration"],
        personal=None if row["personal"] is None else bool(row["personal"]),
        mean_motion=row["mean_motion"],
        off_span=row.get("off_span"),
        t_shape=row.get("t_shape"),
    )


@dataclass
class _User:
    id: int
    name: str
    space: EmbeddingSpace
    own: dict[str, ClassMembers]
    own_last: dict[str, int]
    active: set[str]
    calibration: dict[str, list[float]]
    last_id: int
    # The store's data_version when last_id was last checked against the log.
    checked_version: int | None = None
    thresholds: dict[str, tuple[Any, float, float, int, bool, NDArray[np.float64]]] = field(
        default_factory=dict
    )
    # Each class's count when its statistics were last snapshotted (or loaded from one).
    snapped: dict[str, int] = field(default_factory=dict)


class _DeletedUserError(Exception):
    """A cached user was deleted by another connection (retried once)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name


def _timestamps(values: Any, n: int) -> list[float]:
    """:func:`_timestamp` of each of ``values`` (now for all n when None)."""
    if values is None:
        return [time.time()] * n
    if isinstance(values, np.ndarray) and values.dtype.kind in "iuf" and values.ndim == 1:
        return check_timestamps(values).tolist()  # type: ignore[no-any-return]
    check_sequence(values, "timestamps")
    return [
        time.time() if value is None else check_timestamp(value, f"timestamps[{i}]")
        for i, value in enumerate(values)
    ]


def _timestamp(value: Any) -> float:
    """UTC epoch seconds in the documented range (now for None)."""
    return time.time() if value is None else check_timestamp(value)


class Tracker:
    """Per-user ADL state tracking over a store.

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
        population's in their space (default 5).
    own_calibration_min, calibration_window:
        The user's own labelled performances of k needed before they
        calibrate k (default 20), and how many of the latest are used (200).
    update_on:
        States whose performances join their nearest class once the user's
        class is their own (default ``("seen",)``).
    adapt:
        Whether seen and atypical performances build a user's own class
        while the population's stands in for it (default True).
    register_users:
        When False, observing an unregistered user raises
        :class:`~adlstate.UnknownUserError` (see :meth:`register`).
    synchronous:
        SQLite durability, ``"normal"`` or ``"full"`` (see Store).
    calibration:
        ``"auto"`` (default): a seed class calibrates itself when its scores
        can give finite thresholds at both alphas, else the scores of all
        seed classes are pooled; ``"class"``: never pool; ``"pooled"``:
        always pool (see the module docstring).
    max_resident_users:
        How many users stay in memory (default 1000; None: every user
        touched). The least recently used beyond it are dropped and reloaded
        from the store when next used, deciding exactly as before.
    """

    def __init__(
        self,
        url: str | os.PathLike[str] | Store = ":memory:",
        *,
        alpha_unseen: float = 0.05,
        alpha_atypical: float = 0.05,
        personal_min: int = 5,
        own_calibration_min: int = 20,
        calibration_window: int = 200,
        update_on: Sequence[str] = ("seen",),
        adapt: bool = True,
        register_users: bool = True,
        synchronous: str = "normal",
        calibration: str = "auto",
        max_resident_users: int | None = 1000,
    ) -> None:
        self.calibration = check_choice(calibration, "calibration", _CALIBRATIONS)
        self.alpha_unseen = check_probability(alpha_unseen, "alpha_unseen")
        self.alpha_atypical = check_probability(alpha_atypical, "alpha_atypical")
        if self.alpha_unseen + self.alpha_atypical >= 1.0:
            raise ParameterError(
                "The 'alpha_unseen' and 'alpha_atypical' parameters must sum to less than 1; "
                f"got {alpha_unseen!r} + {alpha_atypical!r}.",
                (alpha_unseen, alpha_atypical),
            )
        self.personal_min = check_positive_int(personal_min, "personal_min", minimum=NEW_CLASS_MIN)
        self.own_calibration_min = check_positive_int(own_calibration_min, "own_calibration_min")
        self.calibration_window = check_positive_int(calibration_window, "calibration_window")
        valid = {State.SEEN.value, State.ATYPICAL.value, State.UNSEEN.value}
        if isinstance(update_on, str) or not all(
            isinstance(value, str) and value in valid
            for value in check_sequence(update_on, "update_on")
        ):
            raise ParameterError(
                f"The 'update_on' parameter must be a sequence of {sorted(valid)}; got "
                f"{update_on!r} instead.",
                update_on,
            )
        self.update_on = frozenset(State(value) for value in update_on)
        self.adapt = bool(adapt)
        self.register_users = bool(register_users)
        self.store = url if isinstance(url, Store) else Store(url, synchronous=synchronous)
        self._lock = threading.RLock()
        self.max_resident_users = (
            None
            if max_resident_users is None
            else check_positive_int(max_resident_users, "max_resident_users")
        )
        # Least recently used first; beyond max_resident_users the first are
        # dropped, and reloaded from the store (as on reopening) when next used.
        self._users: OrderedDict[str, _User] = OrderedDict()
        self._t_shape: dict[str, float] = {}
        # per population class: (shapeless, D_k, the population's t_unseen)
        self._range: dict[str, tuple[bool, float, float]] = {}
        self._population: Population | None = None
        seed = self.store.latest_seed()
        if seed is not None:
            self._load_population(seed.id)

    # -- population ---------------------------------------------------------

    @property
    def seed_version(self) -> int | None:
        """The id of the seed in use, None before :meth:`seed`."""
        return None if self._population is None else self._population.seed_id

    @property
    def gate(self) -> MotionGate:
        """The motion gate fitted at seeding."""
        return self._require_population().gate

    @property
    def labels(self) -> tuple[str, ...]:
        """The population's ADL labels."""
        return tuple(self._require_population().classes)

    def _require_population(self) -> Population:
        if self._population is None:
            raise NotSeededError(
                "The tracker has no population seed yet: call Tracker.seed(labels, embeddings, "
                "motions) first."
            )
        return self._population

    def _load_population(self, seed_id: int) -> None:
        record = self.store.latest_seed()
        assert record is not None
        labels, embeddings, _ = self.store.seed_data(seed_id)
        wide = embeddings.astype(np.float64)
        keys = np.asarray(labels, dtype=object)
        classes: dict[str, ClassMembers] = {}
        members: dict[str, NDArray[np.float64]] = {}
        for label in dict.fromkeys(labels):
            rows = wide[keys == label]
            shared = ClassMembers(record.dim)
            shared.add_many(rows)
            shared.frozen = True
            classes[label] = shared
            members[label] = rows
        population = Population(
            seed_id=seed_id,
            dim=record.dim,
            n_joints=record.n_joints,
            gate=MotionGate(record.m_min, record.m_max),
            classes=classes,
            members=members,
        )
        alpha = min(self.alpha_unseen, self.alpha_atypical)
        population.calibrates_itself = lambda m: (
            self.calibration == "class" or (self.calibration == "auto" and not needs_pool(m, alpha))
        )
        # Computed once per seed and stored with it; only what is missing (an
        # older store, a larger personal_min) is computed here, never in observe.
        computed = population.calibrate(self.personal_min, self.store.calibration(seed_id))
        if computed:
            self.store.put_calibration(seed_id, computed)
        self._t_shape = {}
        self._range = {}
        for label, shared in classes.items():
            t_shape = calibration.conformal_thresholds(
                population.b_scores(label), self.alpha_unseen, self.alpha_unseen
            )[0]
            self._t_shape[label] = t_shape
            t_population = calibration.conformal_thresholds(
                population.r_scores(label, calibration.size_bucket(shared.count)),
                self.alpha_unseen,
                self.alpha_unseen,
            )[0]
            shapeless = random_offset_ratio(population.shapes[label]) <= t_shape
            self._range[label] = (shapeless, shared.statistics()[0], t_population)
        self._population = population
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
    ) -> int:
        """Initialise the population space E from training data; returns the seed version.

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
            counts = {label: label_list.count(label) for label in dict.fromkeys(label_list)}
            small = {label: n for label, n in counts.items() if n < NEW_CLASS_MIN}
            if small:
                raise ParameterError(
                    f"Every seed class needs at least {NEW_CLASS_MIN} members; got {small}.", small
                )
            current = self.store.latest_seed()
            if current is not None:
                if not reseed:
                    raise ParameterError(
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
            fitted = gate if gate is not None else MotionGate.fit(motion)
            seed_id = self.store.add_seed(
                dim=array.shape[1],
                n_joints=motion.shape[1],
                m_min=fitted.m_min,
                m_max=fitted.m_max,
                labels=label_list,
                embeddings=array,
                motions=motion,
                note=note,
            )
            self._load_population(seed_id)  # calibrates every class, at every size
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

    def _user(self, name: str, *, create: bool) -> _User:
        user = self._users.get(name) if isinstance(name, str) else None
        if user is not None:
            self._users.move_to_end(name)
            return user
        check_name(name, "user")
        user_id = self.store.user_id(name, create=create and self.register_users)
        user = self._load_user(user_id, name)
        self._users[name] = user
        if self.max_resident_users is not None:
            while len(self._users) > self.max_resident_users:
                # Their log is committed: a reload decides as they would have.
                self._users.popitem(last=False)
        return user

    def _load_user(self, user_id: int, name: str) -> _User:
        population = self._require_population()
        space = EmbeddingSpace(population.dim)
        for label, shared in population.classes.items():
            space._put_class(label, shared)
        # The newest id first: anything committed while the rest is read makes
        # it stale, and the check under the write lock then reloads.
        user = _User(user_id, name, space, {}, {}, set(), {}, self.store.last_id(user_id))
        snapshots = {row.label: row for row in self.store.class_stats(user_id)}
        for label, count, last in self.store.class_counts(user_id):
            snapshot = snapshots.get(label)
            if snapshot is not None and snapshot.n == count and snapshot.last_observation == last:
                own = ClassMembers.from_summary(
                    count,
                    np.frombuffer(snapshot.centroid, dtype="<f8").copy(),
                    snapshot.mean_distance,
                    snapshot.variance,
                )
                user.snapped[label] = count
            else:
                own = self._load_members(user_id, label)
            user.own[label] = own
            user.own_last[label] = last
            self._maybe_activate(user, label)
        for label, score in self.store.labelled_scores(user_id):
            user.calibration.setdefault(label, []).append(score)
        return user

    def _load_members(self, user_id: int, label: str) -> ClassMembers:
        _, embeddings = self.store.members(user_id, label, self._require_population().dim)
        own = ClassMembers(self._require_population().dim)
        own.add_many(embeddings.astype(np.float64))
        return own

    def _ensure_loaded(self, user: _User, label: str) -> ClassMembers:
        own = user.own.get(label)
        if own is None:
            own = ClassMembers(self._require_population().dim)
            user.own[label] = own
        elif not own.loaded:
            own = self._load_members(user.id, label)
            user.own[label] = own
            if label in user.active:
                user.space._put_class(label, own)
        return own

    def _maybe_activate(self, user: _User, label: str) -> None:
        population = self._require_population()
        needed = self.personal_min if label in population.classes else NEW_CLASS_MIN
        own = user.own[label]
        if label in user.active:
            return
        if own.count >= needed:
            user.active.add(label)
            user.space._put_class(label, own)
            user.thresholds.pop(label, None)
        elif own.count and label in population.classes:
            # Few-shot: the user's first performances place the centre, the
            # population's class still gives the spread and the shape.
            shared = population.classes[label]
            user.space._put_class(
                label, ClassMembers.from_summary(shared.count, own.centroid(), *shared.statistics())
            )

    def _calibration_key(self, user: _User, label: str, n_k: int) -> int:
        """Which calibration serves class ``label`` of the user's space (of n_k members):
        the size bucket, or -n for a few-shot centre of n own performances."""
        if label not in user.active:
            own = user.own.get(label)
            if own is not None and own.count:
                return -own.count
        return calibration.size_bucket(n_k)

    # -- deciding -------------------------------------------------------------

    def _thresholds(
        self, user: _User, label: str, size: int
    ) -> tuple[float, float, int, bool, NDArray[np.float64]]:
        """``(t_unseen, t_atypical, m, personal, scores)`` of class ``label`` at
        calibration key ``size`` (see :meth:`_calibration_key`)."""
        own = user.calibration.get(label, [])
        personal = len(own) >= self.own_calibration_min
        key: Any = ("own", len(own)) if personal else ("population", size)
        cached = user.thresholds.get(label)
        if cached is not None and cached[0] == key:
            return cached[1], cached[2], cached[3], cached[4], cached[5]
        if personal:
            scores = np.sort(np.asarray(own[-self.calibration_window :], dtype=np.float64))
        else:
            scores = self._require_population().r_scores(label, size)
        t_unseen, t_atypical = calibration.conformal_thresholds(
            scores, self.alpha_unseen, self.alpha_atypical
        )
        user.thresholds[label] = (key, t_unseen, t_atypical, scores.shape[0], personal, scores)
        return t_unseen, t_atypical, scores.shape[0], personal, scores

    def _unlike(
        self, user: _User, label: str, vectors: NDArray[np.float64], distances: NDArray[np.float64]
    ) -> tuple[NDArray[np.bool_], NDArray[np.float64], float]:
        """Whether ``vectors`` (N, dim), at ``distances`` from the user's centre of
        ``label``, are unlike that ADL; with their b and t_shape (step 2 of
        :mod:`adlstate.decision`). A class of this user alone is unlike everything."""
        shape = self._require_population().shapes.get(label)
        off_span = off_span_ratio(vectors - user.space.centroid(label), shape)
        if label not in self._range:
            return np.ones(vectors.shape[0], dtype=bool), off_span, -math.inf
        shapeless, mean_distance, t_population = self._range[label]
        own = user.own.get(label)
        n = (
            own.count
            if own is not None and own.count
            else self._require_population().classes[label].count
        )
        population_ratio = calibration.few_shot_ratio(
            distances, np.full(distances.shape[0], mean_distance), np.full(distances.shape[0], n)
        )
        t_shape = self._t_shape[label]
        unlike = unlike_known(off_span, t_shape, shapeless, population_ratio, t_population)
        return unlike, off_span, t_shape

    def _decide(self, user: _User, vector: NDArray[np.float64], mean: float) -> dict[str, Any]:
        gate = self._require_population().gate
        if mean <= gate.m_min:
            return {**_GATED, "state": State.NON_ADL}
        score = user.space.score(vector)
        size = self._calibration_key(user, score.label, score.n_k)
        ratio = (
            calibration.normalised_ratio(score.d_min, score.d_k, score.n_k)
            if size > 0
            else calibration.few_shot_ratio(score.d_min, score.d_k, -size)
        )
        t_unseen, t_atypical, m, personal, scores = self._thresholds(user, score.label, size)
        off_span = t_shape = None
        unlike = False
        if ratio > t_unseen:  # the second number is only read beyond t_unseen
            flags, spans, t_shape = self._unlike(
                user, score.label, vector[None, :], np.array([score.d_min])
            )
            unlike, off_span = bool(flags[0]), float(spans[0])
        state = _STATES[int(state_codes(ratio, t_unseen, t_atypical, unlike, mean >= gate.m_max))]
        return {
            "state": state,
            "label": None if state is State.NON_ADL else score.label,
            "s": None if math.isnan(score.s) else score.s,
            "d_min": score.d_min,
            "d_k": score.d_k,
            "var_k": score.var_k,
            "n_k": score.n_k,
            "score": ratio,
            "p_value": calibration.p_value(ratio, scores),
            "t_unseen": t_unseen,
            "t_atypical": t_atypical,
            "n_calibration": m,
            "personal": personal,
            "off_span": off_span,
            "t_shape": t_shape,
        }

    def _decide_many(
        self, user: _User, vectors: NDArray[np.float64], means: NDArray[np.float64]
    ) -> dict[str, list[Any]]:
        """:meth:`_decide` for a batch, against the space as it stands.

        Returns one list per key of ``_DECISION_KEYS`` (state as its code),
        None where a gated row has no value.
        """
        gate = self._require_population().gate
        n = means.shape[0]
        rows = np.flatnonzero(means > gate.m_min)
        if rows.shape[0] == 0:  # all gated: non-ADL, code 0, no values
            return {key: [0] * n if key == "state" else [None] * n for key in _DECISION_KEYS}
        everyone = rows.shape[0] == n
        kept = vectors if everyone else vectors[rows]
        scores = user.space.score_many(kept)
        ratio = np.empty(rows.shape[0])
        t_unseen = np.empty(rows.shape[0])
        t_atypical = np.empty(rows.shape[0])
        size = np.empty(rows.shape[0], dtype=np.int64)
        personal = np.empty(rows.shape[0], dtype=bool)
        p_values = np.empty(rows.shape[0])
        off_span = np.zeros(rows.shape[0])
        t_shape = np.zeros(rows.shape[0])
        unlike = np.zeros(rows.shape[0], dtype=bool)
        read = np.zeros(rows.shape[0], dtype=bool)  # rows whose b was computed
        label_list = scores.labels.tolist()
        numbering: dict[str, int] = {}
        codes = np.array([numbering.setdefault(x, len(numbering)) for x in label_list])
        for label, code in numbering.items():
            mask = codes == code
            size_key = self._calibration_key(user, label, int(scores.n_k[np.argmax(mask)]))
            ratio[mask] = (
                calibration.normalised_ratio(scores.d_min[mask], scores.d_k[mask], scores.n_k[mask])
                if size_key > 0
                else calibration.few_shot_ratio(
                    scores.d_min[mask], scores.d_k[mask], np.full(int(mask.sum()), -size_key)
                )
            )
            tu, ta, m, own, calibration_scores = self._thresholds(user, label, size_key)
            t_unseen[mask], t_atypical[mask], size[mask], personal[mask] = tu, ta, m, own
            p_values[mask] = calibration.p_value(ratio[mask], calibration_scores)
            far = mask & (ratio > tu)
            if far.any():
                unlike[far], off_span[far], t_shape[far] = self._unlike(
                    user, label, kept[far], scores.d_min[far]
                )
                read |= far
        high = (means if everyone else means[rows]) >= gate.m_max
        states = state_codes(ratio, t_unseen, t_atypical, unlike, high)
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
            "n_calibration": size.tolist(),
            "personal": personal.tolist(),
            "off_span": [x if r else None for x, r in zip(off_span.tolist(), read, strict=True)],
            "t_shape": [x if r else None for x, r in zip(t_shape.tolist(), read, strict=True)],
        }
        if everyone:
            return values
        columns: dict[str, list[Any]] = {}
        for key, column in values.items():
            if key == "state":  # gated rows are non-ADL, code 0
                codes_all = np.zeros(n, dtype=np.int64)
                codes_all[rows] = states
                columns[key] = codes_all.tolist()
                continue
            scattered = np.full(n, None, dtype=object)
            scattered[rows] = np.array(column, dtype=object)
            columns[key] = scattered.tolist()
        return columns

    def _destination(
        self, user: _User, state_code: int, label: str | None, given: str | None
    ) -> str | None:
        if given is not None:
            return given
        if label is None:
            return None
        state = _STATES[state_code]
        if label in user.active:
            return label if state in self.update_on else None
        own = user.own.get(label)
        if self.adapt and state is State.SEEN:
            return label
        if self.adapt and state is State.ATYPICAL and (own is None or own.count == 0):
            # The first performance places a style far from the population; after
            # it, an unusual one must not drag the few-shot centre.
            return label
        return label if state in self.update_on else None

    def _calibration_score(
        self, user: _User, vector: NDArray[np.float64], given: str
    ) -> float | None:
        if given not in user.active:
            return None
        own = user.own[given]
        mean_distance, _ = own.statistics()
        distance = float(np.linalg.norm(vector - own.centroid()))
        return float(calibration.normalised_ratio(distance, mean_distance, own.count))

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
        if stored_motions.size and stored_motions.min() < 0:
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
        if new_activity:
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
                    state = self._users[user] = self._load_user(state.id, user)
            except UnknownUserError:
                # No user row has id 0: the population's space, as a new user starts with.
                state = self._load_user(0, user)
            mean, row = self._decide_one(state, vector, motion_vector)
            row.update(ts=time.time(), given_label=None, entered=None, mean_motion=mean)
            return _observation(user, 0, row)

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
            given = self._check_label(label)
            self._check_activities([user], [given], new_activity)
            when = _timestamp(timestamp)
            ids, row = self._transact(
                user, lambda u, w: self._insert_one(u, w, vector, motion_vector, when, given)
            )
            return _observation(user, ids[0], row)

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
                return Observations(
                    names, [], {column.name: [] for column in observations_table.columns}
                )
            if isinstance(user, str):
                ids, columns = self._observe_batch(user, vectors, motion_vectors, whens, given)
                return Observations(user, ids, columns)
            order: dict[str, list[int]] = {}
            for i, name in enumerate(names):
                order.setdefault(name, []).append(i)
            if len(order) == 1:
                ids, columns = self._observe_batch(names[0], vectors, motion_vectors, whens, given)
                return Observations(names[0], ids, columns)
            all_ids: list[int] = [0] * n
            all_columns: dict[str, list[Any]] = {}
            groups = list(order.values())
            # Every user's rows in one transaction: all of the batch or none of it.
            results = self._transact_users(
                list(order),
                lambda user, writer, g: self._insert_many(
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

    def _observe_batch(
        self,
        name: str,
        vectors: NDArray[np.float64],
        motions: NDArray[np.float64],
        whens: list[float],
        given: list[str | None],
    ) -> tuple[list[int], dict[str, list[Any]]]:
        """Decide and store one user's batch; returns the ids and the stored columns."""
        return self._transact(
            name,
            lambda user, writer: self._insert_many(user, writer, vectors, motions, whens, given),
        )

    def _transact(
        self, name: str, insert: Callable[[_User, Writer], tuple[list[int], _Stored]]
    ) -> tuple[list[int], _Stored]:
        """``insert(user, writer)`` in one write transaction for user ``name``."""
        return self._transact_users([name], lambda user, writer, _: insert(user, writer))[0]

    def _transact_users(
        self,
        names: Sequence[str],
        insert: Callable[[_User, Writer, int], tuple[list[int], _Stored]],
    ) -> list[tuple[list[int], _Stored]]:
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
                            users[i] = self._users[user.name] = self._load_user(user.id, user.name)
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
            for user, (ids, _) in zip(users, results, strict=True):
                user.last_id = ids[-1]
            return results

    def _decide_one(
        self, user: _User, vector: NDArray[np.float64], motion: NDArray[np.float64]
    ) -> tuple[float, dict[str, Any]]:
        """The mean motion and decision of one performance (state as its code):
        what :meth:`observe` stores and :meth:`predict` returns."""
        # motions.mean(axis=1)'s arithmetic (the same bits) without its overhead
        mean = float(np.add.reduce(motion)) / motion.shape[0]
        row = self._decide(user, vector, mean)
        row["state"] = _CODES[row["state"]]
        return mean, row

    def _insert_one(
        self,
        user: _User,
        writer: Writer,
        vector: NDArray[np.float64],
        motion: NDArray[np.float64],
        when: float,
        known: str | None,
    ) -> tuple[list[int], dict[str, Any]]:
        """:meth:`_insert_many` for one row (returned as a dict), without the
        columns and runs a batch needs."""
        mean, row = self._decide_one(user, vector, motion)
        destination = self._destination(user, row["state"], row["label"], known)
        row.update(
            user_id=user.id,
            seed_id=self._require_population().seed_id,
            ts=when,
            embedding=encode(vector),
            motion=encode(motion),
            mean_motion=mean,
            given_label=known,
            entered=destination,
        )
        due: set[str] = set()
        row["calibration_score"] = self._apply(user, vector, destination, known, due)
        row_id = writer.insert(row)
        if destination is not None:
            user.own_last[destination] = row_id
        writer.put_stats([self._snapshot_row(user, label) for label in due])
        return [row_id], row

    def _insert_many(
        self,
        user: _User,
        writer: Writer,
        vectors: NDArray[np.float64],
        motions: NDArray[np.float64],
        whens: list[float],
        given: list[str | None],
    ) -> tuple[list[int], dict[str, list[Any]]]:
        """Decide, apply and insert a batch of one user's rows, in a write transaction.

        Returns the ids and the stored values, one list per column.
        """
        n = vectors.shape[0]
        # motions.mean(axis=1)'s arithmetic (the same bits) without its overhead
        means = np.add.reduce(motions, axis=1) / motions.shape[1]
        columns = self._decide_many(user, vectors, means)
        destinations = [
            self._destination(user, state, label, known)
            for state, label, known in zip(columns["state"], columns["label"], given, strict=True)
        ]
        due: set[str] = set()
        # Columns, not a dict per row: the insert binds them zipped, in C.
        columns.update(
            user_id=[user.id] * n,
            seed_id=[self._require_population().seed_id] * n,
            ts=whens,
            embedding=_blobs(vectors),
            motion=_blobs(motions),
            mean_motion=means.tolist(),
            given_label=given,
            entered=destinations,
            calibration_score=self._apply_many(user, vectors, destinations, given, due),
        )
        ids = writer.insert_columns(columns)
        for row_id, destination in zip(ids, destinations, strict=True):
            if destination is not None:
                user.own_last[destination] = row_id
        writer.put_stats([self._snapshot_row(user, label) for label in sorted(due)])
        return ids, columns

    def _apply_many(
        self,
        user: _User,
        vectors: NDArray[np.float64],
        destinations: list[str | None],
        given: list[str | None],
        due: set[str],
    ) -> list[float | None]:
        """Apply decided rows in order; unlabelled runs of one class in one add.

        ``destinations`` and ``given`` are the rows' "entered" and
        "given_label". Returns the rows' calibration scores (see :meth:`_apply`).
        """
        calibration_scores: list[float | None] = [None] * len(destinations)
        waiting: dict[str, list[int]] = {}

        def flush(label: str) -> None:
            indices = waiting.pop(label, [])
            if not indices:
                return
            own = self._ensure_loaded(user, label)
            needed = (
                self.personal_min if label in self._require_population().classes else NEW_CLASS_MIN
            )
            before = own.count
            if label not in user.active and before + len(indices) >= needed:
                # Activation happens part-way: add up to it, then the rest.
                split = max(0, needed - before)
                for part in (indices[:split], indices[split:]):
                    if part:
                        self._add_run(user, label, vectors, part)
            else:
                self._add_run(user, label, vectors, indices)
            if own.count // SNAPSHOT_EVERY > before // SNAPSHOT_EVERY:
                due.add(label)

        for i, destination in enumerate(destinations):
            if destination is None:
                continue
            if given[i] is None:
                waiting.setdefault(destination, []).append(i)
                continue
            flush(destination)
            calibration_scores[i] = self._apply(user, vectors[i], destination, given[i], due)
        for label in list(waiting):
            flush(label)
        return calibration_scores

    def _add_run(
        self, user: _User, label: str, vectors: NDArray[np.float64], indices: list[int]
    ) -> None:
        """Add rows ``indices`` of ``vectors`` to class ``label``, in order."""
        own = user.own[label]
        active = label in user.active
        if len(indices) == 1:
            if active:
                user.space._add_trusted(label, vectors[indices[0]])
            else:
                own.add(vectors[indices[0]])
        elif active:
            user.space._add_many_trusted(label, vectors[indices])
        else:
            own.add_many(vectors[indices])
        if not active:
            self._maybe_activate(user, label)

    def _apply(
        self,
        user: _User,
        vector: NDArray[np.float64],
        destination: str | None,
        given: str | None,
        due: set[str],
    ) -> float | None:
        """Add one decided row to class ``destination``; note classes due a snapshot.

        Returns the row's calibration score: for a labelled row, its score
        against its class before joining it (None otherwise).
        """
        if destination is None:
            return None
        score = None
        if given is not None:
            score = self._calibration_score(user, vector, given)
            if score is not None:
                user.calibration.setdefault(given, []).append(score)
        own = self._ensure_loaded(user, destination)
        if destination in user.active:
            user.space._add_trusted(destination, vector)
        else:
            own.add(vector)
            self._maybe_activate(user, destination)
        if own.count % SNAPSHOT_EVERY == 0:
            due.add(destination)
        return score

    def _snapshot_row(self, user: _User, label: str) -> dict[str, Any]:
        own = user.own[label]
        mean_distance, variance = own.statistics()
        user.snapped[label] = own.count
        return {
            "user_id": user.id,
            "label": label,
            "n": own.count,
            "centroid": np.ascontiguousarray(own.centroid(), dtype="<f8").tobytes(),
            "mean_distance": mean_distance,
            "variance": variance,
            "last_observation": user.own_last[label],
        }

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
        also joins the population seed, as a new seed version.
        """
        with self._lock:
            name = self._check_label(label)
            assert name is not None
            state = self._user(user, create=False)
            population_state = self._require_population()
            if population and name in population_state.classes:
                raise ParameterError(
                    f"The population already has an ADL {name!r}; choose a new label.", name
                )
            rows = self.store.rows(candidate.observation_ids)
            if len(rows) != candidate.size or any(
                row.user_id != state.id or row.entered is not None for row in rows
            ):
                raise ParameterError(
                    f"Candidate {candidate.index} no longer matches {user!r}'s unseen pool; "
                    "run discover() again.",
                    candidate.index,
                )
            with self.store.writing([state.id]) as writer:
                writer.set_entered([row.id for row in rows], name)
            # Rebuilt from the log, in the log's order, exactly as a reopen would.
            self._users.pop(user, None)
            self._user(user, create=False)
            if population:
                labels, embeddings, motions = self.store.seed_data(population_state.seed_id)
                extra = np.stack([decode(row.embedding) for row in rows])
                extra_motion = np.stack([decode(row.motion) for row in rows])
                self.seed(
                    [*labels, *[name] * len(rows)],
                    np.concatenate([embeddings, extra]),
                    np.concatenate([motions, extra_motion]),
                    reseed=True,
                    gate=population_state.gate,
                    note=f"added {name!r} from {user!r}'s discovered candidate",
                )

    # -- reading --------------------------------------------------------------

    def history(self, user: str) -> Observations:
        """``user``'s observations, oldest first (by timestamp, then id)."""
        with self._lock:
            rows = self.store.history(self.store.user_id(user))
            keys = observations_table.columns.keys()  # the order of the rows' values
            values = list(zip(*rows, strict=True)) if rows else [()] * len(keys)
            columns = {key: list(column) for key, column in zip(keys, values, strict=True)}
            return Observations(user, columns["id"], columns)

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
        """Snapshot every loaded user's classes and close the store."""
        with self._lock:
            self.flush()
            self.store.close()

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
            stale = [
                (user, label)
                for user in self._users.values()
                for label, own in user.own.items()
                if own.loaded and user.snapped.get(label) != own.count
            ]
            if not stale:
                return
            existing = set(self.store.users().values())
            # users deleted through the store meanwhile are left out
            rows = [self._snapshot_row(user, label) for user, label in stale if user.id in existing]
            if rows:
                with self.store.writing(sorted({row["user_id"] for row in rows})) as writer:
                    writer.put_stats(rows)

    def __enter__(self) -> Tracker:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Tracker({self.store!r}, seed_version={self.seed_version})"
