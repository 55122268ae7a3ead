"""The four decisions and the small integers the store keeps them as.

The codes are part of the stored format (the ``observations.state``
column, exports, the trend SQL): they are written here once, and every
other module reads them from here.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["STATES", "State", "code_of"]


class State(StrEnum):
    """The four decisions, in the order of their storage codes (0-3)."""

    NON_ADL = "non_adl"
    SEEN = "seen"
    UNSEEN = "unseen"
    ATYPICAL = "atypical"


#: The state of each storage code: ``STATES[code]``.
STATES: tuple[State, ...] = tuple(State)

_CODES = {state: code for code, state in enumerate(STATES)}


def code_of(state: State | str) -> int:
    """The storage code of ``state`` (a State or its value), 0-3.

    >>> code_of("unseen"), code_of(State.ATYPICAL)
    (2, 3)
    """
    return _CODES[State(state)]
