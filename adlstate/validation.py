"""Checks made once, at the public boundary. Inner code trusts its input.

Public so that code built on the core (an encoder, an app's own boundary)
refuses bad input with the same errors and messages: each names the
parameter, what was expected and what came in.
"""

from __future__ import annotations

import math
import os
import reprlib
import unicodedata
from collections.abc import Iterable, Mapping
from datetime import UTC, datetime
from itertools import chain
from typing import Any

import numpy as np
from numpy.typing import NDArray

from adlstate.errors import NonFiniteError, ParameterError, ShapeError

__all__ = [
    "INT_MAX",
    "NAME_MAX",
    "TIMESTAMP_MAX",
    "TIMESTAMP_MIN",
    "VALUE_MAX",
    "as_float_array",
    "as_stored",
    "check_choice",
    "check_finite",
    "check_finite_number",
    "check_in_range",
    "check_name",
    "check_path",
    "check_positive_int",
    "check_positive_number",
    "check_probability",
    "check_sequence",
    "check_text",
    "check_timestamp",
    "check_timestamps",
]

#: The largest magnitude of a value in any array adlstate takes (embeddings,
#: motions, joints): see :func:`check_finite` for why.
VALUE_MAX = 1e13
# A sum of squares at most this proves every |x| <= VALUE_MAX.
_SQUARED_BOUND = VALUE_MAX * VALUE_MAX
# dtype kinds numpy would turn into floats that are not numbers: complex
# (the imaginary part is dropped), str ("1.5" parses), bytes, dates, void;
# and bool, which converts to 0 and 1 but is almost surely a mask passed
# where values were meant.
_NOT_REAL = {
    "b": "bool",
    "c": "complex",
    "U": "str",
    "S": "bytes",
    "M": "datetime",
    "m": "timedelta",
    "V": "void",
}
# The kinds as_float_array looks at before converting: those above, refused,
# and object arrays, whose elements it checks one by one.
_CHECKED_KINDS = frozenset(_NOT_REAL) | {"O"}

#: The longest user name or class label, in characters (both backends).
NAME_MAX = 200
#: The valid timestamps, UTC epoch seconds: 1970-01-01T00:00:00Z inclusive
#: to 9999-01-01T00:00:00Z exclusive, so that every calendar window around
#: a stored timestamp is a datetime too.
TIMESTAMP_MIN = 0.0
TIMESTAMP_MAX = 253370764800.0


def as_float_array(
    value: Any,
    name: str,
    *,
    ndim: int | tuple[int, ...] | None,
    dtype: type = np.float64,
    finite: bool = True,
) -> NDArray[Any]:
    """Return ``value`` as a C-contiguous array of ``dtype`` with ``ndim`` dims.

    ``ndim`` is the number of dimensions, a tuple of the numbers allowed, or
    None for any (the caller checks the shape itself). Raises
    :class:`ShapeError`, naming ``name``, for a value that is not a real
    numeric array (None; ragged nested lists; complex, str, bool or datetime
    values; an object array holding str, bytes, bool or None; a masked array
    that masks some value, or nested lists and tuples holding one at any
    depth; a list that holds itself) or has the wrong number of dimensions,
    and, with ``finite``, :class:`NonFiniteError` as :func:`check_finite`
    does. Callers that pass ``finite=False`` must prove finiteness
    themselves.
    """
    # an ndarray, the hot path (Tracker.observe), pays one isinstance here
    given = value if isinstance(value, np.ndarray) else _convert(value, name)
    if given.dtype.kind in _CHECKED_KINDS:
        _refuse_not_real(value, given, name)
    try:
        array: NDArray[Any] = np.ascontiguousarray(given, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:  # objects that are not numbers
        raise _unconvertible(value, name, exc) from None
    if isinstance(given, np.ma.MaskedArray):
        count, first = _masked_values(given)
        if first is not None:
            _raise_masked(count, first, "a masked array", name)
    allowed = (ndim,) if isinstance(ndim, int) else ndim
    if allowed is not None and given.ndim not in allowed:
        dims = " or ".join(f"{n}-d" for n in allowed)
        raise ShapeError(
            f"The {name!r} parameter must be a {dims} array; got shape {given.shape} instead.",
            given.shape,
        )
    if given.ndim == 0:  # ascontiguousarray makes a 0-d value 1-d
        array = array.reshape(())
    if finite:
        check_finite(array, name)
    return array


def _convert(value: Any, name: str) -> NDArray[Any]:
    """``value``, not an ndarray, as one, refused (:class:`ShapeError`) where
    numpy cannot convert it or would drop a mask of its elements."""
    if value is None:  # numpy makes it a 0-d object array, which converts to NaN
        raise ShapeError(f"The {name!r} parameter must be a real numeric array; got None.", value)
    if isinstance(value, (list, tuple)):
        _refuse_masked_elements(value, name)
    try:
        # ragged nested lists raise ValueError here: refused, by name
        return np.asarray(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise _unconvertible(value, name, exc) from None


def _unconvertible(value: Any, name: str, exc: Exception) -> ShapeError:
    """The error for ``value``, which numpy failed to convert with ``exc``."""
    return ShapeError(
        f"The {name!r} parameter must be a real numeric array; got {type(value).__name__} "
        f"that numpy cannot convert ({exc}).",
        value,
    )


def _refuse_masked_elements(value: list[Any] | tuple[Any, ...], name: str) -> None:
    """Refuse a list or tuple holding, at any depth of nested lists and tuples,
    masked arrays that mask some value, whose masks ``np.asarray`` would drop;
    and one that holds itself, which numpy would not finish converting."""
    if _holds_only_leaves(value):
        return
    count, first = _masked_in(value, {}, 0, name)
    if first is not None:
        _raise_masked(count, first, f"a {type(value).__name__} of masked arrays", name)


#: Lists nested deeper are refused: numpy takes no array of more dimensions
#: (NPY_MAXDIMS), and a loop of lists is found only by walking it.
_MAX_NESTING = 64
# Types of elements not looked into or at: not lists, tuples or masked arrays,
# nor subclasses of them.
_LEAVES = frozenset(
    {float, int, complex, bool, str, bytes, type(None), np.ndarray, *np.sctypeDict.values()}
)
_SEQUENCES = frozenset({list, tuple})
# The most elements _holds_only_leaves looks at: it counts paths, not lists, so
# a list held many times ([row] * n, nested) would make it grow with the paths;
# _masked_in, which walks each distinct list once, takes over beyond.
_PROOF_BUDGET = 2**22


def _holds_only_leaves(value: list[Any] | tuple[Any, ...]) -> bool:
    """Whether ``value`` is lists and tuples nested to the same depth everywhere
    of :data:`_LEAVES` (numbers, plain arrays) alone.

    The cheap proof that there is no masked array to look for, the common
    case: a level at a time, the types of all its elements are taken in C,
    not in a Python loop (a (16, 19, 3) list of joints is three passes).
    False for anything else (a masked array, a level that mixes lists and
    numbers, a subclass of list, nesting deeper than :data:`_MAX_NESTING`,
    more than :data:`_PROOF_BUDGET` elements), which :func:`_masked_in`
    then walks.
    """
    level: list[Any] = [value]
    looked_at = 0
    for _ in range(_MAX_NESTING):
        looked_at += sum(map(len, level))
        if looked_at > _PROOF_BUDGET:
            return False
        kinds = set(map(type, chain.from_iterable(level)))
        if _LEAVES.issuperset(kinds):
            return True
        if not _SEQUENCES.issuperset(kinds):
            return False
        level = list(chain.from_iterable(level))
    return False


# _masked_in's mark of a list or tuple it is inside: met again, the list holds itself
_WALKING = (-1, None)


def _masked_in(
    sequence: list[Any] | tuple[Any, ...],
    done: dict[int, tuple[int, tuple[int, ...] | None]],
    depth: int,
    name: str,
) -> tuple[int, tuple[int, ...] | None]:
    """(masked values, index of the first or None) of the masked arrays in
    ``sequence`` and the lists and tuples it holds; :class:`ShapeError` for a
    list that holds itself or lists nested :data:`_MAX_NESTING` deep.

    ``done`` (by ``id``) keeps each inner list's answer: a list held many times
    (``[row] * n``) is walked once, so the walk is linear in the distinct lists
    and their lengths, whatever the sharing.
    """
    done[id(sequence)] = _WALKING
    if _LEAVES.issuperset(map(type, sequence)):  # a row of numbers: one pass in C
        done[id(sequence)] = (0, None)
        return 0, None
    count, first = 0, None
    for i, element in enumerate(sequence):
        if isinstance(element, np.ma.MaskedArray):
            found = _masked_values(element)
        elif isinstance(element, (list, tuple)):
            if depth + 1 >= _MAX_NESTING:
                raise ShapeError(
                    f"The {name!r} parameter must be a real numeric array; got lists nested "
                    f"{_MAX_NESTING} or more deep, beyond numpy's most dimensions.",
                    _MAX_NESTING,
                )
            found = done.get(id(element)) or _masked_in(element, done, depth + 1, name)
            if found is _WALKING:
                raise ShapeError(
                    f"The {name!r} parameter must be a real numeric array; got nested lists "
                    f"where a {type(element).__name__} holds itself, which numpy cannot convert.",
                    element,
                )
        else:
            continue
        if found[1] is not None:
            count += found[0]
            if first is None:
                first = (i, *found[1])
    done[id(sequence)] = (count, first)
    return count, first


def _masked_values(array: np.ma.MaskedArray[Any, Any]) -> tuple[int, tuple[int, ...] | None]:
    """(masked values, index of the first or None) of one masked array."""
    if not np.ma.is_masked(array):
        return 0, None
    masked = np.ma.getmaskarray(array)
    return int(masked.sum()), tuple(int(k) for k in np.argwhere(masked)[0])


def _raise_masked(count: int, first: tuple[int, ...], given: str, name: str) -> None:
    """Refuse masked arrays that mask ``count`` values, the first at index ``first``
    of the value: numpy would drop the masks and take the values under them as
    data. ``given`` says what the value is, for the message."""
    raise ShapeError(
        f"The {name!r} parameter must be a real numeric array; got {given} with {count} "
        f"masked value(s), the first at index {first}, whose masks would be dropped. Fill "
        "them first (numpy.ma.filled), with NaN where the parameter takes NaN for a "
        "missing value.",
        first,
    )


def _refuse_not_real(value: Any, given: NDArray[Any], name: str) -> None:
    """Refuse ``given`` (``value`` converted), of a dtype kind in
    :data:`_CHECKED_KINDS`, unless it is an object array of real numbers."""
    kind = _NOT_REAL.get(given.dtype.kind)
    if kind is not None:
        raise ShapeError(
            f"The {name!r} parameter must be a real numeric array; got {type(value).__name__} "
            f"of {kind} values (dtype {given.dtype}), which are not real numbers.",
            value,
        )
    # objects: numpy would parse str and bytes ("1.5"), take bools as 0 and 1,
    # and None as NaN; numbers (int, float, numpy's, Decimal) are taken
    for index, element in np.ndenumerate(given):
        if element is None or isinstance(element, (str, bytes, bool, np.bool_)):
            where = tuple(int(i) for i in index)
            raise ShapeError(
                f"The {name!r} parameter must be a real numeric array; got "
                f"{type(value).__name__} of objects holding {element!r} "
                f"({type(element).__name__}) at index {where}, which is not a real number.",
                where,
            )


def check_finite(array: NDArray[Any], name: str) -> None:
    """Raise :class:`NonFiniteError` naming the first NaN, infinity or value
    beyond :data:`VALUE_MAX` (``|x| > 1e13``) of ``array``, and its index.

    Every array adlstate takes is stored, or compared with what is stored,
    as float32 (largest value 3.4e38), and its squared distances are taken
    in float32 too (faiss). With every ``|x| <= 1e13``, a squared distance
    of two vectors of any dimension up to :data:`INT_MAX` is at most
    ``16 * (2**31 - 1) * 1e26 = 3.4e36``, even in the expanded form
    ``||a||^2 + ||b||^2 - 2 a.b`` of vectors taken relative to an anchor
    (differences up to 2e13): a hundred times below float32's largest
    value. The earlier bound, float32's own, let such distances overflow
    once ``|x|`` passed about 1.8e19 (a search then silently found nothing,
    and a class's statistics became infinite). Real encoders' embeddings
    are O(1) to O(100), joints in millimetres O(1e4).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        # One pass, no temporary: a small sum of squares proves every |x| <= VALUE_MAX.
        if float(np.vdot(array, array)) <= _SQUARED_BOUND:
            return
    _raise_unstorable(array, name)


def _raise_unstorable(array: NDArray[Any], name: str) -> None:
    """Raise naming the first element of ``array`` beyond :data:`VALUE_MAX`, if any."""
    bad_mask = ~(np.abs(array) <= VALUE_MAX)  # NaN fails <= too
    if bad_mask.any():
        bad = tuple(int(i) for i in np.argwhere(bad_mask)[0])
        value = array[bad]
        need = (
            "be finite"
            if not np.isfinite(value)
            else f"hold values of at most {VALUE_MAX:g} in magnitude (beyond, squared "
            "distances overflow float32)"
        )
        raise NonFiniteError(
            f"The {name!r} parameter must {need}; got {value} at index {bad}.", bad
        )


def as_stored(array: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """``array`` rounded to float32, the storage format, and widened back.

    Decisions are made on exactly what is stored. Raises
    :class:`NonFiniteError` as :func:`check_finite` does (NaN, infinity, a
    value beyond :data:`VALUE_MAX`), so the array needs no separate
    finiteness check.
    """
    # One dot product proves every |x| <= VALUE_MAX (each x^2 is at most the
    # sum, and NaN or inf makes the sum fail the test): a single observation
    # pays one call, not the four of two finiteness and two range reductions.
    # vdot, unlike @, flattens and raises no overflow warning.
    if not float(np.vdot(array, array)) <= _SQUARED_BOUND:
        _raise_unstorable(array, name)
    return array.astype(np.float32).astype(np.float64)


#: The largest count or size any parameter takes (it fits every backend's INTEGER).
INT_MAX = 2**31 - 1


def check_positive_int(value: Any, name: str, *, minimum: int = 1, maximum: int = INT_MAX) -> int:
    """Return ``value`` as an int in [``minimum``, ``maximum``] or raise :class:`ParameterError`."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or not minimum <= value <= maximum
    ):
        raise ParameterError(
            f"The {name!r} parameter must be an int >= {minimum} (and <= {maximum}); got "
            f"{value!r} instead.",
            value,
        )
    return int(value)


def check_bool(value: Any, name: str) -> bool:
    """Return ``value`` as a bool (a bool or numpy bool) or raise :class:`ParameterError`:
    a flag given as 0, "no" or an array is refused rather than read by its truth."""
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterError(
            f"The {name!r} parameter must be True or False; got {type(value).__name__} "
            f"{value!r} instead.",
            value,
        )
    return bool(value)


def check_probability(value: Any, name: str, *, open_low: bool = True) -> float:
    """Return ``value`` as a float in (0, 1) or raise :class:`ParameterError`."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
        raise ParameterError(
            f"The {name!r} parameter must be a float in (0, 1); got {value!r} instead.", value
        )
    number = float(value)
    low_ok = number > 0.0 if open_low else number >= 0.0
    if not (low_ok and number < 1.0):
        raise ParameterError(
            f"The {name!r} parameter must be a float in (0, 1); got {value!r} instead.", value
        )
    return number


def check_finite_number(value: Any, name: str) -> float:
    """Return ``value`` as a finite float or raise."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(
            f"The {name!r} parameter must be a real number; got {value!r} instead.", value
        )
    number = float(value)
    if not np.isfinite(number):
        raise NonFiniteError(
            f"The {name!r} parameter must be finite; got {value!r} instead.", value
        )
    return number


def check_positive_number(value: Any, name: str, *, unit: str = "") -> float:
    """Return ``value`` as a finite float > 0, or raise as :func:`check_finite_number`
    does (:class:`ParameterError` for a value that is not a real number,
    :class:`NonFiniteError` for NaN or infinity) or :class:`ParameterError`
    for one <= 0. ``unit`` (``" seconds"``) follows the bound in the message.
    """
    number = check_finite_number(value, name)
    if not number > 0:
        raise ParameterError(f"The {name!r} parameter must be > 0{unit}; got {value!r}.", value)
    return number


def check_in_range(
    value: Any,
    name: str,
    low: float,
    high: float,
    *,
    where: str | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a finite float from ``low`` to ``high`` (open at
    either end as asked; ``high`` may be inf), or raise as
    :func:`check_finite_number` does, or :class:`ParameterError` naming the
    parameter ``name`` (of ``where``, a function or class, if given) and the
    range."""
    number = check_finite_number(value, name)
    above = number > low if low_open else number >= low
    below = number < high if high_open else number <= high
    if not (above and below):
        if math.isinf(high):
            wanted = f"{'>' if low_open else '>='} {low:g}"
        else:
            wanted = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        of = "" if where is None else f" of {where}"
        raise ParameterError(
            f"The {name!r} parameter{of} must be a float {wanted}; got {value!r}.", value
        )
    return number


def check_name(value: Any, name: str) -> str:
    """Return ``value`` if it is a valid user name or class label, else raise.

    The one rule, on every backend: a str of 1 to :data:`NAME_MAX`
    characters, with no control characters (NUL included) and no lone
    surrogates (it must be valid UTF-8). :class:`ParameterError` names
    ``name`` and the value.
    """
    if not isinstance(value, str):
        raise ParameterError(
            f"The {name!r} parameter must be a str; got {type(value).__name__} {value!r} instead.",
            value,
        )
    problem = None
    if not value:
        problem = "must not be empty"
    elif len(value) > NAME_MAX:
        problem = f"must have at most {NAME_MAX} characters; got {len(value)}"
    else:
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            problem = "must be valid UTF-8 (it holds a lone surrogate)"
        else:
            # isprintable() is False for every control character (and for
            # some allowed ones): only then is the per-character look needed.
            control = (
                None
                if value.isprintable()
                else next((c for c in value if unicodedata.category(c) == "Cc"), None)
            )
            if control is not None:
                problem = f"must hold no control characters; got {control!r}"
    if problem is not None:
        shown = value if len(value) <= 60 else value[:57] + "..."
        raise ParameterError(f"The {name!r} parameter {problem} ({shown!r}).", value)
    return str(value)


def check_text(value: Any, name: str) -> str:
    """Return ``value`` if it is a str both backends store (no NUL, valid UTF-8)."""
    if not isinstance(value, str):
        raise ParameterError(
            f"The {name!r} parameter must be a str; got {type(value).__name__} {value!r} instead.",
            value,
        )
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ParameterError(
            f"The {name!r} parameter must be valid UTF-8 (it holds a lone surrogate).", value
        ) from None
    if "\x00" in value:
        raise ParameterError(f"The {name!r} parameter must hold no NUL character.", value)
    return str(value)


def check_choice(value: Any, name: str, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of the str ``choices``, else raise naming them."""
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(
            f"The {name!r} parameter must be one of {list(choices)}; got {value!r} instead.",
            value,
        )
    return value


def check_path(value: Any, name: str) -> str:
    """``value`` as a file path str, refusing anything else (and NUL)."""
    text = os.fspath(value) if isinstance(value, (str, os.PathLike)) else None
    if not isinstance(text, str) or not text or "\x00" in text:
        raise ParameterError(
            f"The {name!r} parameter must be a file path (str or os.PathLike); got {value!r} "
            "instead.",
            value,
        )
    return text


def check_sequence(value: Any, name: str) -> list[Any]:
    """``value`` as a list, refusing a str or bytes (which would be taken char by
    char), a mapping, a 0-d array (iterable by type, not in fact), or anything
    that is not iterable. The message shows the value's repr cut short: a
    model's runs to pages."""
    if (
        isinstance(value, (str, bytes, Mapping))
        or not isinstance(value, Iterable)
        or (isinstance(value, np.ndarray) and value.ndim == 0)
    ):
        raise ParameterError(
            f"The {name!r} parameter must be a sequence (one entry per item); got "
            f"{type(value).__name__} {reprlib.repr(value)} instead.",
            value,
        )
    return list(value)


def check_timestamp(value: Any, name: str = "timestamp") -> float:
    """UTC epoch seconds of ``value`` (a datetime, naive meaning UTC, or a number).

    Raises :class:`ParameterError` unless it lies in
    [:data:`TIMESTAMP_MIN`, :data:`TIMESTAMP_MAX`), 1970-01-01 to
    9999-01-01 UTC.
    """
    number = math.nan
    if isinstance(value, datetime):
        moment = value if value.tzinfo is not None else value.replace(tzinfo=UTC)
        try:
            number = float(moment.timestamp())
        except (OverflowError, ValueError, OSError):
            number = math.nan
    elif isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    ):
        try:
            number = float(value)
        except OverflowError:
            number = math.nan
    if not TIMESTAMP_MIN <= number < TIMESTAMP_MAX:  # NaN fails too
        raise ParameterError(
            f"The {name!r} parameter must be a datetime or UTC epoch seconds from 1970-01-01 to "
            f"9999-01-01 ([{TIMESTAMP_MIN:.0f}, {TIMESTAMP_MAX:.0f})); got {value!r} instead.",
            value,
        )
    return number


def check_timestamps(values: NDArray[Any], name: str = "timestamps") -> NDArray[np.float64]:
    """:func:`check_timestamp` of a numeric 1-d array at once, as float64."""
    numbers = values.astype(np.float64)
    bad = np.flatnonzero(~((numbers >= TIMESTAMP_MIN) & (numbers < TIMESTAMP_MAX)))
    if bad.shape[0]:
        check_timestamp(values[bad[0]], f"{name}[{int(bad[0])}]")
    return numbers
