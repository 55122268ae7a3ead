"""A decided performance as the tracker returns it, and batches of them.

:class:`Observation` is one row of the store's observation log read back
by column name (:meth:`Observation.from_row` is the one mapping);
:class:`Observations` holds a batch as columns and makes an Observation
only when one is asked for.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import ParameterError
from adlstate.state import STATES, State

__all__ = ["DECISION_COLUMNS", "Observation", "Observations"]

#: The stored columns a decision fills (None where a gated row has none).
DECISION_COLUMNS = (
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
    "lean",
    "t_lean",
)


#: The attributes :meth:`Observations.column` gives as numbers: the decision's
#: numbers, the time (epoch seconds) and eq. 2's mean motion.
NUMERIC_COLUMNS = (
    "timestamp",
    *(key for key in DECISION_COLUMNS if key not in ("state", "label", "personal")),
    "mean_motion",
)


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
        of its nearest ADL, and the split above which it is unlike that
        ADL (its equal-error split, :mod:`adlstate.decision`); None where r <= t_unseen, as
        b is then not needed.
    lean, t_lean:
        The lean towards another known ADL (the largest cosine between the
        offset and the directions to the other ADLs' centres, the smaller of
        those from the user's and from the population's centre,
        :func:`adlstate.population.lean_towards`) and the split above which
        it is unlike the ADL (a blend); None where r <= t_unseen, and for an
        ADL of this user alone; lean -inf where the seed has no other ADL;
        t_lean +inf where the lean cannot tell.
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
    lean: float | None = None
    t_lean: float | None = None

    @classmethod
    def from_row(cls, user: str, observation_id: int, row: Mapping[str, Any]) -> Observation:
        """The observation of a stored row (a mapping by column name: state as
        its code, ts in UTC epoch seconds, personal as 0/1)."""
        return cls(
            id=observation_id,
            user=user,
            timestamp=datetime.fromtimestamp(row["ts"], tz=UTC),
            state=STATES[row["state"]],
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
            lean=row.get("lean"),
            t_lean=row.get("t_lean"),
        )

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
        lean, leaning = "", False
        if self.lean is not None and self.t_lean is not None and self.t_lean < math.inf:
            leaning = self.lean > self.t_lean
            lean = f"; lean {self.lean:.3g} against {self.t_lean:.3g}: " + (
                "towards another known ADL (as a blend of the two would be)"
                if leaning
                else "towards no other known ADL more than the ADL's own performances"
            )
        if self.off_span is not None and self.t_shape is not None:
            if self.t_shape == math.inf:
                # no usable shape: b was not read; the population's range decided, unless
                # the lean did
                text += (
                    "; the ADL has no directions of its own that tell a new ADL from an "
                    "unusual performance"
                )
                return text + lean + ("" if leaning else ", so the population's range decided")
            if self.t_shape == -math.inf:
                # an ADL of this user alone: no population's performances to compare with
                return text + "; an ADL of this user alone: beyond t_unseen, unlike any known ADL"
            side = "off" if self.off_span > self.t_shape else "along"
            text += (
                f"; off-span ratio b = {self.off_span:.3g} against {self.t_shape:.3g}: "
                f"{side} the ADL's own directions of variation"
            )
        text += lean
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
        return Observation.from_row(user, self._ids[index], row)

    def __getitem__(self, index: Any) -> Any:
        if isinstance(index, slice):
            return [self._make(i) for i in range(*index.indices(len(self)))]
        # a list's rules: an int (numpy's too, not a bool), negative from the end
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)):
            raise TypeError(
                f"Observations indices must be int or slice; got {type(index).__name__} {index!r}."
            )
        position = int(index) + len(self) if index < 0 else int(index)
        if not 0 <= position < len(self):
            raise IndexError(f"Observation index {index} is out of range for {len(self)}.")
        return self._make(position)

    def __iter__(self) -> Iterator[Observation]:
        return (self._make(i) for i in range(len(self)))

    @property
    def ids(self) -> NDArray[np.int64]:
        """Observation ids, (N,)."""
        return np.array(self._ids, dtype=np.int64)

    @property
    def states(self) -> NDArray[np.str_]:
        """State values, (N,) str."""
        return np.array([STATES[code].value for code in self._columns["state"]], dtype=str)

    @property
    def labels(self) -> list[str | None]:
        """Nearest labels."""
        return list(self._columns["label"])

    def column(self, name: str) -> NDArray[np.float64]:
        """One numeric attribute (one of :data:`NUMERIC_COLUMNS`) as a float64 array,
        NaN where None."""
        if not isinstance(name, str) or name not in NUMERIC_COLUMNS:
            raise ParameterError(
                f"Unknown numeric column {name!r}; the columns: {', '.join(NUMERIC_COLUMNS)}.",
                name,
            )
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
        >>> from adlstate import Tracker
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
