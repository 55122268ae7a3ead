"""The tracker's parameters: how it calibrates, and what a decision does to a user's space.

One frozen record, checked once when a :class:`~adlstate.Tracker` is made;
the decider (:mod:`adlstate.decider`) reads the calibration half, the
user's profile (:mod:`adlstate.profile`) the membership half.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from adlstate._members import MAX_WINDOW
from adlstate.errors import ParameterError
from adlstate.nonconformity import Nonconformity
from adlstate.state import State
from adlstate.validation import (
    check_bool,
    check_choice,
    check_positive_int,
    check_probability,
    check_sequence,
)

__all__ = [
    "CALIBRATIONS",
    "NEW_CLASS_MIN",
    "PERSONAL_MIN_LEAST",
    "PERSONAL_MIN_NAMED",
    "PERSONAL_MIN_UNNAMED",
    "SNAPSHOT_EVERY",
    "Policy",
]

#: The calibration choices (see :class:`~adlstate.Tracker`).
CALIBRATIONS = ("auto", "class", "pooled")
#: A class the seed does not know becomes scorable at this many members.
NEW_CLASS_MIN = 3
#: The fewest own members at which a user's class of a seed ADL can replace the
#: population's: two performances are the fewest that have a spread.
PERSONAL_MIN_LEAST = 2
#: ``personal_min`` when none is given and the seed names its subjects: each user's
#: class is their own, in their own units, from their second performance (its
#: calibration then draws a subject's repetitions; docs/decisions.md, few-shot).
PERSONAL_MIN_NAMED = 2
#: ``personal_min`` when none is given and the seed does not name its subjects: a
#: class of two or three drawn from a mix of people misses the tail of one person's r.
PERSONAL_MIN_UNNAMED = 5
#: A user's class statistics are snapshotted each time their count crosses a multiple of this.
SNAPSHOT_EVERY = 64

_UPDATABLE = (State.SEEN.value, State.ATYPICAL.value, State.UNSEEN.value)


@dataclass(frozen=True)
class Policy:
    """The tracker's decision and membership parameters (see :class:`~adlstate.Tracker`).

    Raises
    ------
    ParameterError
        A parameter out of its range, naming it and the value given.
    """

    alpha_unseen: float = 0.05
    alpha_atypical: float = 0.05
    personal_min: int = PERSONAL_MIN_UNNAMED
    own_calibration_min: int = 20
    calibration_window: int = 200
    update_on: frozenset[State] = frozenset({State.SEEN})
    adapt: bool = True
    calibration: str = "auto"
    rule: Nonconformity | None = None
    habit_window: int | None = None
    #: Whether ``personal_min`` was left to the seed (:meth:`for_seed`).
    personal_min_from_seed: bool = False

    @classmethod
    def checked(
        cls,
        *,
        alpha_unseen: float,
        alpha_atypical: float,
        personal_min: int | None,
        own_calibration_min: int,
        calibration_window: int,
        update_on: Sequence[str],
        adapt: bool,
        calibration: str,
        rule: Nonconformity | None = None,
        habit_window: int | None = None,
    ) -> Policy:
        """The policy of the Tracker parameters of the same names, validated."""
        choice = check_choice(calibration, "calibration", CALIBRATIONS)
        unseen = check_probability(alpha_unseen, "alpha_unseen")
        atypical = check_probability(alpha_atypical, "alpha_atypical")
        if unseen + atypical >= 1.0:
            raise ParameterError(
                "The 'alpha_unseen' and 'alpha_atypical' parameters must sum to less than 1; "
                f"got {alpha_unseen!r} + {alpha_atypical!r}.",
                (alpha_unseen, alpha_atypical),
            )
        if isinstance(update_on, str) or not all(
            isinstance(value, str) and value in _UPDATABLE
            for value in check_sequence(update_on, "update_on")
        ):
            raise ParameterError(
                f"The 'update_on' parameter must be a sequence of {sorted(_UPDATABLE)}; got "
                f"{update_on!r} instead.",
                update_on,
            )
        if rule is not None and (isinstance(rule, type) or not isinstance(rule, Nonconformity)):
            raise ParameterError(
                "The 'rule' parameter must be None or a Nonconformity instance (a 'name' and "
                "a 'scores(queries, members)' method, see adlstate.nonconformity); got "
                f"{rule!r} instead.",
                rule,
            )
        from_seed = personal_min is None
        personal = (
            PERSONAL_MIN_UNNAMED
            if personal_min is None
            else check_positive_int(personal_min, "personal_min", minimum=PERSONAL_MIN_LEAST)
        )
        if habit_window is not None:
            # at least a class's size at activation (left to the seed: the larger);
            # at most what one pass per change affords
            habit_window = check_positive_int(
                habit_window, "habit_window", minimum=personal, maximum=MAX_WINDOW
            )
        return cls(
            alpha_unseen=unseen,
            alpha_atypical=atypical,
            personal_min=personal,
            own_calibration_min=check_positive_int(own_calibration_min, "own_calibration_min"),
            calibration_window=check_positive_int(calibration_window, "calibration_window"),
            update_on=frozenset(State(value) for value in update_on),
            adapt=check_bool(adapt, "adapt"),
            calibration=choice,
            rule=rule,
            habit_window=habit_window,
            personal_min_from_seed=from_seed,
        )

    def for_seed(self, named: bool) -> Policy:
        """The policy for a seed that names subjects who repeat each of its classes
        (``named``; :meth:`~adlstate.population.Population.names_repetitions`) or not: a
        ``personal_min`` left to the seed becomes :data:`PERSONAL_MIN_NAMED` or
        :data:`PERSONAL_MIN_UNNAMED`; one given stays."""
        if not self.personal_min_from_seed:
            return self
        return replace(self, personal_min=PERSONAL_MIN_NAMED if named else PERSONAL_MIN_UNNAMED)

    def class_min(self, known: bool) -> int:
        """Own members after which a user's class replaces the population's
        (``known``: the seed has the class) or, for a new ADL, becomes scorable."""
        return self.personal_min if known else NEW_CLASS_MIN
